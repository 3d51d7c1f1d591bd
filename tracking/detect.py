"""Moving-target detection: cluster the motion outliers into boxes, then demand persistence.

Paper §3: the outliers of the background homography are clustered with DBSCAN and the clusters
are the candidate targets; a candidate becomes a detection only after it persists for a few
frames (authors' code: tracked in more than 3 frames, dropped after 3 missed), which rejects
flukes of false matches and motion-estimation errors.

On top of the paper, each measured with ``python -m bench.detect``: DBSCAN clusters position
plus weighted residual flow, so vehicles passing each other separate; sparse corner hulls are
grown to the motion-compensated frame difference (:func:`refine_box`), since a vehicle's few
corners cover only part of its silhouette, and the boxes of vehicles that moved far enough to
show their whole silhouette there are fitted to it, since a padded corner hull is neither the
vehicle's size nor centred on it (a slow vehicle against an older frame, which the pipeline
keeps for it); the two ends of a bland vehicle (a black car, a
truck's box: corners only at the ends) are joined when they move alike, along that motion, with
the vehicle's shade between them rather than the road's (:func:`_merge_fragments`); a cluster
that DBSCAN chained across several vehicles (a convoy, cars side by side) is cut where road
runs between them from side to side (:func:`_split_convoys`); corners
on a moving cast shadow (the ground's texture under a gain) are left out of boxes
(:func:`shadow_at`), since a shadow moves with its vehicle but is not part of it; and a
confirmed candidate missed for a frame or two is still reported at its carried box (``coast``),
bridging single-frame dropouts; boxes are carried by the homography and by the median of
their last residual flows (``carry_flow``), so a missed car is reported where it drove to.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
import scipy.sparse
import sklearn
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

try:  # DBSCAN's own clustering, without the estimator's per-call input checks (see dbscan_labels)
    from sklearn.cluster._dbscan_inner import dbscan_inner as _dbscan_inner
except ImportError:  # a scikit-learn that moved it: the estimator, slower on small sets
    _dbscan_inner = None

from tracking.config import DetectConfig
from tracking.geometry import apply_homography, apply_homography_in_front
from tracking.types import Detections, MotionEstimate

__all__ = [
    "refine_box",
    "refine_boxes",
    "shadow_maps",
    "shadow_pixels",
    "shadow_at",
    "cluster_outliers",
    "dbscan_labels",
    "detect_moving",
    "Candidate",
    "CandidateSet",
    "carry_boxes",
    "update_persistence",
]


def _empty() -> Detections:
    return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=int), np.zeros((0, 2)))


def _roi(xyxy_px: np.ndarray, margin_px: float, shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    """Integer window around a box, grown by ``margin_px`` and clipped to the image."""
    x0, y0, x1, y1 = (float(v) for v in xyxy_px)
    hgt, wid = shape[:2]
    return (int(max(np.floor(x0 - margin_px), 0)), int(max(np.floor(y0 - margin_px), 0)),
            int(min(np.ceil(x1 + margin_px), wid)), int(min(np.ceil(y1 + margin_px), hgt)))


def _shadow_window(c: np.ndarray, w: np.ndarray, m: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                   in_gain: np.ndarray, sums, config: DetectConfig) -> np.ndarray:
    """The shadow test of :func:`shadow_maps` on window sums: ``sums`` takes a list of arrays and
    sums each over every window (box filters over maps, or a sum over each corner's patch, only
    where the answer is wanted); the test itself is on those sums."""
    mc, mw, md = m * c, m * w, m * (c - w)
    mgx, mgy = m * gx, m * gy
    n, sc, sw, scc, sww, scw, s_gain, dd, dw, axx, axy, ayy, bx, by = sums([
        m, mc, mw, mc * c, mw * w, mc * w, m * in_gain.astype(np.float32), md * (c - w), md * w,
        mgx * gx, mgx * gy, mgy * gy, md * gx, md * gy])
    inv_n = 1.0 / np.maximum(n, 1.0)
    vc = scc - sc * sc * inv_n
    vw = sww - sw * sw * inv_n
    cov = scw - sc * sw * inv_n
    # Variance floor: 4 grey levels std per changed pixel, below which texture is not measurable.
    floor = 16.0 * n
    ok = (n >= config.shadow_win_px) & (vc > floor) & (vw > floor)
    ncc = cov / np.sqrt(np.maximum(vc * vw, 1e-6))
    share = s_gain * inv_n
    # A smooth dark object shifted by less than its blur also correlates with its previous
    # self; but its change is a shift (d = -f . grad), a shadow's a gain on the texture (d ∝ w).
    # A shadow's edge is a shift too, so the gain fit need only be not much worse.
    res_gain = dd - dw * dw / np.maximum(sww, 1e-6)
    det = np.maximum(axx * ayy - axy * axy, 1e-6)
    res_shift = dd - (ayy * bx * bx - 2 * axy * bx * by + axx * by * by) / det
    return ok & (ncc >= config.shadow_ncc_min) & (share >= 0.5) & (res_gain <= config.shadow_gain_vs_shift * res_shift)


def _in_gain(c: np.ndarray, w: np.ndarray, config: DetectConfig) -> np.ndarray:
    """Pixels whose change is a shadow's gain: darkened within the range, or brightened by its inverse."""
    gain = (c + 1.0) / (w + 1.0)
    lo, hi = config.shadow_gain_min, config.shadow_gain_max
    return ((gain >= lo) & (gain <= hi)) | ((gain >= 1.0 / hi) & (gain <= 1.0 / lo))


