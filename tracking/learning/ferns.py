"""Random-fern ensemble: the cascade's second stage (paper §5.1, "ensemble classifier").

Each of ``n_ferns`` ferns makes ``depth`` comparisons ``I(p) > I(q)`` between two points at
fixed window-relative positions in the blurred image; the bits form a leaf code. A leaf's
posterior is ``p / (p + n)`` of the positive and negative samples that reached it (0 when
none did), and a window is positive when the ferns' mean posterior exceeds the threshold.

The same estimator reads two kinds of input:

* ``fit``/``partial_fit``/``predict_proba`` take ``X`` = (n, h, w) stacks of blurred patches
  (the scikit-learn face; a point (u, v) in [0, 1)^2 reads ``X[:, floor(v*h), floor(u*w)]``);
* ``*_windows`` methods read windows of a :class:`PreparedFrame` directly: every comparison of
  the windows of one size is one gather, no Python loop per window. A window's exact crop
  given as a patch yields the same codes (``codes_windows_reference`` is the plain version).

The comparison layout is drawn from ``random_state`` at the first (partial) fit and kept by
``partial_fit``; ``fit`` starts afresh.
"""

from __future__ import annotations

import numpy as np

from tracking.learning.patches import PreparedFrame

__all__ = ["FernEnsemble", "codes_windows_reference"]


def _rng(random_state: int | np.random.Generator | None) -> np.random.Generator:
    if isinstance(random_state, np.random.Generator):
        return random_state
    return np.random.default_rng(random_state)


