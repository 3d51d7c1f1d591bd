import numpy as np
import pytest

from tracking.learning.config import ScannerConfig
from tracking.learning.ferns import FernEnsemble, codes_windows_reference
from tracking.learning.patches import prepare
from tracking.learning.scanner import build_grid, restrict


def textures(rng, n, kind, size=16):
    """Horizontal (kind 0) or vertical (kind 1) stripes with random phase, period and noise."""
    out = np.empty((n, size, size), np.uint8)
    t = np.arange(size)
    for i in range(n):
        period = rng.uniform(4, 8)
        wave = 128 + 80 * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
        img = np.repeat(wave[:, None], size, 1) if kind == 0 else np.repeat(wave[None, :], size, 0)
        out[i] = np.clip(img + rng.normal(0, 10, (size, size)), 0, 255)
    return out


def test_learns_a_separable_toy_problem():
    rng = np.random.default_rng(0)
    X = np.concatenate([textures(rng, 200, 0), textures(rng, 200, 1)])
    y = np.r_[np.ones(200, int), np.zeros(200, int)]
    ferns = FernEnsemble(n_ferns=10, depth=6, random_state=1)
    assert ferns.fit(X, y) is ferns
    Xt = np.concatenate([textures(rng, 100, 0), textures(rng, 100, 1)])
    yt = np.r_[np.ones(100, int), np.zeros(100, int)]
    assert (ferns.predict(Xt) == yt).mean() > 0.95
    p = ferns.predict_proba(Xt)
    assert p.shape == (200, 2) and np.allclose(p.sum(1), 1) and ((p >= 0) & (p <= 1)).all()
    # Labels carry the information: shuffled ones cannot be learnt.
    shuffled = FernEnsemble(n_ferns=10, depth=6, random_state=1).fit(X, rng.permutation(y))
    assert (shuffled.predict(Xt) == yt).mean() < 0.75


def test_posterior_is_positive_share_per_leaf():
    ferns = FernEnsemble(n_ferns=2, depth=3, random_state=0)
    ferns.partial_fit_codes(np.array([[1, 5], [1, 5], [1, 6], [2, 5]]), np.array([1, 0, 1, 0]))
    assert ferns.posterior_[0, 1] == pytest.approx(2 / 3) and ferns.posterior_[0, 2] == 0.0
    assert ferns.posterior_[1, 5] == pytest.approx(1 / 3) and ferns.posterior_[1, 6] == 1.0
    assert ferns.posterior_[0, 0] == 0.0  # no samples: 0
    np.testing.assert_allclose(ferns.proba_codes(np.array([[1, 6], [0, 0]])), [(2 / 3 + 1) / 2, 0.0])
    assert ferns.n_samples_seen_ == 4


def test_layout_is_seeded_and_pairs_are_apart():
    a = FernEnsemble(random_state=5).fit(np.zeros((1, 8, 8), np.uint8), [0])
    b = FernEnsemble(random_state=5).fit(np.zeros((1, 8, 8), np.uint8), [0])
    np.testing.assert_array_equal(a.points_, b.points_)
    d = np.abs(a.points_[:, :, 0] - a.points_[:, :, 1]).max(-1)
    assert (d >= a.min_pair_dist).all() and ((a.points_ >= 0) & (a.points_ < 1)).all()
    with pytest.raises(RuntimeError):
        FernEnsemble().predict_proba(np.zeros((1, 8, 8)))


def test_vectorised_scan_equals_slow_reference():
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    pf = prepare(img, 1.0, (6, 5, 58, 44))  # a region: origin offsets must be handled
    grid = build_grid((15, 11), (64, 48), ScannerConfig(k_min=-2, k_max=2, min_window_px=6))
    w = restrict(grid, np.array([6, 5, 52, 39])).xywh_px
    assert len(w) > 500 and len(np.unique(w[:, 2:], axis=0)) >= 4
    ferns = FernEnsemble(n_ferns=6, depth=7, random_state=3).fit(np.zeros((1, 4, 4), np.uint8), [0])
    fast = ferns.codes_windows(pf, w)
    np.testing.assert_array_equal(fast, codes_windows_reference(ferns, pf, w))
    # A window's exact crop, given as a patch, yields the same codes.
    same = w[(w[:, 2] == w[0, 2]) & (w[:, 3] == w[0, 3])][:20]
    crops = np.stack([pf.blurred[y - 5:y - 5 + h, x - 6:x - 6 + ww] for x, y, ww, h in same])
    np.testing.assert_array_equal(ferns.codes(crops), ferns.codes_windows(pf, same))
    ferns.partial_fit_windows(pf, w[:50], np.arange(50) % 2)
    np.testing.assert_allclose(ferns.proba_windows(pf, w), ferns.proba_codes(codes_windows_reference(ferns, pf, w)))
