"""Background motion between two frames: FAST corners → pyramidal LK → LMedS homography.

The corners that do not follow the background homography (residual > k·sigma, eq. (1) of the
paper) are the moving-target candidates that :mod:`tracking.detect` clusters. Pure functions:
whatever must persist between frames lives in ``Pipeline``.

On top of the paper: FAST also fires on the pixel staircase of straight lines (road edges, lane
markings), where LK slides along the line (the aperture problem) and the sliding looked like
motion, both biasing the fit and filling roads with false outliers. Such edge-like corners
(structure-tensor λmin/λmax below ``min_corner_ratio``) are left out of the fit and judged by
their residual across the edge only (see :func:`_judge`).

A telemetry prior (image-prev → image-cur homography, e.g. from
:func:`tracking.geometry.rotation_homography`) can help in three ways, recorded in
``MotionEstimate.prior_used``:

* any prior seeds LK's initial flow, so fast pans beyond LK's pyramid reach still converge;
  if the seeded pass loses most corners while a plain pass keeps more, the image has
  contradicted the prior and the plain pass is used (``REJECTED``);
* a *confident* prior vets the estimate: when they disagree by more than
  ``prior_max_disagreement_px`` and at least ``prior_min_support`` of the tracks agree with the
  prior, LMedS has locked onto something else (a large moving object, repetitive texture) and
  the prior replaces it (``VETOED_ESTIMATE_USED_PRIOR``); without such support the image wins
  (``REJECTED``), so a wrong prior cannot override a well-supported estimate;
* a *confident* prior stands in when vision gives no estimate (``STOOD_IN``); ``status`` still
  says why vision failed.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import cv2
import numpy as np

from tracking.config import MotionConfig
from tracking.geometry import apply_homography
from tracking.types import MotionEstimate

__all__ = [
    "MotionStatus",
    "PriorUse",
    "HomographyPrior",
    "to_grey",
    "corner_cap",
    "detect_corners",
    "track_corners",
    "robust_sigma",
    "mean_displacement_px",
    "estimate_motion",
]


class MotionStatus(StrEnum):
    """Why vision did or did not produce a homography."""

    OK = "ok"
    SIZE_MISMATCH = "size_mismatch"
    TOO_FEW_FEATURES = "too_few_features"
    TOO_FEW_TRACKED = "too_few_tracked"
    TOO_FEW_INLIERS = "too_few_inliers"
    DEGENERATE = "degenerate"
    POOR_FIT = "poor_fit"


class PriorUse(StrEnum):
    """What the telemetry prior did for this estimate (see the module docstring)."""

    NONE = "none"
    SEEDED = "seeded"
    REJECTED = "rejected"
    VETOED_ESTIMATE_USED_PRIOR = "vetoed_estimate_used_prior"
    STOOD_IN = "stood_in"


@dataclass(frozen=True, slots=True)
class HomographyPrior:
    """Image-prev → image-cur homography predicted from telemetry.

    ``confident`` lets it veto and stand in for the vision estimate; otherwise it only seeds LK.
    ``ground_from_image``, when telemetry has a position, maps this frame's pixels to (north,
    east) metres on the ground (:func:`tracking.geometry.image_to_plane_homography`): a target
    out of view is dead-reckoned there, where a car keeps a constant velocity, instead of in
    the image, where perspective bends its path.
    """

    H: np.ndarray
    confident: bool = False
    ground_from_image: np.ndarray | None = None

    def __post_init__(self) -> None:
        if np.shape(self.H) != (3, 3) or not np.all(np.isfinite(self.H)):
            raise ValueError(f"HomographyPrior.H: expected a finite 3x3 array, got shape {np.shape(self.H)}")
        g = self.ground_from_image
        if g is not None and (np.shape(g) != (3, 3) or not np.all(np.isfinite(g))):
            raise ValueError(f"HomographyPrior.ground_from_image: expected a finite 3x3 array, got shape {np.shape(g)}")


def to_grey(image: np.ndarray) -> np.ndarray:
    """uint8 BGR (h, w, 3) or grey (h, w) → grey (h, w); grey input is returned as is."""
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"expected a uint8 (h, w) or (h, w, 3) image, got {image.dtype} {image.shape}")
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def _structure_tensor_at(
    grey: np.ndarray, pts_px: np.ndarray, win: int = 5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gradient structure tensor at each point: Shi-Tomasi λmin (n,), λmin/λmax (n,) and the
    unit direction of λmax (n, 2), i.e. the normal of the edge where the ratio is small.

    Computed at half resolution over ``win``² pixels there (about LK's 9x9 window at full
    resolution): a quarter of the pixels, and a straight edge's jaggies smooth into the edge.
    """
    half = cv2.pyrDown(grey)
    gx = cv2.Sobel(half, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(half, cv2.CV_32F, 0, 1, ksize=1)
    ix = np.minimum((np.asarray(pts_px) * 0.5).astype(np.intp), [half.shape[1] - 1, half.shape[0] - 1])
    a, b, d = (
        cv2.boxFilter(cv2.multiply(u, v), -1, (win, win), normalize=False)[ix[:, 1], ix[:, 0]].astype(np.float64)
        for u, v in ((gx, gx), (gx, gy), (gy, gy))
    )
    mean = (a + d) / 2
    disc = np.sqrt(np.maximum(mean * mean - (a * d - b * b), 0.0))
    lam_min = mean - disc
    ratio = np.where(mean > 0, lam_min / np.maximum(mean + disc, 1e-12), 0.0)
    theta = 0.5 * np.arctan2(2 * b, a - d)
    return lam_min, ratio, np.column_stack([np.cos(theta), np.sin(theta)])


def corner_cap(config: MotionConfig, width_px: int, height_px: int) -> int:
    """Most corners kept in a ``width_px`` x ``height_px`` image: ``max_features``, scaled up
    by the area beyond ``max_features_area_px`` so a larger image is covered as densely."""
    if config.max_features_area_px is None:
        return config.max_features
    return max(config.max_features, int(config.max_features * width_px * height_px / config.max_features_area_px))


def _select_corners(grey: np.ndarray, config: MotionConfig) -> tuple[np.ndarray, np.ndarray]:
    """:func:`detect_corners` plus each corner's structure (n, 3): the unit direction of λmax
    and λmin/λmax (``MotionEstimate.structure``)."""
    kps = cv2.FastFeatureDetector_create(config.fast_threshold, True).detect(grey)
    if not kps:
        return np.zeros((0, 2), np.float32), np.zeros((0, 3))
    pts = cv2.KeyPoint_convert(kps)
    strength, ratio, normal = _structure_tensor_at(grey, pts)
    col_row = (pts // config.cell_px).astype(np.int64)
    cell = col_row[:, 1] * (grey.shape[1] // config.cell_px + 1) + col_row[:, 0]
    order = np.lexsort((-strength, cell))  # by cell, strongest first within a cell
    c = cell[order]
    starts = np.flatnonzero(np.r_[True, c[1:] != c[:-1]])
    rank = np.arange(len(c)) - np.repeat(starts, np.diff(np.r_[starts, len(c)]))
    sel = rank < config.per_cell
    keep = order[sel]
    cap = corner_cap(config, grey.shape[1], grey.shape[0])
    if len(keep) > cap:
        keep = keep[np.lexsort((-strength[keep], rank[sel]))[:cap]]
    return np.ascontiguousarray(pts[keep]), np.column_stack([normal, ratio])[keep]


def _edge_normal(structure: np.ndarray, config: MotionConfig) -> np.ndarray:
    """Each corner's edge normal (n, 2) where it is edge-like (λmin/λmax below
    ``min_corner_ratio``), NaN for corner-like ones."""
    return np.where((structure[:, 2] < config.min_corner_ratio)[:, None], structure[:, :2], np.nan)


def detect_corners(grey: np.ndarray, config: MotionConfig) -> np.ndarray:
    """FAST corners spread over the image, (n, 2) float32.

    Keeps the ``per_cell`` strongest (Shi-Tomasi λmin, what LK's accuracy depends on, rather
    than FAST's contrast score) per ``cell_px`` square so that strong texture does not starve
    bland areas (LMedS needs the background to dominate) while each small vehicle still gets a
    few corners. Over the cap (:func:`corner_cap`), cell winners go before runners-up and strong
    before weak.
    """
    return _select_corners(grey, config)[0]


def _lk_kwargs(config: MotionConfig, seeded: bool) -> dict:
    # A seed already holds the large motion: LK only has to absorb its error.
    level = min(config.lk_max_level, config.lk_seeded_max_level) if seeded else config.lk_max_level
    return dict(
        winSize=(config.lk_win_px, config.lk_win_px),
        maxLevel=level,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, config.lk_max_iter, 0.03),
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
    )


@dataclass(slots=True)
class _Flow:
    """One LK pass over every corner, its forward-backward check done on a subset so far.

    ``ok``: tracked forward and, where ``checked``, back to within ``fb_max_px`` of its start.
    """

    grey_prev: np.ndarray
    grey_cur: np.ndarray
    pts_prev_px: np.ndarray
    pts_cur_px: np.ndarray
    seed_px: np.ndarray
    ok: np.ndarray
    checked: np.ndarray
    config: MotionConfig
    seeded: bool

    @classmethod
    def forward(
        cls, grey_prev: np.ndarray, grey_cur: np.ndarray, pts_prev_px: np.ndarray, config: MotionConfig,
        guess_cur_px: np.ndarray | None = None,
    ) -> _Flow:
        p0 = pts_prev_px.reshape(-1, 1, 2)
        seed = p0.copy() if guess_cur_px is None else guess_cur_px.reshape(-1, 1, 2).astype(np.float32)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(grey_prev, grey_cur, p0, seed, **_lk_kwargs(config, guess_cur_px is not None))
        n = len(pts_prev_px)
        return cls(grey_prev, grey_cur, pts_prev_px.reshape(-1, 2), p1.reshape(-1, 2), seed.reshape(-1, 2),
                   st.ravel() == 1, np.zeros(n, bool), config, guess_cur_px is not None)

    def check(self, idx: np.ndarray) -> None:
        """Forward-backward check of the tracks ``idx`` not yet checked.

        The backward pass is seeded with the forward seed's displacement reversed, so a large
        seeded pan is checked fairly."""
        idx = np.asarray(idx, np.intp)
        idx = idx[self.ok[idx] & ~self.checked[idx]]
        self.checked[idx] = True
        if len(idx) == 0:
            return
        p0 = self.pts_prev_px[idx].reshape(-1, 1, 2)
        p1 = self.pts_cur_px[idx].reshape(-1, 1, 2)
        back = (p1 - (self.seed_px[idx].reshape(-1, 1, 2) - p0)).astype(np.float32)
        p0b, st, _ = cv2.calcOpticalFlowPyrLK(self.grey_cur, self.grey_prev, p1, back,
                                              **_lk_kwargs(self.config, self.seeded))
        fb = np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1)
        self.ok[idx] = (st.ravel() == 1) & (fb < self.config.fb_max_px)

    def check_all(self) -> _Flow:
        self.check(np.arange(len(self.ok)))
        return self

    def check_suspects(self, h: np.ndarray, edge_normal: np.ndarray) -> None:
        """Check the tracks that could be outliers of ``h``: residual (across the edge, for
        edge-like corners) over the lowest outlier bound, ``k_sigma * min_sigma_px``."""
        idx = np.flatnonzero(self.ok & ~self.checked)
        if len(idx) == 0:
            return
        residual = _residual(h, self.pts_prev_px[idx], self.pts_cur_px[idx], edge_normal[idx])
        self.check(idx[residual > self.config.k_sigma * self.config.min_sigma_px])


def _track(
    grey_prev: np.ndarray,
    grey_cur: np.ndarray,
    pts_prev_px: np.ndarray,
    config: MotionConfig,
    guess_cur_px: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`track_corners` as (survivor mask (n,), current positions (n, 2) of all points)."""
    flow = _Flow.forward(grey_prev, grey_cur, pts_prev_px, config, guess_cur_px).check_all()
    return flow.ok, flow.pts_cur_px


def track_corners(
    grey_prev: np.ndarray,
    grey_cur: np.ndarray,
    pts_prev_px: np.ndarray,
    config: MotionConfig,
    guess_cur_px: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """LK forward, then backward; keep tracks that return within ``fb_max_px``.

    ``guess_cur_px`` seeds the forward pass (OPTFLOW_USE_INITIAL_FLOW); the backward pass is
    seeded with the same displacement reversed, so a large seeded pan is checked fairly. Seeded
    passes use at most ``lk_seeded_max_level`` pyramid levels. Returns the surviving ``(pts_prev_px, pts_cur_px)``.
    """
    good, p1 = _track(grey_prev, grey_cur, pts_prev_px, config, guess_cur_px)
    return pts_prev_px[good], p1[good]


def robust_sigma(residual_px: np.ndarray) -> float:
    """Eq. (1): ``1.4826 (1 + 5/(n − 4)) sqrt(median(r²))``; NaN for n ≤ 4."""
    n = len(residual_px)
    if n <= 4:
        return float("nan")
    return float(1.4826 * (1.0 + 5.0 / (n - 4)) * np.sqrt(np.median(np.square(residual_px))))


def mean_displacement_px(h_a: np.ndarray, h_b: np.ndarray, image_size: tuple[int, int]) -> float:
    """Mean distance between where two homographies send a 3x3 grid over a (w, h) image."""
    w, h = image_size
    gx, gy = np.meshgrid([0.0, w / 2, w], [0.0, h / 2, h])
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    d = np.linalg.norm(apply_homography(h_a, grid) - apply_homography(h_b, grid), axis=1)
    return float(np.mean(d)) if np.all(np.isfinite(d)) else float("inf")


def _plausible(h: np.ndarray | None, image_size: tuple[int, int]) -> bool:
    """Finite, orientation-preserving, and the image keeps between 1/4 and 4 times its area."""
    if h is None or not np.all(np.isfinite(h)) or abs(h[2, 2]) < 1e-12:
        return False
    w, hh = image_size
    q = apply_homography(h, np.array([[0.0, 0.0], [w, 0.0], [w, hh], [0.0, hh]]))
    if not np.all(np.isfinite(q)):
        return False
    x, y = q[:, 0], q[:, 1]
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    return 0.25 <= area / (w * hh) <= 4.0


_Judged = tuple[np.ndarray, float, np.ndarray]


def _residual(h: np.ndarray, p0: np.ndarray, p1: np.ndarray, edge_normal: np.ndarray | None) -> np.ndarray:
    """Distance of each track from where ``h`` sends its start; across the edge only where
    ``edge_normal`` is finite (see :func:`_judge`)."""
    r = p1 - apply_homography(h, p0)
    residual = np.linalg.norm(r, axis=1)
    if edge_normal is not None:
        edge = np.isfinite(edge_normal[:, 0])
        residual[edge] = np.abs(np.einsum("ij,ij->i", r[edge], edge_normal[edge]))
    return residual


def _judge(
    h: np.ndarray,
    p0: np.ndarray,
    p1: np.ndarray,
    config: MotionConfig,
    background: np.ndarray | None = None,
    edge_normal: np.ndarray | None = None,
) -> _Judged:
    """Residuals under ``h``, robust sigma (floored) and the outlier mask.

    ``background`` picks the points sigma is estimated on (default: all, as in eq. (1)). Where
    ``edge_normal`` is finite the corner lies on a straight edge, along which LK may slide
    (the aperture problem): only the residual across the edge is trusted there.
    """
    residual = _residual(h, p0, p1, edge_normal)
    sigma = robust_sigma(residual if background is None else residual[background])
    if np.isnan(sigma):
        return residual, sigma, np.zeros(len(p0), bool)
    sigma = max(sigma, config.min_sigma_px)
    return residual, sigma, residual > config.k_sigma * sigma


def _result(
    h: np.ndarray | None,
    n_features: int,
    p0: np.ndarray,
    p1: np.ndarray,
    prior_used: PriorUse,
    status: MotionStatus,
    config: MotionConfig,
    judged: _Judged | None = None,
    structure: np.ndarray | None = None,
) -> MotionEstimate:
    """The estimate for tracks ``p0`` -> ``p1`` with their ``structure``; judged against ``h``
    here (edge-like corners across their edge) unless ``judged`` already holds the result."""
    p0 = np.asarray(p0, np.float64).reshape(-1, 2)
    p1 = np.asarray(p1, np.float64).reshape(-1, 2)
    if structure is not None:
        structure = np.asarray(structure, np.float64).reshape(-1, 3)
    if h is None:
        residual, sigma, outlier = np.full(len(p0), np.nan), float("nan"), np.zeros(len(p0), bool)
    elif judged is not None:
        residual, sigma, outlier = judged
    else:
        normal = None if structure is None else _edge_normal(structure, config)
        residual, sigma, outlier = _judge(h, p0, p1, config, None, normal)
    return MotionEstimate(
        H=h, n_features=n_features, n_inliers=int(np.count_nonzero(~outlier)) if h is not None else 0,
        points_prev_px=p0, points_cur_px=p1, residual_px=residual, outlier_mask=outlier,
        sigma_px=sigma, prior_used=prior_used, status=status, ok=h is not None, structure=structure,
    )


def _spread_subset(n: int, cap: int) -> np.ndarray:
    """At most ``cap`` indices spread evenly over ``range(n)`` (corners come cell by cell)."""
    return np.arange(n) if n <= cap else np.unique(np.linspace(0, n - 1, cap).round().astype(np.intp))


def _fit(
    p0: np.ndarray, p1: np.ndarray, edge_normal: np.ndarray, config: MotionConfig, image_size: tuple[int, int]
) -> np.ndarray | None:
    """LMedS homography on a spread subset of the corner-like tracks (all, if too few are),
    normalised; None with fewer than ``min_tracked`` tracks or when implausible."""
    if len(p0) < config.min_tracked:
        return None
    fit = np.flatnonzero(np.isnan(edge_normal[:, 0]))
    if len(fit) < config.min_tracked:
        fit = np.arange(len(p0))
    fit = fit[_spread_subset(len(fit), config.lmeds_max_points)]
    h, _ = cv2.findHomography(p0[fit], p1[fit], cv2.LMEDS)
    return h / h[2, 2] if _plausible(h, image_size) else None


def estimate_motion(
    prev_image: np.ndarray,
    cur_image: np.ndarray,
    config: MotionConfig,
    prior: HomographyPrior | None = None,
) -> MotionEstimate:
    """Background homography prev → cur with its residuals and outliers.

    Corners on straight edges (see :func:`_judge`) are left out of the fit when enough others
    remain, and judged by their residual across the edge only. LMedS runs on at most
    ``lmeds_max_points`` corners spread over the image (its cost grows with the point count;
    the median does not need them all); every corner is then judged against the fit. Only the
    tracks that fit could call outliers are checked forward-backward (see ``fb_check_all``).

    Never raises on content (blank, textureless, different sizes): those come back as a
    ``status`` with ``ok=False`` (or a confident prior standing in). Raises ``ValueError`` only
    for images that are not uint8 grey/BGR.
    """
    g0, g1 = to_grey(prev_image), to_grey(cur_image)
    none2 = np.zeros((0, 2))
    use = PriorUse.NONE if prior is None else PriorUse.SEEDED

    def fail(
        status: MotionStatus, n_feat: int, p0: np.ndarray, p1: np.ndarray, tracked_structure: np.ndarray | None = None,
    ) -> MotionEstimate:
        if prior is not None and prior.confident and status != MotionStatus.SIZE_MISMATCH:
            return _result(np.asarray(prior.H, float), n_feat, p0, p1, PriorUse.STOOD_IN, status, config,
                           structure=tracked_structure)
        return _result(None, n_feat, p0, p1, use, status, config, structure=tracked_structure)

    if g0.shape != g1.shape:
        return fail(MotionStatus.SIZE_MISMATCH, 0, none2, none2)
    size = (g0.shape[1], g0.shape[0])
    pts, structure = _select_corners(g0, config)
    normal = _edge_normal(structure, config)
    n_feat = len(pts)
    if n_feat < config.min_features:
        return fail(MotionStatus.TOO_FEW_FEATURES, n_feat, none2, none2)

    flow = _Flow.forward(g0, g1, pts, config, None if prior is None else apply_homography(prior.H, pts))

    def tracked(check_all: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if check_all:  # a failure's points may all be judged against a prior standing in
            flow.check_all()
        return pts[flow.ok], flow.pts_cur_px[flow.ok], normal[flow.ok]

    for full in (config.fb_check_all, True):
        h = None
        if not full:
            h = _fit(*tracked(), config, size)
            if h is not None:
                n_forward = np.count_nonzero(flow.ok)
                flow.check_suspects(h, normal)
                if n_forward - np.count_nonzero(flow.ok) > config.fb_refit_share * n_forward:
                    h = None  # many bad tracks (a fast pan, blur): they may have led the fit
        if h is None:  # every track checked before the fit
            flow.check_all()
            if prior is not None and np.count_nonzero(flow.ok) < n_feat // 2:
                # The seeded pass lost most corners: does the image disagree?
                plain = _Flow.forward(g0, g1, pts, config).check_all()
                if np.count_nonzero(plain.ok) > np.count_nonzero(flow.ok):
                    flow, use = plain, PriorUse.REJECTED
            h = _fit(*tracked(), config, size)
        p0, p1, nrm = tracked()
        judged = None if h is None else _judge(h, p0, p1, config, None, nrm)
        status = (MotionStatus.TOO_FEW_TRACKED if len(p0) < config.min_tracked
                  else MotionStatus.DEGENERATE if judged is None
                  else MotionStatus.TOO_FEW_INLIERS if np.count_nonzero(~judged[2]) < config.min_tracked
                  else MotionStatus.POOR_FIT if judged[1] > config.max_sigma_px else MotionStatus.OK)
        if status == MotionStatus.OK or flow.checked.all():
            break
        # The selective way failed: the full way, on the same forward tracks, may yet succeed.
    if status != MotionStatus.OK:
        return fail(status, n_feat, *tracked(True)[:2], structure[flow.ok])

    if prior is not None and prior.confident and use == PriorUse.SEEDED:
        bound = config.prior_max_disagreement_px
        if mean_displacement_px(h, prior.H, size) > bound:
            if np.mean(np.linalg.norm(apply_homography(prior.H, p0) - p1, axis=1) <= bound) >= config.prior_min_support:
                # LMedS followed something else; sigma comes from the prior's background.
                h, use = np.asarray(prior.H, float), PriorUse.VETOED_ESTIMATE_USED_PRIOR
                flow.check_suspects(h, normal)
                p0, p1, nrm = tracked()
                fits_prior = np.linalg.norm(apply_homography(h, p0) - p1, axis=1) <= bound
                judged = _judge(h, p0, p1, config, fits_prior, nrm)
            else:
                use = PriorUse.REJECTED
    return _result(h, n_feat, p0, p1, use, MotionStatus.OK, config, judged, structure=structure[flow.ok])