class FernEnsemble:
    """Ensemble of random ferns over normalised windows (see the module docstring)."""

    def __init__(self, n_ferns: int = 10, depth: int = 10, min_pair_dist: float = 0.15,
                 threshold: float = 0.5, random_state: int | np.random.Generator | None = None) -> None:
        self.n_ferns = n_ferns
        self.depth = depth
        self.min_pair_dist = min_pair_dist
        self.threshold = threshold
        self.random_state = random_state

    # ------------------------------------------------------------------ fitting

    def _init_layout(self) -> None:
        """Draw ``points_`` (n_ferns, depth, 2 points, (u, v)) with pairs at least min_pair_dist apart."""
        rng = _rng(self.random_state)
        m = self.n_ferns * self.depth
        p = rng.random((m, 2, 2))
        bad = np.max(np.abs(p[:, 0] - p[:, 1]), axis=1) < self.min_pair_dist
        while bad.any():  # rejection sampling: ~min_pair_dist^2 of pairs, a few rounds at most
            p[bad] = rng.random((int(bad.sum()), 2, 2))
            bad = np.max(np.abs(p[:, 0] - p[:, 1]), axis=1) < self.min_pair_dist
        self.points_ = p.reshape(self.n_ferns, self.depth, 2, 2)
        leaves = 1 << self.depth
        self.pos_counts_ = np.zeros((self.n_ferns, leaves), np.int64)
        self.neg_counts_ = np.zeros((self.n_ferns, leaves), np.int64)
        self.posterior_ = np.zeros((self.n_ferns, leaves), np.float64)
        self.n_samples_seen_ = 0

    def fit(self, X: np.ndarray, y: np.ndarray) -> "FernEnsemble":
        """Start afresh (new layout from ``random_state``) and learn ``X``, ``y``."""
        self._init_layout()
        return self.partial_fit(X, y)

    def partial_fit(self, X: np.ndarray, y: np.ndarray) -> "FernEnsemble":
        """Add patches ``X`` (n, h, w) with labels ``y`` (1 target, 0 not) to the leaf counts."""
        if not hasattr(self, "points_"):
            self._init_layout()
        return self.partial_fit_codes(self.codes(X), y)

    def partial_fit_windows(self, pf: PreparedFrame, windows_xywh_px: np.ndarray, y: np.ndarray) -> "FernEnsemble":
        """As :meth:`partial_fit`, for windows of a prepared frame."""
        if not hasattr(self, "points_"):
            self._init_layout()
        return self.partial_fit_codes(self.codes_windows(pf, windows_xywh_px), y)

    def partial_fit_codes(self, codes: np.ndarray, y: np.ndarray) -> "FernEnsemble":
        """Count leaf codes (n, n_ferns) with labels ``y``; recompute the touched posteriors."""
        if not hasattr(self, "points_"):
            self._init_layout()
        codes = np.asarray(codes, np.intp).reshape(-1, self.n_ferns)
        y = np.asarray(y).reshape(-1).astype(bool)
        if len(y) != len(codes):
            raise ValueError(f"FernEnsemble.partial_fit: expected {len(codes)} labels, got {len(y)}")
        if len(codes) == 0:
            return self
        leaves = 1 << self.depth
        flat = codes + (np.arange(self.n_ferns) * leaves)[None, :]
        pos, neg = self.pos_counts_.reshape(-1), self.neg_counts_.reshape(-1)
        np.add.at(pos, flat[y].ravel(), 1)
        np.add.at(neg, flat[~y].ravel(), 1)
        touched = np.unique(flat.ravel())
        tot = pos[touched] + neg[touched]
        self.posterior_.reshape(-1)[touched] = np.where(tot > 0, pos[touched] / np.maximum(tot, 1), 0.0)
        self.n_samples_seen_ += len(codes)
        return self

    # ------------------------------------------------------------------ features

    def _check_fitted(self) -> None:
        if not hasattr(self, "points_"):
            raise RuntimeError("FernEnsemble: not fitted yet; call fit or partial_fit first")

    def codes(self, X: np.ndarray) -> np.ndarray:
        """Leaf codes (n, n_ferns) of patches ``X`` (n, h, w)."""
        self._check_fitted()
        X = np.asarray(X)
        if X.ndim != 3:
            raise ValueError(f"FernEnsemble: expected patches of shape (n, h, w), got {X.shape}")
        n, h, w = X.shape
        u = np.floor(self.points_[..., 0] * w).astype(np.intp)
        v = np.floor(self.points_[..., 1] * h).astype(np.intp)
        vals = X.reshape(n, -1)[:, (v * w + u).ravel()]
        return self._pack(vals.reshape(n, self.n_ferns, self.depth, 2))

    def codes_windows(self, pf: PreparedFrame, windows_xywh_px: np.ndarray) -> np.ndarray:
        """Leaf codes (n, n_ferns) of windows of ``pf``, one gather per distinct window size.

        Point offsets depend only on the window size, so they are computed once per size (a
        grid restricted to a region has a handful) and broadcast over that size's windows.
        """
        self._check_fitted()
        b = np.asarray(windows_xywh_px).reshape(-1, 4).astype(np.intp)
        n = len(b)
        if n == 0:
            return np.zeros((0, self.n_ferns), np.intp)
        if not pf.covers(b):
            raise ValueError("FernEnsemble: windows reach outside the prepared region")
        stride = pf.blurred.shape[1]
        base = (b[:, 1] - pf.origin_px[1]) * stride + (b[:, 0] - pf.origin_px[0])
        sizes, inv = np.unique(b[:, 2] * 65536 + b[:, 3], return_inverse=True)
        ws, hs = sizes // 65536, sizes % 65536
        pu, pv = self.points_[..., 0].reshape(-1), self.points_[..., 1].reshape(-1)
        offs = (np.floor(pv[None, :] * hs[:, None]).astype(np.intp) * stride
                + np.floor(pu[None, :] * ws[:, None]).astype(np.intp))
        flat = pf.blurred.reshape(-1)
        m = self.n_ferns * self.depth
        bits = np.empty((n, m), bool)
        groups = [slice(None)] if len(sizes) == 1 else [np.flatnonzero(inv.reshape(-1) == k) for k in range(len(sizes))]
        for k, sel in enumerate(groups):
            vals = np.take(flat, base[sel, None] + offs[k]).reshape(-1, m, 2)
            bits[sel] = vals[..., 0] > vals[..., 1]
        return self._pack_bits(bits.reshape(n, self.n_ferns, self.depth))

    def _pack(self, vals: np.ndarray) -> np.ndarray:
        """(n, F, D, 2) point values -> (n, F) codes; bit d is comparison d."""
        return self._pack_bits(vals[..., 0] > vals[..., 1])

    def _pack_bits(self, bits: np.ndarray) -> np.ndarray:
        """(n, F, D) comparison outcomes -> (n, F) codes; bit d is comparison d (a dot with the
        powers of two: one pass instead of one per bit)."""
        return bits.astype(np.intp) @ (np.intp(1) << np.arange(self.depth, dtype=np.intp))

    # ------------------------------------------------------------------ prediction

    def proba_codes(self, codes: np.ndarray) -> np.ndarray:
        """Mean posterior over ferns, (n,)."""
        self._check_fitted()
        codes = np.asarray(codes, np.intp).reshape(-1, self.n_ferns)
        flat = codes + (np.arange(self.n_ferns) * (1 << self.depth))[None, :]
        return self.posterior_.reshape(-1)[flat].mean(axis=1) if len(codes) else np.zeros(0)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Class probabilities (n, 2): columns [not target, target]."""
        p = self.proba_codes(self.codes(X))
        return np.column_stack([1.0 - p, p])

    def predict(self, X: np.ndarray) -> np.ndarray:
        """1 where the mean posterior exceeds ``threshold``, else 0."""
        return (self.predict_proba(X)[:, 1] > self.threshold).astype(int)

    def proba_windows(self, pf: PreparedFrame, windows_xywh_px: np.ndarray) -> np.ndarray:
        """Mean posterior (n,) of windows of a prepared frame: the vectorised scan."""
        return self.proba_codes(self.codes_windows(pf, windows_xywh_px))


def codes_windows_reference(ferns: FernEnsemble, pf: PreparedFrame, windows_xywh_px: np.ndarray) -> np.ndarray:
    """Plain per-window, per-comparison version of :meth:`FernEnsemble.codes_windows` (tests)."""
    out = np.zeros((len(windows_xywh_px), ferns.n_ferns), np.intp)
    ox, oy = pf.origin_px
    for i, (x, y, w, h) in enumerate(np.asarray(windows_xywh_px).reshape(-1, 4).tolist()):
        crop = pf.blurred[y - oy:y - oy + h, x - ox:x - ox + w]
        for f in range(ferns.n_ferns):
            code = 0
            for d in range(ferns.depth):
                (u1, v1), (u2, v2) = ferns.points_[f, d]
                a = int(crop[int(np.floor(v1 * h)), int(np.floor(u1 * w))])
                b = int(crop[int(np.floor(v2 * h)), int(np.floor(u2 * w))])
                code |= int(a > b) << d
            out[i, f] = code
    return out
