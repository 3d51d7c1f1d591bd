"""Nearest-neighbour stage and Parzen gate: the cascade's last stage (paper §5.1).

The target model is two bounded sets of normalised patches, positives and negatives.
Similarity between patches is normalised cross-correlation mapped to [0, 1],
``S = (NCC + 1) / 2``; ``S+``/``S-`` are a candidate's best similarity to either set. The
relative similarity is either the TLD paper's ``S_r = S+ / (S+ + S-)`` (``form="ratio"``) or
the ratio of distances of TLD's code, ``(1 - S-) / ((1 - S+) + (1 - S-))`` (``"distance"``,
the default: it separated targets from background far better on egtest01, see NNConfig).
NCC makes the stage invariant to brightness and contrast (``a * patch + b``, a > 0), which
matters under VIVID's illumination changes.

Memory stays flat: each set has a cap. Once full, a new sample replaces a uniformly drawn slot
with probability cap / seen (reservoir sampling, Algorithm R), so the set is a uniform sample
of everything ever added: old looks survive for re-capture, new ones keep entering. The first
``n_protected`` positives (the birth patch) are never replaced, so drift cannot erase them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SIMILARITY_FORMS", "relative_similarity", "PatchSet", "NNClassifier", "normalise_rows", "parzen_weight"]


def normalise_rows(X: np.ndarray) -> np.ndarray:
    """Flatten patches to rows, zero-mean, unit L2 norm (flat patches: all zero), float32."""
    a = np.asarray(X, np.float64)
    a = a.reshape(a.shape[0], int(np.prod(a.shape[1:])))
    a = a - a.mean(axis=1, keepdims=True)
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    return np.divide(a, norm, out=np.zeros_like(a), where=norm > 1e-9).astype(np.float32)


SIMILARITY_FORMS = ("ratio", "distance")


def relative_similarity(s_pos: np.ndarray, s_neg: np.ndarray, form: str = "ratio") -> np.ndarray:
    """Relative similarity from best similarities to the positive and negative sets.

    ``"ratio"``: ``S+ / (S+ + S-)`` (TLD paper). Unrelated patches have S ~ 0.5, so even an
    exact match scores only ~0.65 against a set of background negatives.
    ``"distance"``: ``(1 - S-) / ((1 - S+) + (1 - S-))`` (the ratio of distances, as in TLD's
    own code): an exact match scores 1, an exact negative 0, so it separates more.
    """
    sp, sn = np.asarray(s_pos, float), np.asarray(s_neg, float)
    if form == "ratio":
        num, den, tie = sp, sp + sn, 0.0  # den = 0: no positives (or anti-correlated to all)
    elif form == "distance":
        num, den, tie = 1.0 - sn, (1.0 - sp) + (1.0 - sn), 0.5  # den = 0: equal to both sets
    else:
        raise ValueError(f"relative_similarity: form must be one of {SIMILARITY_FORMS}, got {form!r}")
    out = np.divide(num, den, out=np.full(np.broadcast(sp, sn).shape, tie), where=den > 1e-12)
    return np.where(sp > 0, out, 0.0)  # no positives: nothing is the target


class PatchSet:
    """A capped set of normalised rows with reservoir replacement (see the module docstring)."""

    def __init__(self, cap: int, dim: int, n_protected: int = 0) -> None:
        if not 0 <= n_protected < cap:
            raise ValueError(f"PatchSet: need 0 <= n_protected < cap, got n_protected={n_protected}, cap={cap}")
        self.cap, self.dim, self.n_protected = cap, dim, n_protected
        self.rows = np.zeros((cap, dim), np.float32)
        self.n = 0  # filled slots
        self.n_seen = 0  # rows ever offered
        self._t: np.ndarray | None = None  # contiguous (dim, n) copy: BLAS is ~6x faster on it

    @property
    def data(self) -> np.ndarray:
        return self.rows[:self.n]

    @property
    def data_t(self) -> np.ndarray:
        if self._t is None:
            self._t = np.ascontiguousarray(self.rows[:self.n].T)
        return self._t

    def add(self, rows: np.ndarray, rng: np.random.Generator) -> int:
        """Offer normalised rows; returns how many were stored."""
        stored = 0
        self._t = None
        free = self.cap - self.n_protected
        for r in np.asarray(rows, np.float32).reshape(-1, self.dim):
            self.n_seen += 1
            if self.n < self.cap:
                self.rows[self.n] = r
                self.n += 1
                stored += 1
                continue
            # Reservoir over the unprotected part: this row is its j-th candidate, j counted
            # from the first one that could ever be replaced.
            j = int(rng.integers(0, self.n_seen - self.n_protected))
            if j < free:
                self.rows[self.n_protected + j] = r
                stored += 1
        return stored


class NNClassifier:
    """Relative-similarity nearest-neighbour classifier over normalised patches.

    ``X`` is (n, h, w) or (n, d) patches; they are normalised here, so raw grey patches work
    as well as :func:`tracking.learning.patches.nn_patches` output. ``partial_fit`` adds every
    sample it is given (the caller decides what is worth learning); ``fit`` starts afresh.
    """

    def __init__(self, threshold: float = 0.65, max_positives: int = 100, max_negatives: int = 100,
                 n_protected: int = 1, form: str = "distance",
                 random_state: int | np.random.Generator | None = None) -> None:
        if form not in SIMILARITY_FORMS:
            raise ValueError(f"NNClassifier.form must be one of {SIMILARITY_FORMS}, got {form!r}")
        self.form = form
        self.threshold = threshold
        self.max_positives = max_positives
        self.max_negatives = max_negatives
        self.n_protected = n_protected
        self.random_state = random_state

    def _init(self, dim: int) -> None:
        rs = self.random_state
        self.rng_ = rs if isinstance(rs, np.random.Generator) else np.random.default_rng(rs)
        self.positives_ = PatchSet(self.max_positives, dim, self.n_protected)
        self.negatives_ = PatchSet(self.max_negatives, dim, 0)
        self.n_features_in_ = dim

    def fit(self, X: np.ndarray, y: np.ndarray) -> "NNClassifier":
        """Empty both sets, then add ``X``, ``y`` (positives first, in order)."""
        rows = normalise_rows(X)
        self._init(rows.shape[1])
        return self._add(rows, y)

    def partial_fit(self, X: np.ndarray, y: np.ndarray) -> "NNClassifier":
        rows = normalise_rows(X)
        if not hasattr(self, "positives_"):
            self._init(rows.shape[1])
        return self._add(rows, y)

    def _add(self, rows: np.ndarray, y: np.ndarray) -> "NNClassifier":
        y = np.asarray(y).reshape(-1).astype(bool)
        if len(y) != len(rows):
            raise ValueError(f"NNClassifier.partial_fit: expected {len(rows)} labels, got {len(y)}")
        if rows.shape[1] != self.n_features_in_:
            raise ValueError(f"NNClassifier: expected patches of {self.n_features_in_} pixels, got {rows.shape[1]}")
        self.positives_.add(rows[y], self.rng_)
        self.negatives_.add(rows[~y], self.rng_)
        return self

    def similarities(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(S+, S-)``: best similarity (NCC mapped to [0, 1]) to each set, 0 for an empty set."""
        if not hasattr(self, "positives_"):
            raise RuntimeError("NNClassifier: not fitted yet; call fit or partial_fit first")
        rows = normalise_rows(X)
        out = []
        for s in (self.positives_, self.negatives_):
            if s.n == 0 or len(rows) == 0:
                out.append(np.zeros(len(rows)))
            else:
                out.append((np.max(rows @ s.data_t, axis=1).astype(np.float64) + 1.0) / 2.0)
        return out[0], out[1]

    def relative_similarity(self, X: np.ndarray) -> np.ndarray:
        """Relative similarity in [0, 1], (n,); see :func:`relative_similarity`."""
        return relative_similarity(*self.similarities(X), self.form)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(n, 2): columns [1 - S_r, S_r] (a score, not a calibrated probability)."""
        s = self.relative_similarity(X)
        return np.column_stack([1.0 - s, s])

    def predict(self, X: np.ndarray) -> np.ndarray:
        return (self.relative_similarity(X) > self.threshold).astype(int)


def parzen_weight(windows_xywh_px: np.ndarray, predicted_xywh_px: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian weight of each window's centre distance from the predicted centre, (n,).

    Distances are in units of the predicted box size per axis, so the gate scales with the
    target: ``exp(-((dx / (sigma w))^2 + (dy / (sigma h))^2) / 2)``.
    """
    b = np.asarray(windows_xywh_px, float).reshape(-1, 4)
    p = np.asarray(predicted_xywh_px, float).reshape(4)
    dx = (b[:, 0] + b[:, 2] / 2 - (p[0] + p[2] / 2)) / (sigma * max(p[2], 1e-9))
    dy = (b[:, 1] + b[:, 3] / 2 - (p[1] + p[3] / 2)) / (sigma * max(p[3], 1e-9))
    return np.exp(-0.5 * (dx * dx + dy * dy))