def shadow_maps(
    cur: np.ndarray, warped: np.ndarray, changed: np.ndarray, config: DetectConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Where the change between two registered grey windows looks like a moving cast shadow.

    A shadow arriving on the ground darkens it by a gain (``shadow_gain_min``..``_max``), one
    leaving brightens it by the inverse, and either way the ground's texture stays: within a
    ``shadow_win_px`` window the changed pixels of this frame and the warped previous one are
    strongly correlated (>= ``shadow_ncc_min``), whereas a vehicle's body replaces the texture;
    and a gain explains the change within ``shadow_gain_vs_shift`` times as well as a shift.
    Returns ``(window, pixel)``: ``window`` marks pixels whose surroundings changed like a
    shadow (what a corner is judged by, see :func:`shadow_at`), ``pixel`` the changed pixels
    that are themselves a shadow's gain (what a box may not grow into). A window with fewer
    than ``shadow_win_px`` changed pixels, or flat on either side, is not called a shadow.
    """
    c = cur.astype(np.float32)
    w = warped.astype(np.float32)
    m = changed.astype(np.float32)
    in_gain = _in_gain(c, w, config)
    mean = 0.5 * (c + w)
    gx = cv2.Sobel(mean, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
    gy = cv2.Sobel(mean, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
    k = (config.shadow_win_px, config.shadow_win_px)

    def sums(maps: list[np.ndarray]) -> list[np.ndarray]:
        return [cv2.boxFilter(a, cv2.CV_32F, k, normalize=False, borderType=cv2.BORDER_CONSTANT) for a in maps]

    window = _shadow_window(c, w, m, gx, gy, in_gain, sums, config)
    return window, changed & in_gain & window


def _reflect(i: np.ndarray, n: int) -> np.ndarray:
    """Indices past either end mirrored as OpenCV's default border (BORDER_REFLECT_101) does."""
    i = np.abs(i)
    return np.where(i > n - 1, 2 * (n - 1) - i, i)


def shadow_pixels(cur: np.ndarray, warped: np.ndarray, changed: np.ndarray, config: DetectConfig,
                  among: np.ndarray | None = None) -> np.ndarray:
    """:func:`shadow_maps`' ``pixel`` map alone, judged only ``among`` these pixels (default:
    all): what box refinement needs, which asks only about the pixels it would call moving.

    Only changed pixels enter the test's window sums and only the changed pixels in a shadow's
    gain can be marked, a few percent of a refinement canvas, so the sums are taken over the
    changed pixels around each such pixel (one sparse product), not as box filters over
    whole maps; float32 sums as theirs, the test's differences then in float64.
    """
    out = np.zeros(changed.shape, bool)
    ys, xs = np.nonzero(changed)
    if len(ys) == 0:
        return out
    hgt, wid = changed.shape
    c = cur[ys, xs].astype(np.float64)
    w = warped[ys, xs].astype(np.float64)
    in_gain = _in_gain(c, w, config)
    at = np.flatnonzero(in_gain if among is None else in_gain & among[ys, xs])
    if len(at) == 0:
        return out

    def mean(y: np.ndarray, x: np.ndarray) -> np.ndarray:
        return 0.5 * (cur[y, x].astype(np.float64) + warped[y, x])

    gx = 0.5 * (mean(ys, _reflect(xs + 1, wid)) - mean(ys, _reflect(xs - 1, wid)))
    gy = 0.5 * (mean(_reflect(ys + 1, hgt), xs) - mean(_reflect(ys - 1, hgt), xs))
    r = config.shadow_win_px // 2
    stride = wid + 2 * r
    index = np.full((hgt + 2 * r) * stride, -1, np.int32)  # changed pixel -> its row in the sums' table
    flat = (ys + r) * stride + (xs + r)
    index[flat] = np.arange(len(ys), dtype=np.int32)
    d = np.arange(-r, r + 1)
    offsets = (d[:, None] * stride + d[None, :]).ravel()
    near = index[flat[at][:, None] + offsets]  # (P, win²): each pixel's changed neighbours, -1 for others
    valid = near >= 0
    cols = near[valid]  # row by row, as CSR wants them
    indptr = np.zeros(len(at) + 1, np.intp)
    np.cumsum(np.count_nonzero(valid, axis=1), out=indptr[1:])
    window = scipy.sparse.csr_matrix((np.ones(len(cols), np.float32), cols, indptr), shape=(len(at), len(ys)))

    def sums(columns: list[np.ndarray]) -> list[np.ndarray]:
        # float32 sums (as the maps' box filters take them) of grey-level products: exact to
        # well under a grey level over a window; the test's differences are then in float64.
        return list((window @ np.column_stack(columns).astype(np.float32)).T.astype(np.float64))

    out[ys[at], xs[at]] = _shadow_window(c, w, np.ones(len(ys)), gx, gy, in_gain, sums, config)
    return out


def shadow_at(
    points_px: np.ndarray, grey_prev: np.ndarray, grey_cur: np.ndarray, h_prev_to_cur: np.ndarray,
    config: DetectConfig,
) -> np.ndarray:
    """Which corners sit where the change looks like a moving cast shadow: :func:`shadow_maps`'
    ``window`` at each corner's pixel, computed on that pixel's window alone.

    One gather of every corner's patch (the previous frame sampled through the homography)
    instead of a map per cluster: a frame's corners are judged in one pass, not one per blob.
    """
    pts = np.asarray(points_px, float).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0, bool)
    r = config.shadow_win_px // 2 + 1  # the window plus one pixel for the gradient
    hgt, wid = grey_cur.shape[:2]
    ix = np.clip(np.rint(pts[:, 0]).astype(int), 0, wid - 1)
    iy = np.clip(np.rint(pts[:, 1]).astype(int), 0, hgt - 1)
    d = np.arange(-r, r + 1)
    shape = (len(pts), len(d), len(d))  # (corner, row, column)
    xs = np.broadcast_to(np.clip(ix[:, None] + d, 0, wid - 1)[:, None, :], shape)
    ys = np.broadcast_to(np.clip(iy[:, None] + d, 0, hgt - 1)[:, :, None], shape)
    cur = grey_cur[ys, xs].astype(np.float32)
    # The previous frame where each patch pixel was: what warpPerspective of a window gives.
    grid = np.stack([xs, ys], axis=-1).astype(np.float32).reshape(len(pts), -1, 2)  # a row per corner
    src = cv2.perspectiveTransform(grid, np.linalg.inv(h_prev_to_cur))
    warped = np.concatenate([  # remap takes fewer than 32767 rows
        cv2.remap(grey_prev, chunk[..., 0], chunk[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        for chunk in np.array_split(src, -(-len(pts) // 30000))]).reshape(shape).astype(np.float32)
    mean = 0.5 * (cur + warped)
    gx = 0.5 * (mean[:, 1:-1, 2:] - mean[:, 1:-1, :-2])
    gy = 0.5 * (mean[:, 2:, 1:-1] - mean[:, :-2, 1:-1])
    c, w = cur[:, 1:-1, 1:-1], warped[:, 1:-1, 1:-1]
    m = (np.abs(c - w) > config.refine_diff_min).astype(np.float32)
    return _shadow_window(c, w, m, gx, gy, _in_gain(c, w, config), lambda maps: [a.sum(axis=(1, 2)) for a in maps],
                          config)


def _grow_or_fit(boxes: np.ndarray, flows: np.ndarray, blobs: np.ndarray, owner: np.ndarray,
                 cores: np.ndarray, fit: np.ndarray) -> np.ndarray:
    """Each (m, 4) box against the moving blobs (image xyxy, ``owner`` = which box's window
    each came from) that touch it, given its (m, 2) residual flow over the baseline:

    * grown (``fit`` False): the box takes in those blobs, then its trailing side is pulled in
      by the flow, never inside the box itself;
    * fitted (``fit`` True): the box of those blobs and of its core (the corners' own extent:
      the silhouette can miss a low-contrast side, the corners cannot be off the vehicle), the
      trailing side then pulled in by the flow, by at most half the box.

    A box no blob touches stays as it is. All boxes at once: (m, 4)."""
    out = boxes.astype(float, copy=True)
    b = boxes[owner]
    touch = ((blobs[:, 0] <= b[:, 2] + 1) & (blobs[:, 2] >= b[:, 0] - 1)
             & (blobs[:, 1] <= b[:, 3] + 1) & (blobs[:, 3] >= b[:, 1] - 1))
    lo = np.full((len(boxes), 2), np.inf)
    hi = np.full((len(boxes), 2), -np.inf)
    np.minimum.at(lo, owner[touch], blobs[touch, :2])
    np.maximum.at(hi, owner[touch], blobs[touch, 2:])
    hit = np.isfinite(lo[:, 0])
    base = np.where(fit[:, None], cores, boxes)  # what the blobs' extent is joined with
    ext = np.hstack([np.minimum(lo, base[:, :2]), np.maximum(hi, base[:, 2:])])
    forward = flows > 0  # per axis: the trailing side is the low one
    pull = np.where(fit[:, None], np.minimum(np.abs(flows), 0.5 * (ext[:, 2:] - ext[:, :2])), np.abs(flows))
    low = np.where(forward, ext[:, :2] + pull, ext[:, :2])
    high = np.where(forward, ext[:, 2:], ext[:, 2:] - pull)
    grown = ~fit[:, None]  # a grown box's pull stops at the box itself
    low = np.where(grown & forward, np.minimum(low, boxes[:, :2]), low)
    high = np.where(grown & ~forward, np.maximum(high, boxes[:, 2:]), high)
    out[hit] = np.hstack([low, high])[hit]
    return out


def _refine_margin(xyxy_px: np.ndarray, config: DetectConfig) -> float:
    x0, y0, x1, y1 = (float(v) for v in xyxy_px)
    return config.refine_margin_px + 0.5 * max(x1 - x0, y1 - y0)


def _pack(sizes: list[tuple[int, int]], pad: int) -> tuple[list[tuple[int, int]], tuple[int, int]]:
    """Shelf packing of (w, h) tiles, tallest first, each with ``pad`` px around it, into rows
    about as wide as the canvas is tall: each tile's top-left and the canvas's (h, w)."""
    area = sum((w + 2 * pad) * (h + 2 * pad) for w, h in sizes)
    width = max([int(math.sqrt(area))] + [w + 2 * pad for w, _ in sizes])
    at: list[tuple[int, int]] = [(0, 0)] * len(sizes)
    x = y = shelf = 0
    for i in sorted(range(len(sizes)), key=lambda i: -sizes[i][1]):
        w, h = sizes[i][0] + 2 * pad, sizes[i][1] + 2 * pad
        if x + w > width:
            x, y, shelf = 0, y + shelf, 0
        at[i] = (x + pad, y + pad)
        x, shelf = x + w, max(shelf, h)
    return at, (y + shelf, width)


def refine_boxes(
    xyxy_px: np.ndarray,
    flow_px: np.ndarray,
    grey_prev: np.ndarray,
    grey_cur: np.ndarray,
    h_prev_to_cur: np.ndarray,
    config: DetectConfig,
    core_xyxy_px: np.ndarray | None = None,
    history: Sequence[tuple[np.ndarray, np.ndarray]] = (),
) -> np.ndarray:
    """:func:`refine_box` for (m, 4) boxes, their (m, 2) flows and (m, 4) cores at once: (m, 4) boxes.

    Each box's window is cut out (this frame, and the previous one warped onto it) and the
    windows are packed into one canvas, apart by more than the shadow test's reach and each
    with a one-pixel mirrored rim (what a lone window's gradients see at its edges), so one
    pass of the difference, shadow and blob maps over the canvas gives every window its own
    result: a few dozen array operations a frame rather than a few dozen per box.

    ``history`` holds older frames, (grey, H older→cur) for 2, 3, ... frames back: a blob too
    slow to move ``refine_fit_speed_px`` since the last frame is differenced against the most
    recent one it has moved that far since (at most ``refine_max_baseline`` back), with its
    flow scaled to that baseline, and fitted when it has moved that far.
    """
    boxes = np.asarray(xyxy_px, float).reshape(-1, 4)
    sources = [(grey_prev, h_prev_to_cur), *history[: config.refine_max_baseline - 1]]
    flow = np.asarray(flow_px, float).reshape(-1, 2)
    speed = np.hypot(flow[:, 0], flow[:, 1])
    base = np.ones(len(flow), np.intp)  # frames back each blob is differenced against
    if np.isfinite(config.refine_fit_speed_px):  # (inf: never fitted, the last frame as growing always was)
        with np.errstate(divide="ignore", invalid="ignore"):
            need = np.ceil(config.refine_fit_speed_px / speed)  # to have moved that far
        base = np.clip(np.nan_to_num(need, nan=1.0, posinf=len(sources)), 1, len(sources)).astype(np.intp)
    flows = flow * base[:, None]
    cores = boxes if core_xyxy_px is None else np.asarray(core_xyxy_px, float).reshape(-1, 4)
    out = boxes.copy()
    rois = [_roi(b, _refine_margin(b, config), grey_cur.shape) for b in boxes]
    use = [i for i, r in enumerate(rois) if r[2] - r[0] >= 3 and r[3] - r[1] >= 3]
    if not use:
        return out
    pad = config.shadow_win_px // 2 + 2  # the rim, then zeros past the box filter's reach
    sizes = [(rois[i][2] - rois[i][0], rois[i][3] - rois[i][1]) for i in use]
    at, shape = _pack(sizes, pad)
    cur_c = np.zeros(shape, np.uint8)
    warped_c = np.zeros(shape, np.uint8)
    tile = np.full(shape, -1, np.intp)  # which window each canvas pixel belongs to, -1 between
    for t, (i, (ox, oy), (w, h)) in enumerate(zip(use, at, sizes)):
        rx0, ry0 = rois[i][:2]
        shift = np.array([[1.0, 0.0, -rx0], [0.0, 1.0, -ry0], [0.0, 0.0, 1.0]])
        src, h_src = sources[base[i] - 1]
        warped = cv2.warpPerspective(src, shift @ h_src, (w, h),
                                     flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        rim = (1, 1, 1, 1, cv2.BORDER_REFLECT_101)
        cur_c[oy - 1:oy + h + 1, ox - 1:ox + w + 1] = cv2.copyMakeBorder(grey_cur[ry0:ry0 + h, rx0:rx0 + w], *rim)
        warped_c[oy - 1:oy + h + 1, ox - 1:ox + w + 1] = cv2.copyMakeBorder(warped, *rim)
        tile[oy:oy + h, ox:ox + w] = t
    # Changed: by more than refine_diff_min grey levels. Moving: by more still where the patch
    # is noisy, since a difference that sub-pixel misregistration of an edge explains is not
    # motion (but a shadow's edge is where it changes, so shadows are judged on changed).
    inside = tile >= 0
    diff = cv2.absdiff(cur_c, warped_c).astype(np.float32)
    grad = np.abs(cv2.Sobel(cur_c, cv2.CV_32F, 1, 0, ksize=1)) + np.abs(cv2.Sobel(cur_c, cv2.CV_32F, 0, 1, ksize=1))
    changed = (diff > config.refine_diff_min) & inside
    moving = (diff > config.refine_diff_min + 0.5 * config.refine_misreg_px * grad) & inside
    if config.shadow:
        moving &= ~shadow_pixels(cur_c, warped_c, changed, config, among=moving)
    n, _, stats, _ = cv2.connectedComponentsWithStats(moving.astype(np.uint8), connectivity=8)
    stats = stats[1:n]
    owner = tile[stats[:, 1], stats[:, 0]]  # a blob never leaves its tile: zeros lie between
    origin = np.array([(rois[i][0] - ox, rois[i][1] - oy) for i, (ox, oy) in zip(use, at)], float).reshape(-1, 2)
    blobs = np.hstack([stats[:, :2] + origin[owner], stats[:, :2] + stats[:, 2:4] + origin[owner]])
    fit = speed * base >= config.refine_fit_speed_px
    u = np.asarray(use, np.intp)
    out[u] = _grow_or_fit(boxes[u], flows[u], blobs, owner, cores[u], fit[u])
    return out


def refine_box(
    xyxy_px: np.ndarray,
    flow_px: np.ndarray,
    grey_prev: np.ndarray,
    grey_cur: np.ndarray,
    h_prev_to_cur: np.ndarray,
    config: DetectConfig,
    core_xyxy_px: np.ndarray | None = None,
    history: Sequence[tuple[np.ndarray, np.ndarray]] = (),
) -> np.ndarray:
    """Grow or fit a corner hull to the moving silhouette seen in the motion-compensated difference.

    Corners sit inside a vehicle and are few on bland ones, so their hull is often a small part
    of it. Around the hull (margin ``refine_margin_px`` plus half its size) the previous frame is
    warped into this one by the background homography; pixels differing by more than the
    threshold (``refine_diff_min`` grey levels, or more where the patch is noisy) are what moved.
    With ``shadow``, changed pixels that :func:`shadow_maps` calls a moving cast shadow are left
    out: the shadow moves with the vehicle, but is not part of it.
    The difference holds the vehicle both where it is and where it was, so the trailing side is
    pulled in by the blob's residual flow over the two frames' interval. A blob that moved less
    than ``refine_fit_speed_px`` in that interval shows only strips at its ends, so its box only
    grows: the hull takes in the difference blobs that touch it, and the pull never goes inside
    the hull. One that moved more shows its whole silhouette, so its box is fitted: the touching
    blobs and ``core_xyxy_px`` (the corners' own extent, default the hull), the hull's padding
    not kept. The interval is one frame, or for a slow blob the shortest that ``history``
    ((grey, H older→cur) for 2, 3, ... frames back; ``refine_max_baseline`` at most) offers for
    it to have moved that far. Returns ``xyxy_px``.
    """
    core = None if core_xyxy_px is None else np.asarray(core_xyxy_px, float)[None]
    return refine_boxes(np.asarray(xyxy_px, float)[None], np.asarray(flow_px, float)[None], grey_prev, grey_cur,
                        h_prev_to_cur, config, core, history)[0]


def _exit_distance(half_wh: np.ndarray, u: np.ndarray) -> np.ndarray:
    """How far rays from boxes' centres along unit vectors ``u`` (n, 2) run inside the boxes of
    half sizes ``half_wh`` (n, 2)."""
    au = np.abs(u)
    along = au > 1e-9
    t = np.where(along, half_wh / np.where(along, au, 1.0), np.inf)
    return np.minimum(t[:, 0], t[:, 1])


def _masked_median(v: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: the upper median of the valid entries, and how many there are."""
    count = valid.sum(axis=1)
    ordered = np.sort(np.where(valid, v, np.inf), axis=1)
    return ordered[np.arange(len(v)), np.minimum(count // 2, v.shape[1] - 1)], count


_GAP_STEPS, _SIDE_STEPS = 24, 16  # most samples along the gap, and along each stretch beyond
_LINE_OFFSETS_PX = np.array([-1.5, 0.0, 1.5])  # three lines 1.5 px apart
_BAND_LIKE_SHARE = 0.875  # of the samples across a band that must look like their ground
_MAX_CUT_TRIES = 3  # longest links judged per cluster: a convoy's gap is among its longest


def _gaps_are_object(grey: np.ndarray, a_xyxy: np.ndarray, b_xyxy: np.ndarray, config: DetectConfig) -> np.ndarray:
    """For each pair of boxes (rows of ``a_xyxy`` and ``b_xyxy``): is the gap between them, on
    the line joining their centres, unlike the ground on that line beyond either box? Every gap
    pixel (9 in 10) must differ from the median of each stretch beyond (from 3 px outside the
    box, as long as a third of the gap, 4-16 px) by ``merge_min_contrast`` grey levels, the
    same way for both. The stretches beyond are what the vehicle drives on; a convoy's gap is
    more of it. Boxes with no gap between: yes. All pairs in one pass: (n,) bool."""
    a = np.asarray(a_xyxy, float).reshape(-1, 4)
    b = np.asarray(b_xyxy, float).reshape(-1, 4)
    ca, cb = (a[:, :2] + a[:, 2:]) / 2, (b[:, :2] + b[:, 2:]) / 2
    d = cb - ca
    length = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
    u = d / np.maximum(length, 1.0)[:, None]
    ta = _exit_distance((a[:, 2:] - a[:, :2]) / 2, u)
    tb = _exit_distance((b[:, 2:] - b[:, :2]) / 2, u)
    gap_len = length - ta - tb
    result = np.ones(len(a), bool)
    live = np.flatnonzero((length >= 1.0) & (gap_len >= 2.0))
    n = len(live)
    if n == 0:
        return result
    ca, u, ta, tb, gap_len, length = ca[live], u[live], ta[live], tb[live], gap_len[live], length[live]
    m = np.minimum(np.maximum(np.ceil(gap_len), 3), _GAP_STEPS)
    k = np.minimum(np.maximum(np.floor(gap_len / 3.0), 4), _SIDE_STEPS)
    j_gap, j_side = np.arange(_GAP_STEPS), np.arange(_SIDE_STEPS)
    g, s1 = _GAP_STEPS, _GAP_STEPS + _SIDE_STEPS
    steps = np.empty((n, s1 + _SIDE_STEPS))
    steps[:, :g] = ta[:, None] + 0.5 + (gap_len - 1.0)[:, None] * j_gap / (m - 1)[:, None]  # the gap, from a's centre
    steps[:, g:s1] = (length + tb)[:, None] + 3.0 + j_side  # beyond b
    steps[:, s1:] = -(ta[:, None] + 3.0 + j_side)  # beyond a
    in_step = np.empty(steps.shape, bool)
    in_step[:, :g] = j_gap < m[:, None]
    in_step[:, g:s1] = in_step[:, s1:] = j_side < k[:, None]
    ux, uy = u[:, 0, None, None], u[:, 1, None, None]
    x = ca[:, 0, None, None] + steps[:, :, None] * ux - _LINE_OFFSETS_PX * uy
    y = ca[:, 1, None, None] + steps[:, :, None] * uy + _LINE_OFFSETS_PX * ux
    h, w = grey.shape
    ok = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1) & in_step[:, :, None]
    v = grey[np.rint(np.where(ok, y, 0)).astype(np.intp), np.rint(np.where(ok, x, 0)).astype(np.intp)].astype(float)
    v, ok = v.reshape(n, -1), ok.reshape(n, -1)  # each step's three samples side by side
    gap, gap_ok = v[:, :3 * g], ok[:, :3 * g]
    gap_median, n_gap = _masked_median(gap, gap_ok)
    verdict = n_gap >= 3
    sign = np.zeros(n)
    for lo, hi in ((3 * g, 3 * s1), (3 * s1, v.shape[1])):
        ground, n_ref = _masked_median(v[:, lo:hi], ok[:, lo:hi])
        has = n_ref >= 3
        side = np.where(gap_median >= ground, 1.0, -1.0)
        unlike = (gap_ok & (side[:, None] * (gap - ground[:, None]) >= config.merge_min_contrast)).sum(axis=1)
        verdict &= ~has | (((sign == 0) | (side == sign)) & (unlike >= 0.9 * n_gap))
        sign = np.where(has, side, sign)
    result[live] = verdict & (sign != 0)
    return result


def _cluster_extents(labels: np.ndarray, idx: np.ndarray, pts: np.ndarray, flow: np.ndarray,
                     n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per cluster 0..n-1 over its corners among ``idx`` (each cluster holding at least one):
    the corners' lowest and highest x, y (n, 2 each), mean flow (n, 2) and count (n,)."""
    idx = idx[np.argsort(labels[idx], kind="stable")]
    counts = np.bincount(labels[idx], minlength=n)
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    return (np.minimum.reduceat(pts[idx], starts), np.maximum.reduceat(pts[idx], starts),
            np.add.reduceat(flow[idx], starts) / counts[:, None], counts)


def _merge_fragments(labels: np.ndarray, pts: np.ndarray, flow: np.ndarray, grey: np.ndarray,
                     config: DetectConfig) -> np.ndarray:
    """Labels with the fragments of bland vehicles joined (``DetectConfig.merge_fragments``):
    clusters into clusters, and unclustered corners (label -1) into the clusters they belong to."""
    n = int(labels.max()) + 1
    if n == 0:
        return labels
    noise = np.flatnonzero(labels < 0)
    lo, hi, fl, _ = _cluster_extents(labels, np.flatnonzero(labels >= 0), pts, flow, n)
    lo, hi, fl = np.r_[lo, pts[noise]], np.r_[hi, pts[noise]], np.r_[fl, flow[noise]]
    boxes = np.hstack([lo - config.pad_px, hi + config.pad_px])  # clusters 0..n-1, then each noise corner
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2
    speed = np.linalg.norm(fl, axis=1)
    # Every (cluster, fragment) pair's cheap tests at once; the gap is looked at only for the few left.
    c = slice(0, n)
    alike = np.linalg.norm(fl[c, None] - fl[None], axis=2) <= (
        config.merge_flow_tol_px + config.merge_flow_rel * np.maximum(speed[c, None], speed[None]))
    d = centres[None] - centres[c, None]
    along = np.abs(np.einsum("ijk,ik->ij", d, fl[c])) >= 0.7 * np.linalg.norm(d, axis=2) * speed[c, None]
    sep = np.maximum(0.0, np.maximum(boxes[None, :, :2] - boxes[c, None, 2:], boxes[c, None, :2] - boxes[None, :, 2:]))
    near = np.linalg.norm(sep, axis=2) <= config.merge_max_gap_px
    later = np.arange(len(boxes))[None] > np.arange(n)[:, None]  # each cluster pair once
    cand = alike & along & near & later & (speed[c, None] >= 0.5)  # below 0.5 px/frame: no direction to lie along
    if not cand.any():
        return labels
    pairs = np.argwhere(cand)
    # Judged on the boxes as they are; a pair with a box grown by an earlier join is judged again.
    first = _gaps_are_object(grey, boxes[pairs[:, 0]], boxes[pairs[:, 1]], config)
    grown = np.zeros(len(boxes), bool)
    parent = list(range(len(boxes)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for (i, j), object_first in zip(pairs, first):
        ri, rj = root(int(i)), root(int(j))
        if ri == rj or (j >= n and rj != j):  # a corner joins one cluster only
            continue
        joint = np.concatenate([np.minimum(boxes[ri, :2], boxes[rj, :2]), np.maximum(boxes[ri, 2:], boxes[rj, 2:])])
        if max(joint[2] - joint[0], joint[3] - joint[1]) > config.max_size_px:
            continue
        as_first = ri == i and rj == j and not grown[i] and not grown[j]
        if object_first if as_first else _gaps_are_object(grey, boxes[ri], boxes[rj], config)[0]:
            keep, gone = min(ri, rj), max(ri, rj)
            parent[gone] = keep
            boxes[keep] = joint
            grown[keep] = True
    roots = [root(k) for k in range(n)]
    new_label = {r: i for i, r in enumerate(dict.fromkeys(roots))}
    out = labels.copy()
    out[labels >= 0] = np.array([new_label[r] for r in roots])[labels[labels >= 0]]
    for m, i in enumerate(noise):
        r = root(n + m)
        if r < n:
            out[i] = new_label[r]
    return out


def _band_ground_px(grey: np.ndarray, origin: np.ndarray, u: np.ndarray, gap0: float, gap1: float,
                    back_a: float, ahead_b: float, half_width: float, config: DetectConfig) -> float:
    """The longest stretch (px) of a gap that is ground from side to side. The gap runs along
    ``origin`` + t ``u`` from t = ``gap0`` to ``gap1``, in a band ``half_width`` px either side
    of that line, sampled on lines 1 px apart. Each line's ground is the median of its own
    stretches beyond either end (from t = -(``back_a`` + 3) back and from ``ahead_b`` + 3 on, a
    third of the gap long, 4-16 px). A step is ground when 7 in 8 of its samples are within
    ``split_ground_tol`` (a share of the grey level) of their line's ground or a neighbour
    line's (markings drift across lines). Across the whole band, not just on the line: two
    cars of a convoy have road between them from side to side; a car whose roof is the road's
    shade has windows, a shaded half or its outline somewhere across it."""
    gap_len = gap1 - gap0
    if gap_len < 2.0:
        return 0.0
    m = int(min(max(math.ceil(gap_len), 3), _GAP_STEPS))
    k = int(min(max(math.floor(gap_len / 3.0), 4), _SIDE_STEPS))
    steps = np.concatenate([gap0 + 0.5 + (gap_len - 1.0) * np.arange(m) / (m - 1),
                            ahead_b + 3.0 + np.arange(k), -(back_a + 3.0 + np.arange(k))])
    r = math.ceil(half_width)
    across = np.arange(-r, r + 1, dtype=float)
    x = origin[0] + steps[:, None] * u[0] - across[None] * u[1]
    y = origin[1] + steps[:, None] * u[1] + across[None] * u[0]
    h, w = grey.shape
    ok = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    v = grey[np.rint(np.where(ok, y, 0)).astype(np.intp), np.rint(np.where(ok, x, 0)).astype(np.intp)].astype(float)
    gap, gap_ok = v[:m], ok[:m]
    n_lines = len(across)
    # Each line's ground beyond b, then beyond a: (2, lines), NaN where under 3 samples.
    ref, n_ref = _masked_median(v[m:].reshape(2, k, n_lines).transpose(0, 2, 1).reshape(2 * n_lines, k),
                                ok[m:].reshape(2, k, n_lines).transpose(0, 2, 1).reshape(2 * n_lines, k))
    ref = np.where(n_ref >= 3, ref, np.nan).reshape(2, n_lines)
    padded = np.full((2, n_lines + 2), np.nan)
    padded[:, 1:-1] = ref
    # Like its own line's ground or a neighbour's (markings drift across lines 1 px apart).
    with np.errstate(invalid="ignore"):
        off = np.fmin(np.abs(gap[None] - ref[:, None]), np.fmin(np.abs(gap[None] - padded[:, None, :-2]),
                                                               np.abs(gap[None] - padded[:, None, 2:])))
        has = np.isfinite(off) & gap_ok[None]
        near = (~has | (off <= config.split_ground_tol * ref[:, None])).all(axis=0)
    judged = has.any(axis=0)
    n_judged = judged.sum(axis=1)
    # A lane marking drifting across the band is not a vehicle: 1 in 8 samples may differ.
    like = (n_judged >= 3) & ((near & judged).sum(axis=1) >= _BAND_LIKE_SHARE * n_judged)
    run = best = 0
    for flag in like:
        run = run + 1 if flag else 0
        best = max(best, run)
    return best * (gap_len - 1.0) / (m - 1)


def _spanning_tree(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum spanning tree of (n, 2) points by Prim's algorithm from point 0, on the dense
    distances (a few dozen corners: scipy's sparse routines cost more in checks than this in
    work). Returns the order points joined, each one's parent (-1 for point 0) and the length
    of its link to it (0 for point 0)."""
    n = len(pts)
    dist = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(axis=2))
    parent = np.full(n, -1, np.intp)
    length = np.zeros(n)
    best = dist[0].copy()
    via = np.zeros(n, np.intp)
    done = np.zeros(n, bool)
    done[0] = True
    best[0] = np.inf
    order = [0]
    for _ in range(n - 1):
        v = int(np.argmin(best))
        parent[v], length[v] = via[v], best[v]
        done[v] = True
        order.append(v)
        closer = ~done & (dist[v] < best)
        best[closer], via[closer] = dist[v, closer], v
        best[v] = np.inf
    return np.array(order, np.intp), parent, length


def _may_part(pts: np.ndarray, flow: np.ndarray, config: DetectConfig) -> bool:
    """Cheap screen before the spanning tree: do the corners, projected on the cluster's motion
    or across it (on x and y when it barely moves), fall apart somewhere by a gap wide enough
    to hold ``split_min_ground_px`` of ground (plus the padding of both sides), with at least
    ``min_points`` corners either side? Most clusters are one vehicle and fail here."""
    motion = flow.mean(axis=0)
    speed = float(np.hypot(*motion))
    u = motion / speed if speed >= 0.5 else np.array([1.0, 0.0])
    t = np.sort(pts @ np.array([[u[0], -u[1]], [u[1], u[0]]]), axis=0)  # along, across
    gaps = np.diff(t, axis=0)[config.min_points - 1:len(pts) - config.min_points]
    return bool((gaps >= config.split_min_ground_px + 2 * config.pad_px).any())


def _convoy_cut(pts: np.ndarray, flow: np.ndarray, grey: np.ndarray, config: DetectConfig) -> np.ndarray | None:
    """Where one cluster's corners (n, 2; residual flows (n, 2)) split into two vehicles, if
    anywhere: the longest link (of the ``_MAX_CUT_TRIES`` longest that qualify) of their
    minimum spanning tree, at least ``split_min_gap_px`` long, whose removal leaves two sides
    of at least ``min_points`` corners with ground between them (at least
    ``split_min_ground_px`` by :func:`_band_ground_px`), seen along
    whichever parts them most of the line through their centroids (a convoy's: the road), the
    cluster's motion and across it (cars side by side). A black car's roof between its ends,
    or a grey car's windows and shaded side, are not ground. Returns the mask of the side cut
    off, or None."""
    n = len(pts)
    if n < 2 * config.min_points or not _may_part(pts, flow, config):
        return None
    order, parent, length = _spanning_tree(pts)
    long = np.flatnonzero(length >= config.split_min_gap_px)  # links by their far node (node 0 has none)
    if not len(long):
        return None
    long = long[np.argsort(-length[long], kind="stable")]
    # Cutting a link leaves the subtree below it on one side: each node's subtree.
    below = np.eye(n, dtype=bool)
    for v in order[:0:-1]:
        below[parent[v]] |= below[v]
    sides = below[long]
    n_b = sides.sum(axis=1)
    enough = np.minimum(n_b, n - n_b) >= config.min_points
    sides, n_b = sides[enough], n_b[enough]
    if not len(sides):
        return None
    # Each cut's two sides seen along whichever parts them most: the line through their
    # centroids (a convoy's: the road), the motion, or across it (cars side by side).
    c_b = sides @ pts / n_b[:, None]
    c_a = ~sides @ pts / (n - n_b)[:, None]
    origin, d = (c_a + c_b) / 2, c_b - c_a  # (the same whichever side is called a)
    motion = flow.mean(axis=0)
    axes = [d] + ([np.broadcast_to(motion, d.shape), np.broadcast_to((-motion[1], motion[0]), d.shape)]
                  if np.hypot(*motion) >= 0.5 else [])
    u = np.stack(axes, axis=1)  # (k, directions, 2)
    u = u / np.maximum(np.linalg.norm(u, axis=2, keepdims=True), 1e-9)
    u = u * np.where(np.einsum("kdj,kj->kd", u, d) < 0, -1.0, 1.0)[..., None]  # pointing from a to b
    t = np.einsum("kdj,nj->kdn", u, pts) - np.einsum("kdj,kj->kd", u, origin)[..., None]
    b_side = sides[:, None, :]
    b_lo, b_hi = np.where(b_side, t, np.inf).min(axis=2), np.where(b_side, t, -np.inf).max(axis=2)
    a_lo, a_hi = np.where(b_side, np.inf, t).min(axis=2), np.where(b_side, -np.inf, t).max(axis=2)
    j = np.argmax(b_lo - a_hi, axis=1)
    k = np.arange(len(sides))
    u, a_lo, a_hi, b_lo, b_hi = u[k, j], a_lo[k, j], a_hi[k, j], b_lo[k, j], b_hi[k, j]
    normal = np.column_stack([-u[:, 1], u[:, 0]])
    across = np.abs(np.einsum("knj,kj->kn", pts[None] - origin[:, None], normal)).max(axis=1)
    pad = config.pad_px
    for i in np.flatnonzero(b_lo - a_hi - 2 * pad >= config.split_min_ground_px)[:_MAX_CUT_TRIES]:
        if _band_ground_px(grey, origin[i], u[i], a_hi[i] + pad, b_lo[i] - pad, -a_lo[i] + pad, b_hi[i] + pad,
                           across[i] + pad, config) >= config.split_min_ground_px:
            return sides[i]
    return None


def _members(labels: np.ndarray, among: np.ndarray, n: int, at_least: int) -> list[np.ndarray]:
    """The corners (indices, ascending) of each of clusters 0..n-1 among the ``among`` mask,
    for the clusters with at least ``at_least`` of them: the work list of a recursive cut."""
    idx = np.flatnonzero(among)
    idx = idx[np.argsort(labels[idx], kind="stable")]
    counts = np.bincount(labels[idx], minlength=n)
    return [m for m in np.split(idx, np.cumsum(counts)[:-1]) if len(m) >= at_least]


def _split_convoys(labels: np.ndarray, pts: np.ndarray, flow: np.ndarray, on_shadow: np.ndarray,
                   grey: np.ndarray, config: DetectConfig) -> np.ndarray:
    """Labels with clusters that hold several vehicles split (``DetectConfig.split_convoys``):
    DBSCAN chains close neighbours (a convoy's cars, a queue at a junction) whose corners are
    nearer than ``eps_px`` across the road between them. A cluster is cut where its corners'
    spanning tree crosses ground (:func:`_convoy_cut`), and each side is cut again, until no
    cut is left. ``on_shadow`` marks corners on moving cast shadows (:func:`shadow_at`)."""
    out = labels.copy()
    n = int(labels.max()) + 1
    # Judged on the corners off shadows (a shadow fills the road between two cars); those on
    # one go with their nearest corner that is not.
    work = _members(labels, (labels >= 0) & ~on_shadow, n, 2 * config.min_points)
    cut_clusters = set()
    while work:
        members = work.pop()
        cut = _convoy_cut(pts[members], flow[members], grey, config)
        if cut is None:
            continue
        cut_clusters.add(int(labels[members[0]]))
        out[members[cut]] = n
        n += 1
        work += [members[~cut], members[cut]]
    for c in cut_clusters:  # only a cut cluster's shadow corners have a choice of side
        mates = np.flatnonzero((labels == c) & ~on_shadow)
        for i in np.flatnonzero((labels == c) & on_shadow):
            out[i] = out[mates[np.argmin(((pts[mates] - pts[i]) ** 2).sum(axis=1))]]
    return out


def _flow_cut(flow: np.ndarray, config: DetectConfig) -> np.ndarray | None:
    """Where one cluster's (n, 2) residual flows part into two rigid motions, if anywhere
    (``DetectConfig.split_flow_min_px``): projected on their main direction of variation, the
    flows are split in two where the groups' means lie furthest apart for their sizes (Otsu's
    criterion), at least ``split_flow_min_points`` a side; kept when the means differ by
    ``split_flow_min_px`` and by ``split_flow_ratio`` times the pooled standard deviation
    within the groups. Not the widest gap: corners on a car's outline track a mix of car and
    road, so a few flows fall between two cars' and no gap is clean. Returns the mask of one
    side, or None."""
    n, side_min = len(flow), config.split_flow_min_points
    if n < 2 * side_min:
        return None
    d = flow - flow.mean(axis=0)
    _, vectors = np.linalg.eigh(d.T @ d)
    t = d @ vectors[:, 1]  # along the direction the flows vary most
    order = np.argsort(t, kind="stable")
    s = t[order]
    k = np.arange(side_min, n - side_min + 1)  # the k slowest (along that direction) on one side
    c1, c2 = np.cumsum(s), np.cumsum(s * s)
    m1 = c1[k - 1] / k
    m2 = (c1[-1] - c1[k - 1]) / (n - k)
    j = int(np.argmax(k * (n - k) * (m2 - m1) ** 2))
    within_var = max((c2[-1] - k[j] * m1[j] ** 2 - (n - k[j]) * m2[j] ** 2) / (n - 2), 0.0)
    apart = m2[j] - m1[j]
    if apart < config.split_flow_min_px or apart < config.split_flow_ratio * math.sqrt(within_var):
        return None
    side = np.zeros(n, bool)
    side[order[k[j]:]] = True
    return side


def _split_flows(labels: np.ndarray, flow: np.ndarray, config: DetectConfig) -> tuple[np.ndarray, np.ndarray]:
    """Labels with clusters holding several rigid motions split (:func:`_flow_cut`), each side
    cut again until no cut is left; and the mask of the corners whose cluster was cut."""
    out = labels.copy()
    n = int(labels.max()) + 1
    work = _members(labels, labels >= 0, n, 2 * config.split_flow_min_points)
    was_cut = np.zeros(len(labels), bool)
    while work:
        members = work.pop()
        cut = _flow_cut(flow[members], config)
        if cut is None:
            continue
        was_cut[members] = True
        out[members[cut]] = n
        n += 1
        work += [members[~cut], members[cut]]
    return out, was_cut


def _drop_sliding(labels: np.ndarray, flow: np.ndarray, structure: np.ndarray, config: DetectConfig) -> np.ndarray:
    """Labels with the clusters unlabelled (-1) whose corners nearly all may be sliding along an
    edge in the cluster's direction of motion (``DetectConfig.aperture_share``): LK on the end
    of a lane dash or a thin line slides along it, and corners sliding together cluster like a
    vehicle. ``structure`` is each corner's (nx, ny, λmin/λmax) (``MotionEstimate.structure``).
    A cluster moving under 0.3 px/frame has no direction to judge and is kept."""
    clustered = labels >= 0
    if not clustered.any():
        return labels
    n = int(labels.max()) + 1
    lab = labels[clustered]
    count = np.bincount(lab, minlength=n)
    mean = np.column_stack([np.bincount(lab, weights=flow[clustered, i], minlength=n) for i in (0, 1)]) / count[:, None]
    speed = np.hypot(mean[:, 0], mean[:, 1])
    u = mean / np.maximum(speed, 1e-9)[:, None]
    s = structure[clustered]
    sliding = (s[:, 2] < config.aperture_corner_ratio) & (np.abs(np.einsum("ij,ij->i", s[:, :2], u[lab])) < config.aperture_max_cos)
    share = np.bincount(lab, weights=sliding.astype(float), minlength=n) / count
    gone = (share >= config.aperture_share) & (speed >= 0.3)
    if not gone.any():
        return labels
    keep = np.flatnonzero(~gone)
    new_id = np.full(n, -1, np.intp)
    new_id[keep] = np.arange(len(keep))  # the kept clusters numbered 0.. again, in order
    return np.where(clustered, new_id[np.maximum(labels, 0)], -1)


def dbscan_labels(x: np.ndarray, eps: float, min_samples: int, ground_m: np.ndarray | None = None,
                  eps_m: float | None = None) -> np.ndarray:
    """scikit-learn's DBSCAN labels of the rows of ``x`` (Euclidean), -1 for noise.

    The same labels as ``DBSCAN(eps, min_samples).fit_predict(x)`` (tests/test_detect.py checks
    it): neighbourhoods within ``eps`` (inclusive) from scipy's k-d tree, then scikit-learn's own
    clustering pass (``dbscan_inner``). Labels do not depend on the order of each neighbourhood:
    clusters are grown one after another from their lowest-index core point. The estimator
    itself spends ~0.9 ms a call validating its input and dispatching a one-job joblib pool,
    which is ~30 times the clustering of the few dozen corners of a frame (a tenth of the
    motion + detection budget). Without ``dbscan_inner`` (a scikit-learn that moved it), the
    estimator: a k-d tree, not brute force, whose radius search runs on an OpenMP pool whose
    waiting threads cost ~10 ms per call on a loaded CPU.

    Given each row's ``ground_m`` position (n, 2) and ``eps_m``, rows are neighbours only when
    also within ``eps_m`` of each other there: DBSCAN under the metric max(|dx| / eps,
    |dground| / eps_m) with radius 1 (what the estimator gets, precomputed, without ``dbscan_inner``).
    """
    x = np.ascontiguousarray(x, float)
    if len(x) == 0:
        return np.zeros(0, np.intp)
    both = ground_m is not None and eps_m is not None
    if _dbscan_inner is None:
        with sklearn.config_context(assume_finite=True, skip_parameter_validation=True):
            if not both:
                return DBSCAN(eps=eps, min_samples=min_samples, algorithm="kd_tree").fit_predict(x)
            g = np.asarray(ground_m, float)
            d = np.maximum(np.linalg.norm(x[:, None] - x[None], axis=2) / eps,
                           np.linalg.norm(g[:, None] - g[None], axis=2) / eps_m)
            return DBSCAN(eps=1.0, min_samples=min_samples, metric="precomputed").fit_predict(d)
    found = cKDTree(x).query_ball_point(x, eps)
    neighbourhoods = np.empty(len(x), object)
    for i, members in enumerate(found):
        neighbourhoods[i] = np.asarray(members, np.intp)
    if both:
        g = np.asarray(ground_m, float)
        for i, m in enumerate(neighbourhoods):
            neighbourhoods[i] = m[np.hypot(*(g[m] - g[i]).T) <= eps_m]
    core = np.fromiter((len(m) >= min_samples for m in neighbourhoods), np.uint8, len(x))
    labels = np.full(len(x), -1, np.intp)
    _dbscan_inner(core, neighbourhoods, labels)
    return labels


def _on_ground(pts: np.ndarray, ground_from_image: np.ndarray | None,
               config: DetectConfig) -> tuple[np.ndarray | None, float | None]:
    """The corners' ground positions (m) and ``ground_eps_m``, or (None, None) when not to use
    them: off, no mapping, or a corner on or beyond the horizon."""
    if config.ground_eps_m is None or ground_from_image is None:
        return None, None
    g, front = apply_homography_in_front(ground_from_image, pts)
    return (g, config.ground_eps_m) if front.all() and np.isfinite(g).all() else (None, None)


def cluster_outliers(
    points_px: np.ndarray,
    flow_px: np.ndarray,
    config: DetectConfig,
    image_size: tuple[int, int],
    frames: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    history: Sequence[tuple[np.ndarray, np.ndarray]] = (),
    structure: np.ndarray | None = None,
    ground_from_image: np.ndarray | None = None,
) -> Detections:
    """DBSCAN on outlier corners → filtered boxes.

    Features are the positions plus ``flow_weight`` × the residual flow (px/frame), so with a
    weight two adjacent cars moving apart separate. Given this frame's ``ground_from_image``
    (pixels → ground m) and ``ground_eps_m``, neighbours must also be that close on the ground
    (:func:`dbscan_labels`); not when a corner maps beyond the horizon (no ground there to
    measure). Given ``frames`` and ``merge_fragments``,
    a bland vehicle's fragments are then joined (:func:`_merge_fragments`; unclustered corners
    too). Box = members' bounding box padded by
    ``pad_px``, clipped to the (w, h) image, then (given ``frames`` = (grey_prev, grey_cur,
    H prev→cur) and ``refine``) grown by :func:`refine_boxes` when it has at most
    ``refine_max_points`` members, fitted when its mean residual flow is at least
    ``refine_fit_speed_px``; kept when it is at least
    ``border_margin_px`` inside the border and its sides are within [min_size_px, max_size_px].
    Given ``frames`` and ``split_convoys``, clusters spanning ground between vehicles are cut
    (:func:`_split_convoys`); with ``split_flow_min_px``, clusters holding two rigid motions
    (:func:`_split_flows`: vehicles side by side at different speeds), whose sides keep their
    corners' hull (refining would grow each into their shared blob).
    Given each corner's ``structure`` (``MotionEstimate.structure``), a cluster whose corners
    nearly all could be sliding along an edge is dropped (:func:`_drop_sliding`).
    ``score`` is the members' mean residual flow magnitude (px/frame): how clearly the blob
    moves against the background.
    """
    pts = np.asarray(points_px, float).reshape(-1, 2)
    flow = np.asarray(flow_px, float).reshape(-1, 2)
    finite = np.isfinite(pts).all(axis=1) & np.isfinite(flow).all(axis=1)
    pts, flow = pts[finite], flow[finite]
    if len(pts) < config.min_points:
        return _empty()
    feats = pts if config.flow_weight == 0 else np.hstack([pts, config.flow_weight * flow])
    labels = dbscan_labels(feats, config.eps_px, config.min_points, *_on_ground(pts, ground_from_image, config))
    if frames is not None and config.merge_fragments:
        labels = _merge_fragments(labels, pts, flow, frames[1], config)
    # A shadow's corners move with its vehicle, so they are outliers of the background like the
    # vehicle's, and widen its box on the shadow side: left out. A cluster that is all shadow
    # keeps them: with no vehicle corner left it is more likely a bland vehicle than a lone shadow.
    on_shadow = np.zeros(len(pts), bool)
    if frames is not None and config.shadow:
        on_shadow[labels >= 0] = shadow_at(pts[labels >= 0], *frames, config)
    if frames is not None and config.split_convoys:
        labels = _split_convoys(labels, pts, flow, on_shadow, frames[1], config)
    flow_cut = np.zeros(len(pts), bool)  # corners of clusters split by flow
    if config.split_flow_min_px is not None:
        labels, flow_cut = _split_flows(labels, flow, config)
    if structure is not None and config.aperture_share is not None:
        labels = _drop_sliding(labels, flow, np.asarray(structure, float).reshape(-1, 3)[finite], config)
    w, h = image_size
    m = config.border_margin_px
    speed = np.linalg.norm(flow, axis=1)
    n_clusters = int(labels.max()) + 1
    if n_clusters == 0:
        return _empty()
    clustered = labels >= 0
    n_off_shadow = np.bincount(labels[clustered & ~on_shadow], minlength=n_clusters)
    use = np.flatnonzero(clustered & (~on_shadow | (n_off_shadow[np.maximum(labels, 0)] == 0)))
    lo, hi, mean_flow, n_used = _cluster_extents(labels, use, pts, flow, n_clusters)  # each cluster keeps a corner
    hulls = np.hstack([np.maximum(lo - config.pad_px, 0.0), np.minimum(hi + config.pad_px, (w, h))])
    reach = min(config.refine_max_baseline, len(history) + 1)  # how far back a blob may be differenced
    fast = np.hypot(mean_flow[:, 0], mean_flow[:, 1]) * reach >= config.refine_fit_speed_px
    refine = ((n_used <= config.refine_max_points) | fast) if frames is not None and config.refine else np.zeros(n_clusters, bool)
    # A flow cut's sides share one difference blob, which would grow each back to the whole.
    refine &= np.bincount(labels[clustered & flow_cut], minlength=n_clusters) == 0
    if refine.any():
        hulls[refine] = refine_boxes(hulls[refine], mean_flow[refine], *frames, config, np.hstack([lo, hi])[refine],
                                     history)
    x0, y0, x1, y1 = hulls.T
    bw, bh = x1 - x0, y1 - y0
    kept = ((x0 >= m) & (y0 >= m) & (x1 <= w - m) & (y1 <= h - m)
            & (np.minimum(bw, bh) >= config.min_size_px) & (np.maximum(bw, bh) <= config.max_size_px))
    if not kept.any():
        return _empty()
    n_members = np.bincount(labels[clustered], minlength=n_clusters)
    mean_speed = np.bincount(labels[clustered], weights=speed[clustered], minlength=n_clusters) / n_members
    return Detections(np.column_stack([x0, y0, bw, bh])[kept], mean_speed[kept], n_members[kept].astype(int),
                      mean_flow[kept])


def detect_moving(
    motion: MotionEstimate,
    config: DetectConfig,
    image_size: tuple[int, int],
    grey_prev: np.ndarray | None = None,
    grey_cur: np.ndarray | None = None,
    history: Sequence[tuple[np.ndarray, np.ndarray]] = (),
    ground_from_image: np.ndarray | None = None,
) -> Detections:
    """Cluster a motion estimate's outliers at their current positions (none without ``H``).

    With both grey images, boxes are refined by :func:`refine_box` (when ``config.refine``);
    ``history`` (older frames with their homographies to ``grey_cur``, see
    :func:`refine_boxes`) lets slow blobs be fitted too. ``ground_from_image`` is the current
    frame's pixels → ground (m) mapping (``HomographyPrior.ground_from_image``), for
    ``config.ground_eps_m``.
    """
    if motion.H is None or not motion.outlier_mask.any():
        return _empty()
    p0 = motion.points_prev_px[motion.outlier_mask]
    p1 = motion.points_cur_px[motion.outlier_mask]
    frames = None if grey_prev is None or grey_cur is None else (grey_prev, grey_cur, motion.H)
    structure = None if motion.structure is None else motion.structure[motion.outlier_mask]
    return cluster_outliers(p1, p1 - apply_homography(motion.H, p0), config, image_size, frames, history, structure,
                            ground_from_image)


@dataclass(frozen=True, slots=True)
class Candidate:
    """A blob seen recently; ``hits`` holds the last ``window_frames`` frames, newest last."""

    id: int
    xywh_px: tuple[float, float, float, float]
    hits: tuple[bool, ...]
    misses: int = 0
    confirmed: bool = False
    # Its last blobs' residual flows (px/frame), newest last, at most FLOW_MEMORY.
    flows_px: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True, slots=True)
class CandidateSet:
    """Immutable persistency state; ``next_id`` is the injected counter for new candidates."""

    candidates: tuple[Candidate, ...] = ()
    next_id: int = 0


# Blob flows a candidate remembers: it is carried by their per-axis median, so one frame pair
# with a bad homography or a dropped frame (egtest01 frame 1475: every blob's flow doubled)
# does not send a missed candidate off ahead of its car.
FLOW_MEMORY = 3


def _median(v: list[float]) -> float:
    """``np.median`` of a few floats (the middle one, or the mean of the two middle ones) in
    plain Python: for the candidates' 1-3 flows numpy's call costs ~20 us, ~0.5 ms a frame on busy."""
    v = sorted(v)
    k = len(v) // 2
    return v[k] if len(v) % 2 else (v[k - 1] + v[k]) / 2


def _carry_flow_px(cand: Candidate) -> tuple[float, float]:
    """The per-axis median of the candidate's remembered flows, (0, 0) with none."""
    if not cand.flows_px:
        return (0.0, 0.0)
    return (_median([f[0] for f in cand.flows_px]), _median([f[1] for f in cand.flows_px]))


def carry_boxes(xywh_px: np.ndarray, h_prev_to_cur: np.ndarray | None) -> np.ndarray:
    """Boxes carried into the current image: bounding boxes of their mapped corners."""
    b = np.asarray(xywh_px, float).reshape(-1, 4)
    if h_prev_to_cur is None or len(b) == 0:
        return b.copy()
    x0, y0, x1, y1 = b[:, 0], b[:, 1], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    corners = np.stack([np.c_[x0, y0], np.c_[x1, y0], np.c_[x1, y1], np.c_[x0, y1]], axis=1)
    q = apply_homography(h_prev_to_cur, corners.reshape(-1, 2)).reshape(-1, 4, 2)
    lo, hi = q.min(axis=1), q.max(axis=1)
    return np.column_stack([lo, hi - lo])


def _greedy_match(a_xywh: np.ndarray, b_xywh: np.ndarray, max_dist_px: float) -> list[tuple[int, int]]:
    """Closest-centre-first one-to-one pairs within ``max_dist_px``."""
    if len(a_xywh) == 0 or len(b_xywh) == 0:
        return []
    ca = a_xywh[:, :2] + a_xywh[:, 2:] / 2
    cb = b_xywh[:, :2] + b_xywh[:, 2:] / 2
    d = np.linalg.norm(ca[:, None] - cb[None], axis=2)
    pairs, used_a, used_b = [], set(), set()
    for flat in np.argsort(d, axis=None, kind="stable"):
        i, j = divmod(int(flat), d.shape[1])
        if d[i, j] > max_dist_px:
            break
        if i not in used_a and j not in used_b:
            pairs.append((i, j))
            used_a.add(i)
            used_b.add(j)
    return pairs


def update_persistence(
    state: CandidateSet, detections: Detections, h_prev_to_cur: np.ndarray | None, config: DetectConfig
) -> tuple[CandidateSet, Detections]:
    """Advance the candidates by one frame; return the new state and the confirmed detections.

    Earlier boxes are carried through ``h_prev_to_cur`` (None: no motion estimate, they stay
    put) and, with ``carry_flow``, on by the median of their last ``FLOW_MEMORY`` blobs'
    residual flows (a moving vehicle, not the ground under it), and matched to this frame's
    blobs by centre distance (<= ``match_dist_px``, closest first): centres still match a
    small fast car whose boxes no longer overlap. A candidate is confirmed once it has ``confirm_hits`` hits in its
    last ``window_frames`` frames and stays confirmed until ``max_misses`` consecutive misses
    drop it. Unmatched blobs start new candidates. Returned: the blobs of confirmed candidates
    and, with ``coast``, the carried boxes of confirmed candidates missed in this frame but
    not yet dropped (``n_points`` 0, ``score`` 0, ``flow_px`` NaN): one missed frame does not
    lose a target.
    """
    carried = carry_boxes(np.array([c.xywh_px for c in state.candidates]).reshape(-1, 4), h_prev_to_cur)
    if config.carry_flow and len(carried):
        carried[:, :2] += np.array([_carry_flow_px(c) for c in state.candidates], float).reshape(-1, 2)
    det_xywh = np.asarray(detections.xywh_px, float).reshape(-1, 4)
    det_flow = (np.full((len(det_xywh), 2), np.nan) if detections.flow_px is None
                else np.asarray(detections.flow_px, float).reshape(-1, 2))

    def flows(old: tuple[tuple[float, float], ...], j: int) -> tuple[tuple[float, float], ...]:
        f = det_flow[j]
        return old if not np.isfinite(f).all() else (old + ((float(f[0]), float(f[1])),))[-FLOW_MEMORY:]

    match = dict(_greedy_match(carried, det_xywh, config.match_dist_px))
    win = config.window_frames
    out: list[Candidate] = []
    emit: list[int] = []
    coast: list[tuple[float, float, float, float]] = []
    for i, cand in enumerate(state.candidates):
        j = match.get(i)
        if j is None:
            if cand.misses + 1 < config.max_misses:
                box = tuple(float(v) for v in carried[i])
                hits = (cand.hits + (False,))[-win:]
                out.append(replace(cand, xywh_px=box, hits=hits, misses=cand.misses + 1))
                if cand.confirmed and config.coast:
                    coast.append(box)
            continue
        hits = (cand.hits + (True,))[-win:]
        confirmed = cand.confirmed or sum(hits) >= config.confirm_hits
        out.append(Candidate(cand.id, tuple(float(v) for v in det_xywh[j]), hits, 0, confirmed,
                             flows(cand.flows_px, j)))
        if confirmed:
            emit.append(j)
    next_id = state.next_id
    for j in sorted(set(range(len(det_xywh))) - set(match.values())):
        confirmed = config.confirm_hits <= 1
        out.append(Candidate(next_id, tuple(float(v) for v in det_xywh[j]), (True,), 0, confirmed,
                             flows((), j)))
        next_id += 1
        if confirmed:
            emit.append(j)
    emit.sort()
    score, n_points = np.asarray(detections.score), np.asarray(detections.n_points)
    coast_xywh = np.array(coast, float).reshape(-1, 4)
    flow = None if detections.flow_px is None else np.vstack(
        [np.asarray(detections.flow_px, float).reshape(-1, 2)[emit], np.full((len(coast), 2), np.nan)])
    picked = Detections(
        np.vstack([det_xywh[emit], coast_xywh]),
        np.concatenate([score[emit], np.zeros(len(coast))]),
        np.concatenate([n_points[emit], np.zeros(len(coast), dtype=int)]).astype(int),
        flow,
    )
    return CandidateSet(tuple(out), next_id), picked
