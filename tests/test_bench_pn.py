"""bench.pn: the expert-quality counts on hand-built lessons, eq. 3's eigenvalues, and a short run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.pn import PnCounts, convergence_eigenvalues, m_matrix, main
from tracking.learning.cascade import LearnReport


def _lesson(windows, clf_pos, p_idx, n_idx) -> LearnReport:
    return LearnReport(0, 0, 0, 0, np.array(windows, np.int32), np.array(clf_pos, bool),
                       np.array(p_idx, np.intp), np.array(n_idx, np.intp))


def test_counts_follow_the_definitions() -> None:
    gt = np.array([100, 100, 20, 20.0])
    w = [[100, 100, 20, 20],  # 0 truly positive, classifier said no, P labels it: correct fix
         [101, 101, 20, 20],  # 1 truly positive, classifier said no, P missed it
         [109, 100, 20, 20],  # 2 IoU 0.38: ambiguous; P labels it: counts as a label, not correct
         [300, 300, 20, 20],  # 3 truly negative, classifier said yes, N labels it: correct
         [400, 300, 20, 20],  # 4 truly negative, classifier said yes, N missed it
         [100, 100, 20, 20]]  # 5 truly positive, classifier said yes, N labels it: wrong
    c = PnCounts()
    c.add(_lesson(w, [0, 0, 0, 1, 1, 1], [0, 2], [3, 5]), gt)
    q = c.quality()
    assert (c.p_labels, c.p_correct, c.false_negatives) == (2, 1, 2)
    assert (c.n_labels, c.n_correct, c.false_positives) == (2, 1, 2)
    assert q["p_plus"] == q["r_plus"] == q["p_minus"] == q["r_minus"] == 0.5
    # P's labels on windows the classifier already accepted are not corrections: not counted.
    c2 = PnCounts()
    c2.add(_lesson(w, [1, 0, 0, 1, 1, 1], [0], []), gt)
    assert c2.p_labels == 0 and c2.false_negatives == 1


def test_a_lesson_on_no_vehicle_counts_every_positive_label_wrong() -> None:
    c = PnCounts()
    c.add(_lesson([[0, 0, 10, 10], [50, 50, 10, 10]], [0, 1], [0], [1]), None)
    assert (c.p_labels, c.p_correct, c.n_labels, c.n_correct, c.false_positives) == (1, 0, 1, 1, 1)


def test_eigenvalues_of_m() -> None:
    # Perfect experts: M = 0, both eigenvalues 0 (learning converges at once).
    assert convergence_eigenvalues(1.0, 1.0, 1.0, 1.0) == [0.0, 0.0]
    # Experts that never label: M = I, errors never shrink.
    assert convergence_eigenvalues(1.0, 0.0, 1.0, 0.0) == [1.0, 1.0]
    m = m_matrix(0.99, 0.89, 0.78, 0.68)
    np.testing.assert_allclose(m, [[0.32, 0.01 / 0.99 * 0.89], [0.22 / 0.78 * 0.68, 0.11]])
    ev = convergence_eigenvalues(0.99, 0.89, 0.78, 0.68)
    np.testing.assert_allclose(sorted(ev), sorted(np.abs(np.linalg.eigvals(m))))
    assert max(ev) < 1
    assert convergence_eigenvalues(None, 0.5, 0.5, 0.5) is None and convergence_eigenvalues(0.0, 0.5, 0.5, 0.5) is None


def test_convergence_is_decided_by_the_precisions() -> None:
    """With 0 < R+, R- <= 1, M's spectral radius is below 1 exactly when P+ + P- > 1 (its
    determinant test: R+ R- (1 - (1-P+)(1-P-)/(P+ P-)) > 0): the recalls set how fast."""
    rng = np.random.default_rng(3)
    for p_plus, r_plus, p_minus, r_minus in rng.uniform(0.02, 1.0, size=(500, 4)):
        if abs(p_plus + p_minus - 1) < 1e-3:
            continue  # on the boundary the radius is 1 up to rounding
        assert (max(convergence_eigenvalues(p_plus, r_plus, p_minus, r_minus)) < 1) == (p_plus + p_minus > 1)


def test_a_short_run_prints_json_for_every_sequence(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--json", "--no-real", "--scenarios", "occlusion", "--frames", "60"]) == 0
    out = json.loads(capsys.readouterr().out)
    q = out["occlusion"]
    assert set(q) >= {"p_plus", "r_plus", "p_minus", "r_minus", "eigenvalues"}
    assert q["lessons"] > 0  # car 1 is tracked and taught within 60 frames
    for k in ("p_plus", "r_plus", "p_minus", "r_minus"):
        assert q[k] is None or 0.0 <= q[k] <= 1.0
