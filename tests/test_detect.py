"""Outlier clustering and the persistency rule."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tracking.config import DetectConfig
from tracking.detect import (CandidateSet, carry_boxes, cluster_outliers, dbscan_labels, detect_moving, refine_box, refine_boxes,
                             shadow_at, shadow_maps, shadow_pixels, update_persistence)
from tracking.geometry import iou_matrix
from tracking.types import Detections

SIZE = (640, 480)
CFG = DetectConfig()


def blob(rng: np.random.Generator, xywh: tuple[float, float, float, float], n: int = 8) -> np.ndarray:
    """``n`` points inside a box, two of them on opposite corners so the extent is exact."""
    x, y, w, h = xywh
    pts = rng.uniform((x, y), (x + w, y + h), (n, 2))
    pts[0], pts[1] = (x, y), (x + w, y + h)
    return pts


def dets(*boxes: tuple[float, float, float, float]) -> Detections:
    b = np.array(boxes, float).reshape(-1, 4)
    return Detections(b, np.ones(len(b)), np.full(len(b), 5))


# --------------------------------------------------------------------------- clustering


def test_blobs_become_padded_boxes_and_lone_points_are_noise() -> None:
    rng = np.random.default_rng(0)
    a, b = (100.0, 100.0, 12.0, 20.0), (400.0, 300.0, 24.0, 10.0)
    lone = np.array([[250.0, 50.0], [560.0, 420.0]])
    pts = np.vstack([blob(rng, a), blob(rng, b, 5), lone])
    flow = np.vstack([np.tile([3.0, 4.0], (8, 1)), np.tile([0.0, -2.0], (5, 1)), np.ones((2, 2))])
    d = cluster_outliers(pts, flow, CFG, SIZE)
    order = np.argsort(d.xywh_px[:, 0])
    p = CFG.pad_px
    padded = [np.add(box, (-p, -p, 2 * p, 2 * p)) for box in (a, b)]
    np.testing.assert_allclose(d.xywh_px[order], padded)
    np.testing.assert_array_equal(d.n_points[order], [8, 5])
    np.testing.assert_allclose(d.score[order], [5.0, 2.0])  # mean residual speed, px/frame


def test_filters_border_size_and_points() -> None:
    rng = np.random.default_rng(1)
    cfg = replace(CFG, pad_px=0.0, min_points=3, eps_px=30.0)  # the chain below is spaced for eps 30
    near_border = blob(rng, (3.0, 200.0, 15.0, 15.0))
    thin = blob(rng, (300.0, 100.0, 2.0, 20.0))
    chain = np.column_stack([np.arange(100.0, 420.0, 20.0), np.tile([400.0, 410.0], 8)])  # 300x10 px
    pair = np.array([[500.0, 100.0], [510.0, 110.0]])
    good = blob(rng, (200.0, 300.0, 15.0, 12.0))
    pts = np.vstack([near_border, thin, chain, pair, good])
    d = cluster_outliers(pts, np.zeros_like(pts), cfg, SIZE)
    np.testing.assert_allclose(d.xywh_px, [(200.0, 300.0, 15.0, 12.0)])
    # Each filter, relaxed, lets its blob through.
    assert len(cluster_outliers(pts, np.zeros_like(pts), replace(cfg, border_margin_px=0.0), SIZE)) == 2
    assert len(cluster_outliers(pts, np.zeros_like(pts), replace(cfg, min_size_px=1.0), SIZE)) == 2
    assert len(cluster_outliers(pts, np.zeros_like(pts), replace(cfg, max_size_px=400.0), SIZE)) == 2
    assert len(cluster_outliers(pts, np.zeros_like(pts), replace(cfg, min_points=2), SIZE)) == 2


def test_flow_weight_splits_neighbours_moving_apart() -> None:
    rng = np.random.default_rng(2)
    pts = np.vstack([blob(rng, (200.0, 200.0, 10.0, 16.0)), blob(rng, (214.0, 200.0, 10.0, 16.0))])
    flow = np.vstack([np.tile([5.0, 0.0], (8, 1)), np.tile([-5.0, 0.0], (8, 1))])
    assert len(cluster_outliers(pts, flow, replace(CFG, flow_weight=0.0, split_flow_min_px=None), SIZE)) == 1
    assert len(cluster_outliers(pts, flow, replace(CFG, flow_weight=4.0), SIZE)) == 2


def test_no_points_no_detections() -> None:
    d = cluster_outliers(np.zeros((0, 2)), np.zeros((0, 2)), CFG, SIZE)
    assert len(d) == 0 and d.xywh_px.shape == (0, 4)


@settings(max_examples=150, deadline=None)
@given(
    pts=st.lists(st.tuples(st.floats(0, 640), st.floats(0, 480), st.floats(-10, 10), st.floats(-10, 10)), max_size=120),
    eps=st.floats(1, 80),
    min_samples=st.integers(1, 6),
    grid=st.booleans(),
)
def test_dbscan_labels_are_scikit_learns(pts: list[tuple[float, ...]], eps: float, min_samples: int, grid: bool) -> None:
    """The fast path gives the estimator's labels, also where points lie exactly ``eps`` apart
    (a 10 px grid with eps a multiple of 10: the radius is inclusive in both). Off the grid, a
    distance equal to eps only to rounding (points 1.9 apart, eps 1.9) is left out: scipy and
    scikit-learn sum the squares in different orders, and either answer is right."""
    from sklearn.cluster import DBSCAN

    x = np.array(pts, float).reshape(-1, 4)
    if grid:
        x, eps = np.round(x / 10) * 10, float(np.ceil(eps / 10) * 10)
    else:
        d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
        assume(not np.isclose(d, eps, rtol=1e-9, atol=0.0).any())
    labels = dbscan_labels(x, eps, min_samples)
    assert labels.dtype == np.intp and labels.shape == (len(x),)
    if len(x):
        assert np.array_equal(labels, DBSCAN(eps=eps, min_samples=min_samples).fit_predict(x))


@settings(max_examples=150, deadline=None)
@given(
    pts=st.lists(st.tuples(st.floats(0, 640), st.floats(0, 480), st.floats(-10, 10), st.floats(-10, 10)), max_size=80),
    eps=st.floats(1, 80),
    eps_m=st.floats(0.5, 20),
    min_samples=st.integers(1, 6),
    fallback=st.booleans(),
)
def test_dbscan_labels_with_a_ground_radius_are_dbscan_under_the_max_metric(
    pts: list[tuple[float, ...]], eps: float, eps_m: float, min_samples: int, fallback: bool
) -> None:
    """Neighbours within eps in the features and eps_m on the ground: the estimator's labels
    under max(|dx| / eps, |dg| / eps_m) <= 1, on the fast path and on the estimator's own
    (a scikit-learn without ``dbscan_inner``). Ground positions are a perspective view's
    (0.02-0.2 m per px from the top of the image down). Distances equal to a radius only to
    rounding are left out, as above."""
    from sklearn.cluster import DBSCAN

    import tracking.detect as detect

    x = np.array(pts, float).reshape(-1, 4)
    g = x[:, :2] * (0.2 - 0.18 * x[:, 1:2] / 480)
    dx = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    dg = np.sqrt(((g[:, None, :] - g[None, :, :]) ** 2).sum(-1))
    assume(not np.isclose(dx, eps, rtol=1e-9, atol=0.0).any() and not np.isclose(dg, eps_m, rtol=1e-9, atol=0.0).any())
    inner = detect._dbscan_inner
    try:
        if fallback:
            detect._dbscan_inner = None
        labels = dbscan_labels(x, eps, min_samples, g, eps_m)
    finally:
        detect._dbscan_inner = inner
    assert labels.dtype.kind == "i" and labels.shape == (len(x),)
    if len(x):
        d = np.maximum(dx / eps, dg / eps_m)
        assert np.array_equal(labels, DBSCAN(eps=1.0, min_samples=min_samples, metric="precomputed").fit_predict(d))


def test_cars_a_car_length_apart_in_a_far_view_are_apart_on_the_ground() -> None:
    """Far (0.3 m per px) two cars 17 px apart are 5.1 m apart: one blob by eps_px (20), two
    with a ground radius of 4.5 m. Near (0.05 m per px) the ground radius never binds, and a
    corner beyond the mapping's horizon leaves the frame to eps_px alone."""
    rng = np.random.default_rng(7)
    pts = np.vstack([blob(rng, (200.0, 200.0, 14.0, 8.0), 6), blob(rng, (231.0, 200.0, 14.0, 8.0), 6)])
    flow = np.tile([2.0, 0.0], (12, 1))
    cfg = replace(CFG, ground_eps_m=4.5)
    alone = cluster_outliers(pts, flow, cfg, SIZE)
    assert len(alone) == 1
    far = cluster_outliers(pts, flow, cfg, SIZE, ground_from_image=np.diag([0.3, 0.3, 1.0]))
    p = CFG.pad_px
    np.testing.assert_allclose(far.xywh_px[np.argsort(far.xywh_px[:, 0])],
                               [(200 - p, 200 - p, 14 + 2 * p, 8 + 2 * p), (231 - p, 200 - p, 14 + 2 * p, 8 + 2 * p)])
    for g in (np.diag([0.05, 0.05, 1.0]), np.array([[0.3, 0, 0], [0, 0.3, 0], [0, -1 / 205, 1.0]])):
        d = cluster_outliers(pts, flow, cfg, SIZE, ground_from_image=g)
        np.testing.assert_array_equal(d.xywh_px, alone.xywh_px)
    off = cluster_outliers(pts, flow, CFG, SIZE, ground_from_image=np.diag([0.3, 0.3, 1.0]))  # off by default
    np.testing.assert_array_equal(off.xywh_px, alone.xywh_px)


def test_dbscan_labels_of_two_blobs_and_a_stray() -> None:
    x = np.array([[0, 0], [3, 0], [0, 3], [100, 100], [103, 100], [100, 103], [50, 50]], float)
    assert dbscan_labels(x, 5.0, 3).tolist() == [0, 0, 0, 1, 1, 1, -1]
    assert dbscan_labels(np.zeros((0, 2)), 5.0, 3).shape == (0,)


@settings(max_examples=60, deadline=None)
@given(
    pts=st.lists(st.tuples(st.floats(-20, 660), st.floats(-20, 500)), max_size=60),
    eps=st.floats(5, 60),
    pad=st.floats(0, 5),
)
def test_every_box_obeys_the_filters(pts: list[tuple[float, float]], eps: float, pad: float) -> None:
    cfg = replace(CFG, eps_px=eps, pad_px=pad)
    p = np.array(pts, float).reshape(-1, 2)
    d = cluster_outliers(p, np.zeros_like(p), cfg, SIZE)
    m = cfg.border_margin_px
    b = d.xywh_px
    assert np.all(b[:, 0] >= m) and np.all(b[:, 1] >= m)
    assert np.all(b[:, 0] + b[:, 2] <= SIZE[0] - m) and np.all(b[:, 1] + b[:, 3] <= SIZE[1] - m)
    assert np.all(np.minimum(b[:, 2], b[:, 3]) >= cfg.min_size_px) and np.all(b[:, 2:] <= cfg.max_size_px)
    assert np.all(d.n_points >= cfg.min_points) and d.n_points.sum() <= len(p)


# --------------------------------------------------------------------------- persistency


def run(
    frames: list[Detections], h: np.ndarray | None = None, state: CandidateSet | None = None
) -> tuple[CandidateSet, list[Detections]]:
    state = state or CandidateSet()
    out = []
    for d in frames:
        state, confirmed = update_persistence(state, d, h, CFG)
        out.append(confirmed)
    return state, out


BOX = (200.0, 150.0, 12.0, 20.0)
NONE = dets()


def test_blob_seen_in_four_consecutive_frames_is_confirmed() -> None:
    state, out = run([dets(BOX)] * 5)
    assert [len(o) for o in out] == [0, 0, 0, 1, 1]
    np.testing.assert_allclose(out[3].xywh_px, [BOX])
    assert len(state.candidates) == 1 and state.candidates[0].confirmed


def test_one_frame_blob_is_never_confirmed_and_is_dropped() -> None:
    state, out = run([dets(BOX)] + [NONE] * 3)
    assert all(len(o) == 0 for o in out)
    assert state.candidates == ()


def test_candidate_missing_for_three_frames_is_dropped_but_two_is_bridged() -> None:
    state, _ = run([dets(BOX)] * 4)
    first_id = state.candidates[0].id
    bridged, out = run([NONE, NONE, dets(BOX)], state=state)
    assert len(out[-1]) == 1 and bridged.candidates[0].id == first_id
    dropped, out = run([NONE, NONE, NONE, dets(BOX)], state=state)
    assert len(out[-1]) == 0  # the returning blob is a fresh candidate
    assert [c.id for c in dropped.candidates] == [state.next_id]


def test_confirmed_blobs_keep_their_flow_and_a_coasting_box_has_none() -> None:
    moving = Detections(np.array([BOX]), np.ones(1), np.full(1, 5), np.array([[2.0, -1.0]]))
    state, out = run([moving] * 4)
    np.testing.assert_array_equal(out[-1].flow_px, [[2.0, -1.0]])
    _, out = run([Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=int), np.zeros((0, 2)))], state=state)
    assert len(out[0]) == 1 and np.isnan(out[0].flow_px).all()  # carried, not measured
    _, out = run([dets(BOX)] * 4)
    assert out[-1].flow_px is None  # nothing measured it
    with pytest.raises(ValueError, match="Detections.flow_px"):
        Detections(np.array([BOX]), np.ones(1), np.full(1, 5), np.zeros((2, 2)))


def test_hits_in_a_window_with_gaps_confirm() -> None:
    _, out = run([dets(BOX), dets(BOX), NONE, dets(BOX), dets(BOX)])
    assert [len(o) for o in out] == [0, 0, 0, 0, 1]


def test_box_is_carried_through_the_homography_before_matching() -> None:
    """A parked car under a camera panning 30 px/frame moves 30 px/frame in the image."""
    pan = np.array([[1.0, 0.0, 30.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    frames = [dets((100.0 + 30.0 * k, 150.0, 12.0, 20.0)) for k in range(5)]
    state, out = run(frames, h=pan)
    assert [len(o) for o in out] == [0, 0, 0, 1, 1]
    assert [c.id for c in state.candidates] == [0]
    # Without the homography each frame's box looks new and nothing is confirmed.
    state, out = run(frames, h=None)
    assert all(len(o) == 0 for o in out) and state.next_id == 5


def test_a_briefly_missed_car_is_carried_on_by_its_own_motion() -> None:
    """A car driving 3 px/frame against a ground that pans -3 px/frame stands still in the
    image: missed for two frames, its carried box stays on it, not on the ground it left."""
    pan = np.array([[1.0, 0.0, -3.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    car = Detections(np.array([BOX]), np.ones(1), np.full(1, 5), np.array([[3.0, 0.0]]))
    missed = Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=int), np.zeros((0, 2)))
    for carry_flow, drift_px in ((True, 0.0), (False, -3.0)):
        cfg = replace(CFG, carry_flow=carry_flow)
        state = CandidateSet()
        for _ in range(4):
            state, out = update_persistence(state, car, pan, cfg)
        assert len(out) == 1  # confirmed, and matched each frame
        for k in (1, 2):
            state, out = update_persistence(state, missed, pan, cfg)
            np.testing.assert_allclose(out.xywh_px, [np.add(BOX, [k * drift_px, 0, 0, 0])])
        # Back after the gap, the car's blob still matches its candidate.
        state, out = update_persistence(state, car, pan, cfg)
        assert [c.id for c in state.candidates] == [0]
    # One frame pair whose flow is off (a dropped frame doubles every blob's flow) does not
    # carry the car away: the median of the last three flows does.
    glitch = Detections(np.array([BOX]), np.ones(1), np.full(1, 5), np.array([[6.0, 0.0]]))
    state = CandidateSet()
    for d in (car, car, car, glitch):
        state, out = update_persistence(state, d, pan, CFG)
    state, out = update_persistence(state, missed, pan, CFG)
    np.testing.assert_allclose(out.xywh_px, [BOX])


@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=6))
def test_the_candidates_plain_median_is_numpys(v: list[float]) -> None:
    """The carry's median of a few flows, bit for bit (even counts: the two middle ones' mean)."""
    from tracking.detect import _median

    assert _median(v) == float(np.median(np.asarray(v)))


def test_carry_boxes_maps_corners() -> None:
    scale = np.diag([2.0, 2.0, 1.0])
    carried = carry_boxes(np.array([[10.0, 20.0, 4.0, 6.0]]), scale)
    np.testing.assert_allclose(carried, [[20.0, 40.0, 8.0, 12.0]])
    np.testing.assert_allclose(carry_boxes(np.array([[1.0, 2.0, 3.0, 4.0]]), None), [[1.0, 2.0, 3.0, 4.0]])


def test_two_targets_keep_their_ids_and_the_counter_is_injected() -> None:
    other = (400.0, 300.0, 20.0, 10.0)
    state, out = run([dets(BOX, other)] * 4, state=CandidateSet(next_id=100))
    assert sorted(c.id for c in state.candidates) == [100, 101] and state.next_id == 102
    assert len(out[-1]) == 2


def test_update_does_not_mutate_the_state() -> None:
    state, _ = run([dets(BOX)] * 2)
    before = state.candidates
    update_persistence(state, NONE, None, CFG)
    update_persistence(state, dets(BOX), None, CFG)
    assert state.candidates == before
    with pytest.raises(AttributeError):
        state.next_id = 7  # type: ignore[misc]


# --------------------------------------------------------------------------- cast shadows


def _shadow_scene(cam_xy: tuple[int, int], block_y: int) -> np.ndarray:
    """Grey frame: textured ground seen from ``cam_xy``, a textured 12x24 block at (100, block_y)
    in ground coordinates, and its shadow (ground x 0.55) 6 px to its left, 2 px lower."""
    rng = np.random.default_rng(7)
    ground = cv2.GaussianBlur(rng.uniform(70, 190, (400, 400)).astype(np.float32), (0, 0), 0.8)
    tex = cv2.GaussianBlur(rng.uniform(150, 250, (24, 12)).astype(np.float32), (0, 0), 0.8)
    g = ground.copy()
    g[block_y + 2:block_y + 26, 94:100] *= 0.55
    g[block_y:block_y + 24, 100:112] = tex
    cx, cy = cam_xy
    return np.clip(g[cy:cy + 240, cx:cx + 320], 0, 255).astype(np.uint8)


# The camera moves (2, 1) px between frames, the block 3 px down: ground shifts by (-2, -1).
_H = np.array([[1.0, 0.0, -2.0], [0.0, 1.0, -1.0], [0.0, 0.0, 1.0]])
_PREV, _CUR = _shadow_scene((20, 20), 80), _shadow_scene((22, 21), 83)
_BLOCK = np.array([100 - 22, 83 - 21, 112 - 22, 107 - 21], float)  # block xyxy in the current frame
_SHADOW_X0 = 94 - 22


def _shadow_points() -> np.ndarray:
    x0, y0, x1, y1 = _BLOCK
    body = [(x0, y0), (x1 - 1, y0), (x0, y1 - 1), (x1 - 1, y1 - 1), (x0 + 6, y0 + 8), (x0 + 4, y0 + 16)]
    shadow = [(_SHADOW_X0, y0 + 2), (_SHADOW_X0, y1 + 1)]
    return np.array(body + shadow, float)


def test_corners_on_a_moving_shadow_are_left_out_of_the_box() -> None:
    pts = _shadow_points()
    flow = np.tile([0.0, 3.0], (len(pts), 1))
    # The corner hull (boxes are not fitted to the silhouette here): the block's corners only.
    cfg = replace(CFG, pad_px=0.0, shadow=True, refine_fit_speed_px=float("inf"))
    d = cluster_outliers(pts, flow, cfg, (320, 240), (_PREV, _CUR, _H))
    assert len(d) == 1
    x, y, w, h = d.xywh_px[0]
    np.testing.assert_allclose([x, y, x + w, y + h], _BLOCK - [0, 0, 1, 1], atol=1.0)
    # Switched off, the box reaches the shadow's far edge as before.
    off = cluster_outliers(pts, flow, replace(cfg, shadow=False), (320, 240), (_PREV, _CUR, _H))
    assert off.xywh_px[0][0] == pytest.approx(_SHADOW_X0)
    # Fitted to the silhouette (3 px/frame is fast enough): the shadow's pixels beside the
    # block's edge, which the shadow test cannot see, stay in, half its 6 px strip at most;
    # without the shadow test the whole strip is in.
    fitted = cluster_outliers(pts, flow, replace(cfg, refine_fit_speed_px=1.5), (320, 240), (_PREV, _CUR, _H))
    x, y, w, h = fitted.xywh_px[0]
    assert _SHADOW_X0 + 3 <= x <= _BLOCK[0]
    np.testing.assert_allclose([y, x + w], _BLOCK[[1, 2]], atol=1.0)
    unseen = cluster_outliers(pts, flow, replace(cfg, refine_fit_speed_px=1.5, shadow=False), (320, 240),
                              (_PREV, _CUR, _H))
    assert unseen.xywh_px[0][0] == pytest.approx(_SHADOW_X0)


def test_corners_on_the_shadow_are_flagged_as_the_shadow_map_flags_their_pixels() -> None:
    cfg = replace(CFG, shadow=True)
    pts = _shadow_points()
    flags = shadow_at(pts, _PREV, _CUR, _H, cfg)
    assert flags.tolist() == [False] * 6 + [True] * 2  # the block's corners, then the shadow's
    # Per corner (one patch each) as the map of the whole window: every pixel around the block.
    roi = (40, 40, 120, 120)
    shift = np.array([[1.0, 0.0, -roi[0]], [0.0, 1.0, -roi[1]], [0.0, 0.0, 1.0]])
    cur = _CUR[roi[1]:roi[3], roi[0]:roi[2]]
    warped = cv2.warpPerspective(_PREV, shift @ _H, (roi[2] - roi[0], roi[3] - roi[1]), flags=cv2.INTER_LINEAR)
    window, _ = shadow_maps(cur, warped, cv2.absdiff(cur, warped) > cfg.refine_diff_min, cfg)
    ys, xs = np.mgrid[roi[1] + 5:roi[3] - 5, roi[0] + 5:roi[2] - 5]
    grid = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(float)
    expected = window[ys.ravel() - roi[1], xs.ravel() - roi[0]]
    assert expected.sum() > 50  # the shadow strip is in the window
    np.testing.assert_array_equal(shadow_at(grid, _PREV, _CUR, _H, cfg), expected)
    # More corners than cv2.remap takes rows in one call: the same verdicts, in chunks.
    many = np.tile(grid, (-(-30001 // len(grid)), 1))[:30001]
    np.testing.assert_array_equal(shadow_at(many, _PREV, _CUR, _H, cfg), np.resize(expected, len(many)))


def test_refined_box_grows_less_into_a_moving_shadow() -> None:
    # A sparse cluster on the block's top corners. Shadow pixels whose window also holds the
    # block's edge are not recognised, so half the 6 px strip beside the block stays in.
    x0, y0, x1, y1 = _BLOCK
    hull = np.array([x0, y0, x1 - 1, y0 + 4])
    on = refine_box(hull, np.array([0.0, 3.0]), _PREV, _CUR, _H, replace(CFG, shadow=True))
    assert _SHADOW_X0 + 3 <= on[0] <= x0
    np.testing.assert_allclose(on[[1, 2]], _BLOCK[[1, 2]], atol=1.0)
    off = refine_box(hull, np.array([0.0, 3.0]), _PREV, _CUR, _H, replace(CFG, shadow=False))
    assert off[0] == pytest.approx(_SHADOW_X0)


def test_shadow_pixels_are_the_shadow_maps_pixels_judged_sparsely() -> None:
    """The sparse test refinement uses marks exactly what the map of the whole window marks,
    on the synthetic shadow and on whole simulated frames; ``among`` only narrows it."""
    from sitl import scenarios
    from sitl.render import Simulator

    cases = [(_CUR, cv2.warpPerspective(_PREV, _H, (320, 240), flags=cv2.INTER_LINEAR))]
    for name, k in (("out-of-view", 100), ("busy", 30)):
        sim = Simulator(scenarios.build(name, seed=0, n_frames=k + 2))
        g0, g1 = (cv2.cvtColor(sim.render(j).image_bgr, cv2.COLOR_BGR2GRAY) for j in (k, k + 1))
        cases.append((g1, cv2.warpPerspective(g0, sim.true_frame_homography(k, k + 1), g1.shape[::-1])))
    for cur, warped in cases:
        changed = cv2.absdiff(cur, warped) > CFG.refine_diff_min
        dense = shadow_maps(cur, warped, changed, CFG)[1]
        assert dense.sum() >= 20  # shadows to find
        np.testing.assert_array_equal(shadow_pixels(cur, warped, changed, CFG), dense)
        among = np.zeros_like(changed)
        among[:, : cur.shape[1] // 2] = True
        np.testing.assert_array_equal(shadow_pixels(cur, warped, changed, CFG, among=among), dense & among)
    blank = np.zeros((40, 40), np.uint8)
    assert not shadow_pixels(blank, blank, blank > 0, CFG).any()


def _slow_scene(k: int) -> np.ndarray:
    """Grey frame k of a still camera over textured ground and a bright textured 12x24 block at
    x = 100, y = 80 + 0.75 k: a vehicle too slow to show its silhouette against the last frame."""
    rng = np.random.default_rng(5)
    ground = cv2.GaussianBlur(rng.uniform(70, 150, (240, 320)).astype(np.float32), (0, 0), 0.8)
    tex = cv2.GaussianBlur(rng.uniform(170, 250, (24, 12)).astype(np.float32), (0, 0), 0.8)
    at = np.float32([[1, 0, 100], [0, 1, 80 + 0.75 * k]])
    block = cv2.warpAffine(tex, at, (320, 240), flags=cv2.INTER_LINEAR)
    cover = cv2.warpAffine(np.ones_like(tex), at, (320, 240), flags=cv2.INTER_LINEAR)
    return np.clip(ground * (1 - cover) + block, 0, 255).astype(np.uint8)


def test_a_slow_blob_is_fitted_against_an_older_frame() -> None:
    """At 0.75 px/frame the block is too slow to be fitted against the last frame, so its padded
    hull only grows; against the frame before that it has moved 1.5 px and is fitted: the pad
    goes, the box is the block's. Allowed only one frame back, it grows as without history."""
    f = [_slow_scene(k) for k in range(4)]
    block = np.array([100.0, 82.25, 112.0, 106.25])  # in frame 3
    core = np.array([101.0, 83.25, 111.0, 103.75])  # the corners' extent, just inside the block
    hull = core + [-2.0, -2.0, 2.0, 2.0]  # padded by pad_px
    eye, flow = np.eye(3), np.array([0.0, 0.75])
    as_xywh = lambda b: np.r_[b[:2], b[2:] - b[:2]][None]  # noqa: E731
    iou = lambda b: iou_matrix(as_xywh(b), as_xywh(block))[0, 0]  # noqa: E731
    cfg = replace(CFG, refine_max_baseline=3)
    history = [(f[1], eye), (f[0], eye)]  # 2 and 3 frames back
    fitted = refine_box(hull, flow, f[2], f[3], eye, cfg, core, history)
    np.testing.assert_allclose(fitted, block, atol=1.0)
    grown = refine_box(hull, flow, f[2], f[3], eye, cfg, core)
    assert np.all(grown[:2] <= hull[:2] + 0.5) and grown[2] >= hull[2]  # the pad kept
    assert iou(grown) < iou(fitted) - 0.08
    np.testing.assert_array_equal(refine_box(hull, flow, f[2], f[3], eye, replace(cfg, refine_max_baseline=1), core,
                                             history), grown)


def test_slow_vehicles_boxes_are_fitted_against_older_frames() -> None:
    """Against the simulator's truth, through the pipeline (which keeps the older frames):
    busy's cars move 0.5-1.5 px/frame, too slow to be fitted against the last frame; fitted
    against older ones their boxes match the truth better than the grown hulls do."""
    from sitl import scenarios
    from sitl.render import Simulator
    from tracking.pipeline import Pipeline, PipelineConfig
    from tracking.types import Frame

    sim = Simulator(scenarios.build("busy", seed=0, n_frames=30))
    pipes = {k: Pipeline(PipelineConfig(detect=replace(CFG, refine_max_baseline=k), learning=None)) for k in (1, 3)}
    ious: dict[int, list[float]] = {1: [], 3: []}
    for k in range(30):
        f = sim.render(k)
        t = f.truth
        gt = t.xywh_px[t.in_view & t.moving & (t.visibility > 0.9)]
        for n, pipe in pipes.items():
            blobs = pipe.step(Frame(k, f.t_ns, f.image_bgr)).blobs
            if k >= 3 and len(blobs) and len(gt):
                best = iou_matrix(blobs.xywh_px, gt).max(axis=1)
                ious[n] += best[best >= 0.3].tolist()
    assert len(ious[1]) >= 300 and len(ious[3]) >= 0.95 * len(ious[1])  # as many cars found
    assert np.median(ious[3]) >= np.median(ious[1]) + 0.03  # measured 0.52 -> 0.57


def test_shadow_settings_are_validated_by_name() -> None:
    for field, bad in (("shadow_gain_min", 0.0), ("shadow_gain_max", 1.0), ("shadow_gain_max", 0.2),
                       ("shadow_win_px", 4), ("shadow_ncc_min", 1.5), ("shadow_gain_vs_shift", 0.0)):
        with pytest.raises(ValueError, match=f"DetectConfig.{field}"):
            DetectConfig(**{field: bad})


# --------------------------------------------------------------------------- bland vehicles' fragments


def _road(vehicles: list[tuple[tuple[int, int, int, int], float]]) -> np.ndarray:
    """Grey road (~120, mild texture) with flat rectangles ``((x0, y0, x1, y1), grey)`` on it."""
    rng = np.random.default_rng(11)
    g = cv2.GaussianBlur(rng.uniform(105, 135, (240, 320)).astype(np.float32), (0, 0), 0.8)
    for (x0, y0, x1, y1), v in vehicles:
        g[y0:y1, x0:x1] = v
    return np.clip(g, 0, 255).astype(np.uint8)


def _ends(x0: float, y0: float, x1: float, y1: float, n: int = 4) -> np.ndarray:
    """Corners at a vehicle's two ends only (within 6 px of each), as a uniform roof gives
    them: ``n`` per end."""
    ys = np.linspace(y0, y1, n)
    dx = np.resize([0.0, 6.0], n)
    return np.vstack([np.column_stack([x0 + dx, ys]), np.column_stack([x1 - dx, ys])])


# The vehicles drive along x at 3 px/frame; the camera is still, so the background homography is
# the identity and every corner on a vehicle has residual flow (3, 0).
_EYE = np.eye(3)
_FLOW = (3.0, 0.0)
_NO_REFINE = replace(CFG, refine=False, pad_px=0.0)


def test_a_black_cars_two_ends_are_one_detection() -> None:
    car = (100, 100, 150, 118)  # 50 px long: its ends are farther apart than DBSCAN's eps
    cur = _road([(car, 25.0)])
    pts = _ends(*car)
    flow = np.tile(_FLOW, (len(pts), 1))
    joined = cluster_outliers(pts, flow, _NO_REFINE, (320, 240), (cur, cur, _EYE))
    np.testing.assert_allclose(joined.xywh_px, [(100, 100, 50, 18)])
    assert len(cluster_outliers(pts, flow, replace(_NO_REFINE, merge_fragments=False), (320, 240),
                               (cur, cur, _EYE))) == 2
    # A white truck's box between its cab and its rear is as good as a black roof.
    white = _road([(car, 230.0)])
    assert len(cluster_outliers(pts, flow, _NO_REFINE, (320, 240), (white, white, _EYE))) == 1


def test_two_cars_of_a_convoy_stay_apart() -> None:
    # Road between them: the same motion, along it, within reach, but not one vehicle.
    a, b = (100, 100, 120, 118), (150, 100, 170, 118)
    cur = _road([(a, 200.0), (b, 200.0)])
    pts = np.vstack([_ends(*a), _ends(*b)])
    flow = np.tile(_FLOW, (len(pts), 1))
    d = cluster_outliers(pts, flow, replace(_NO_REFINE, eps_px=10.0), (320, 240), (cur, cur, _EYE))
    np.testing.assert_allclose(d.xywh_px[np.argsort(d.xywh_px[:, 0])], [(100, 100, 20, 18), (150, 100, 20, 18)])


def test_fragments_across_the_motion_or_moving_differently_stay_apart() -> None:
    # Side by side with a dark gap between them (a shadow, a black car's roof seen across):
    # vehicles drive along their length, so neighbours across the motion are two vehicles.
    top, bottom = (100, 80, 130, 92), (100, 118, 130, 130)
    cur = _road([((100, 80, 130, 130), 25.0)])
    pts = np.vstack([_ends(*top), _ends(*bottom)])
    flow = np.tile(_FLOW, (len(pts), 1))
    cfg = replace(_NO_REFINE, eps_px=10.0)  # each end's corners are one cluster: four in all
    d = cluster_outliers(pts, flow, cfg, (320, 240), (cur, cur, _EYE))
    np.testing.assert_allclose(d.xywh_px[np.argsort(d.xywh_px[:, 1])], [(100, 80, 30, 12), (100, 118, 30, 12)])
    # Along the motion but one end 1.5 px/frame faster: not one rigid vehicle.
    car = (100, 100, 150, 118)
    pts = _ends(*car)
    flow = np.tile(_FLOW, (len(pts), 1))
    flow[4:] = (5.0, 0.0)
    cur = _road([(car, 25.0)])
    assert len(cluster_outliers(pts, flow, _NO_REFINE, (320, 240), (cur, cur, _EYE))) == 2


def test_a_few_stray_corners_at_a_trucks_far_end_join_its_cab() -> None:
    truck = (100, 100, 160, 120)
    cur = _road([(truck, 230.0)])
    cab = np.array([[155.0, 100.0], [160.0, 106.0], [156.0, 114.0], [160.0, 120.0]])
    rear = np.array([[100.0, 104.0], [101.0, 116.0]])  # two corners: too few for a cluster
    far = np.array([[20.0, 200.0]])  # a stray corner elsewhere moving alike joins nothing
    pts = np.vstack([cab, rear, far])
    flow = np.tile(_FLOW, (len(pts), 1))
    d = cluster_outliers(pts, flow, _NO_REFINE, (320, 240), (cur, cur, _EYE))
    np.testing.assert_allclose(d.xywh_px, [(100, 100, 60, 20)])
    np.testing.assert_array_equal(d.n_points, [6])


def _outline(x0: float, y0: float, x1: float, y1: float, step: float = 6.0) -> np.ndarray:
    """Corners round a textured vehicle's outline, ``step`` px apart: DBSCAN chains them."""
    xs = np.arange(x0, x1 + 0.1, step)
    ys = np.arange(y0, y1 + 0.1, step)
    return np.vstack([np.column_stack([xs, np.full(len(xs), y0)]), np.column_stack([xs, np.full(len(xs), y1)]),
                      np.column_stack([np.full(len(ys), x0), ys]), np.column_stack([np.full(len(ys), x1), ys])])


def test_a_convoy_chained_by_dbscan_is_split_at_the_road_between_cars() -> None:
    # Three cars 12 px apart along x: their corners are within eps_px of the next car's, so
    # DBSCAN makes one cluster; the road between them parts it.
    cars = [(100, 100, 124, 116), (136, 100, 160, 116), (172, 100, 196, 116)]
    cur = _road([(c, 210.0) for c in cars])
    pts = np.vstack([_outline(*c) for c in cars])
    flow = np.tile(_FLOW, (len(pts), 1))
    d = cluster_outliers(pts, flow, _NO_REFINE, (320, 240), (cur, cur, _EYE))
    np.testing.assert_allclose(d.xywh_px[np.argsort(d.xywh_px[:, 0])], [(100, 100, 24, 16), (136, 100, 24, 16),
                                                                          (172, 100, 24, 16)])
    merged = cluster_outliers(pts, flow, replace(_NO_REFINE, split_convoys=False), (320, 240), (cur, cur, _EYE))
    np.testing.assert_allclose(merged.xywh_px, [(100, 100, 96, 16)])


def test_cars_side_by_side_are_split_across_the_motion() -> None:
    # Two lanes, the cars level with each other and 10 px apart across the motion.
    cars = [(100, 100, 130, 114), (100, 124, 130, 138)]
    cur = _road([(c, 40.0) for c in cars])
    pts = np.vstack([_outline(*c) for c in cars])
    flow = np.tile(_FLOW, (len(pts), 1))
    d = cluster_outliers(pts, flow, _NO_REFINE, (320, 240), (cur, cur, _EYE))
    np.testing.assert_allclose(d.xywh_px[np.argsort(d.xywh_px[:, 1])], [(100, 100, 30, 14), (100, 124, 30, 14)])


def test_one_car_whose_body_is_the_roads_shade_is_not_split() -> None:
    # Corners only at the two ends, 24 px of body between them as grey as the road, but the
    # body's far half is in its own shade: not ground from side to side.
    car = (100, 100, 140, 118)
    cur = _road([(car, 120.0), ((108, 109, 132, 118), 70.0)])
    pts = np.vstack([_outline(100, 100, 106, 118, 3.0), _outline(134, 100, 140, 118, 3.0)])
    flow = np.tile(_FLOW, (len(pts), 1))
    cfg = replace(_NO_REFINE, merge_fragments=False)
    assert len(cluster_outliers(pts, flow, replace(cfg, eps_px=30.0), (320, 240), (cur, cur, _EYE))) == 1
    # The same corners over a flat road between the ends are two vehicles.
    flat = _road([((100, 100, 106, 118), 210.0), ((134, 100, 140, 118), 210.0)])
    assert len(cluster_outliers(pts, flow, replace(cfg, eps_px=30.0), (320, 240), (flat, flat, _EYE))) == 2


def _rigid(rng: np.random.Generator, xywh: tuple[float, float, float, float], n: int, flow: tuple[float, float],
           noise_px: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """``n`` corners of one vehicle (:func:`blob`) and their flows: its own, plus LK's noise."""
    return blob(rng, xywh, n), np.asarray(flow) + rng.normal(0.0, noise_px, (n, 2))


def test_cars_overlapping_at_different_speeds_are_split_by_their_flows() -> None:
    # Seen obliquely, a car in the far lane is half hidden behind the truck in the near one:
    # their hulls overlap, with no ground between, but the car is 0.8 px/frame slower.
    rng = np.random.default_rng(3)
    car, truck = (100.0, 100.0, 36.0, 17.0), (105.0, 110.0, 77.0, 31.0)
    (pa, fa), (pb, fb) = _rigid(rng, car, 10, (2.6, 0.0)), _rigid(rng, truck, 14, (3.4, 0.0))
    pts, flow = np.vstack([pa, pb]), np.vstack([fa, fb])
    merged = cluster_outliers(pts, flow, replace(_NO_REFINE, split_flow_min_px=None), (320, 240))
    np.testing.assert_allclose(merged.xywh_px, [(100, 100, 82, 41)])  # one cluster without the split
    d = cluster_outliers(pts, flow, _NO_REFINE, (320, 240))
    np.testing.assert_allclose(d.xywh_px[np.argsort(d.xywh_px[:, 1])], [car, truck])
    np.testing.assert_allclose(d.flow_px[np.argsort(d.xywh_px[:, 1])], [fa.mean(axis=0), fb.mean(axis=0)])


def test_one_vehicles_noisy_flows_and_a_small_cars_lagging_outline_are_not_split() -> None:
    rng = np.random.default_rng(4)
    pts, flow = _rigid(rng, (100.0, 100.0, 40.0, 20.0), 30, (3.0, 0.0), noise_px=0.15)
    assert len(cluster_outliers(pts, flow, _NO_REFINE, (320, 240))) == 1
    # An 11x26 px car: 4 corners on its body, 4 on its outline tracking a mix of car and road.
    # Two groups 0.5 px apart, but fewer than split_flow_min_points a side.
    pts = blob(rng, (100.0, 100.0, 11.0, 26.0), 8)
    flow = np.vstack([np.tile((0.0, -2.1), (4, 1)), np.tile((0.0, -1.6), (4, 1))]) + rng.normal(0, 0.03, (8, 2))
    assert CFG.split_flow_min_points > 4
    assert len(cluster_outliers(pts, flow, _NO_REFINE, (320, 240))) == 1
    assert len(cluster_outliers(pts, flow, replace(_NO_REFINE, split_flow_min_points=3), (320, 240))) == 2


def test_sides_of_a_flow_cut_keep_their_hulls_when_refining() -> None:
    # Both cars change the difference image in one connected blob: fitted to it, each side
    # would grow back into the pair.
    rng = np.random.default_rng(5)
    prev = _road([((100, 100, 136, 117), 40.0), ((105, 110, 182, 141), 230.0)])
    cur = _road([((103, 100, 139, 117), 40.0), ((108, 110, 185, 141), 230.0)])
    (pa, fa), (pb, fb) = _rigid(rng, (103.0, 100.0, 36.0, 17.0), 10, (2.6, 0.0)), \
        _rigid(rng, (108.0, 110.0, 77.0, 31.0), 14, (3.4, 0.0))
    d = cluster_outliers(np.vstack([pa, pb]), np.vstack([fa, fb]), CFG, (320, 240), (prev, cur, _EYE))
    assert len(d) == 2
    pad = CFG.pad_px
    np.testing.assert_allclose(d.xywh_px[np.argsort(d.xywh_px[:, 1])],
                               [(103 - pad, 100 - pad, 36 + 2 * pad, 17 + 2 * pad),
                                (108 - pad, 110 - pad, 77 + 2 * pad, 31 + 2 * pad)])


def test_cars_side_by_side_in_dim_light_are_told_apart_by_their_speeds() -> None:
    """Against the simulator's truth, from the real front end: occlusion (seed 0) at frames
    335-345, dimmed, three vehicles in two lanes at 9, 11 and 12.5 m/s overlap in the image;
    the slowest, half hidden behind the truck, gets its own detection once flows split them."""
    from sitl import scenarios
    from sitl.render import Simulator
    from tracking.config import MotionConfig
    from tracking.motion import estimate_motion

    sim = Simulator(scenarios.build("occlusion", seed=0, n_frames=346))
    frames = [sim.render(k) for k in range(335, 346)]
    greys = [cv2.cvtColor(f.image_bgr, cv2.COLOR_BGR2GRAY) for f in frames]
    found = {"split": 0, "merged": 0}
    for k in range(1, len(greys)):
        motion = estimate_motion(greys[k - 1], greys[k], MotionConfig())
        t = frames[k].truth
        car = t.xywh_px[list(t.ids).index(1)]
        assert t.visibility[list(t.ids).index(1)] > 0.5 and t.speed_m_s[list(t.ids).index(1)] == pytest.approx(9.0)
        for name, cfg in (("split", CFG), ("merged", replace(CFG, split_flow_min_px=None))):
            d = detect_moving(motion, cfg, SIZE, greys[k - 1], greys[k])
            found[name] += bool(len(d)) and iou_matrix(d.xywh_px, car[None]).max() >= 0.3
    assert found["split"] >= 8 and found["merged"] == 0, found


def test_the_spanning_tree_is_minimal_and_rooted() -> None:
    import scipy.sparse.csgraph

    from tracking.detect import _spanning_tree

    rng = np.random.default_rng(5)
    for n in (2, 7, 40):
        pts = rng.uniform(0, 100, (n, 2))
        order, parent, length = _spanning_tree(pts)
        dist = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(axis=2))
        assert length.sum() == pytest.approx(scipy.sparse.csgraph.minimum_spanning_tree(dist).sum())
        assert sorted(order) == list(range(n)) and parent[order[0]] == -1
        seen = {int(order[0])}
        for v in order[1:]:  # each point joins a point already in the tree, by the link's length
            assert parent[v] in seen and length[v] == pytest.approx(dist[v, parent[v]])
            seen.add(int(v))


def test_fragment_settings_are_validated_by_name() -> None:
    for field, bad in (("merge_fragments", 1), ("merge_max_gap_px", -1.0), ("merge_flow_tol_px", float("nan")),
                       ("merge_flow_rel", -0.1), ("merge_min_contrast", float("inf")), ("split_convoys", 0),
                       ("split_min_gap_px", 0.0), ("split_min_ground_px", float("nan")), ("split_ground_tol", -0.1),
                       ("split_flow_min_px", 0.0), ("split_flow_min_px", float("inf")), ("split_flow_ratio", -1.0),
                       ("split_flow_min_points", 0), ("split_flow_min_points", 2.5), ("ground_eps_m", 0.0),
                       ("ground_eps_m", float("nan")), ("ground_eps_m", "4")):
        with pytest.raises(ValueError, match=f"DetectConfig.{field}"):
            DetectConfig(**{field: bad})
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="DetectConfig.refine_max_baseline"):
            DetectConfig(refine_max_baseline=bad)



def test_boxes_refined_together_are_refined_as_each_alone() -> None:
    """refine_boxes packs every box's window into one canvas: no window may see another's."""
    from sitl import scenarios
    from sitl.render import Simulator

    sim = Simulator(scenarios.build("busy", seed=0, n_frames=30))
    f0, f1 = sim.render(20), sim.render(21)
    g0, g1 = (cv2.cvtColor(f.image_bgr, cv2.COLOR_BGR2GRAY) for f in (f0, f1))
    h = sim.true_frame_homography(20, 21)
    t = f1.truth
    keep = t.in_view & t.moving & (t.visibility > 0.9)
    gt = t.xywh_px[keep]
    gt = gt[(gt[:, 0] > 20) & (gt[:, 1] > 20) & (gt[:, 0] + gt[:, 2] < 620) & (gt[:, 1] + gt[:, 3] < 460)]
    assert len(gt) >= 8
    centre, half = gt[:, :2] + gt[:, 2:] / 2, gt[:, 2:] / 4
    hulls = np.hstack([centre - half, centre + half])  # the middle of each vehicle, as its corners give
    flows = np.zeros((len(hulls), 2))
    together = refine_boxes(hulls, flows, g0, g1, h, CFG)
    alone = np.array([refine_box(b, f, g0, g1, h, CFG) for b, f in zip(hulls, flows)])
    np.testing.assert_array_equal(together, alone)
    as_xywh = lambda b: np.hstack([b[:, :2], b[:, 2:] - b[:, :2]])  # noqa: E731
    iou = lambda b: np.diag(iou_matrix(as_xywh(b), gt))  # noqa: E731
    assert np.count_nonzero(iou(together) > iou(hulls) + 0.01) >= len(gt) // 3  # they did grow toward the vehicles
    # Fitted boxes (flows above refine_fit_speed_px) are packed the same way.
    fast = np.tile([2.0, 0.0], (len(hulls), 1))
    together = refine_boxes(hulls, fast, g0, g1, h, CFG)
    alone = np.array([refine_box(b, f, g0, g1, h, CFG) for b, f in zip(hulls, fast)])
    np.testing.assert_array_equal(together, alone)


def test_fast_vehicles_boxes_are_fitted_to_their_silhouettes() -> None:
    """Against the simulator's truth, from the real front end (corners, LK, LMedS, DBSCAN):
    convoy cars moving 2.0-2.6 px/frame show their whole silhouette in the difference, and the
    boxes fitted to it match the truth better than the padded corner hulls do."""
    from sitl import scenarios
    from sitl.render import Simulator
    from tracking.config import MotionConfig
    from tracking.motion import estimate_motion

    sim = Simulator(scenarios.build("pan-convoy", seed=0, n_frames=211))
    greys = [cv2.cvtColor(sim.render(k).image_bgr, cv2.COLOR_BGR2GRAY) for k in range(190, 211)]
    ious: dict[str, list[float]] = {"fitted": [], "hull": []}
    for k in range(1, len(greys)):
        motion = estimate_motion(greys[k - 1], greys[k], MotionConfig())
        t = sim.render(190 + k).truth
        gt = t.xywh_px[t.in_view & t.moving & (t.visibility > 0.9)]
        for name, cfg in (("fitted", CFG), ("hull", replace(CFG, refine_fit_speed_px=float("inf")))):
            d = detect_moving(motion, cfg, SIZE, greys[k - 1], greys[k])
            if len(d) and len(gt):
                best = iou_matrix(d.xywh_px, gt).max(axis=1)
                ious[name] += best[best >= 0.3].tolist()
    n_fitted, n_hull = len(ious["fitted"]), len(ious["hull"])
    assert n_hull >= 100 and n_fitted >= 0.95 * n_hull  # as many cars found
    assert np.median(ious["fitted"]) >= np.median(ious["hull"]) + 0.05


# --------------------------------------------------------------------------- the aperture problem


def _row_of_corners(y: float, normal: tuple[float, float], ratio: float, n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """``n`` corners along a horizontal band about ``y`` with the given structure (nx, ny, ratio)."""
    pts = np.column_stack([np.linspace(200.0, 240.0, n), y + np.tile([-3.0, 3.0], n)[:n]])  # a 40x6 px band
    return pts, np.tile([*normal, ratio], (n, 1))


def test_a_cluster_sliding_along_its_edges_is_dropped() -> None:
    """Corners on a horizontal line (edge normal vertical, λmin/λmax 0.2) moving along the line
    are LK sliding (the ends of lane dashes); the same corners moving across it, or corners on
    edges that cross the motion, move for real."""
    along, s_along = _row_of_corners(100.0, (0.0, 1.0), 0.2)
    across, s_across = _row_of_corners(250.0, (0.0, 1.0), 0.2)
    crossing, s_crossing = _row_of_corners(400.0, (1.0, 0.0), 0.2)  # vertical edges, motion along x
    pts = np.vstack([along, across, crossing])
    flow = np.vstack([np.tile([1.5, 0.0], (8, 1)), np.tile([0.0, 1.5], (8, 1)), np.tile([1.5, 0.0], (8, 1))])
    structure = np.vstack([s_along, s_across, s_crossing])
    kept = cluster_outliers(pts, flow, CFG, SIZE, structure=structure)
    centres_y = np.sort(kept.xywh_px[:, 1] + kept.xywh_px[:, 3] / 2)
    np.testing.assert_allclose(centres_y, [250.0, 400.0])
    # Off, or without the corners' structure, all three are boxes.
    assert len(cluster_outliers(pts, flow, replace(CFG, aperture_share=None), SIZE, structure=structure)) == 3
    assert len(cluster_outliers(pts, flow, CFG, SIZE)) == 3


def test_a_mostly_sliding_cluster_with_real_corners_is_kept() -> None:
    """A car moving along its length has sliding corners on its long sides, and corners at its
    ends whose edges cross the motion: a quarter of those is enough to keep it."""
    pts, structure = _row_of_corners(100.0, (0.0, 1.0), 0.2)
    structure[::4] = [1.0, 0.0, 0.2]
    flow = np.tile([1.5, 0.0], (8, 1))
    assert len(cluster_outliers(pts, flow, CFG, SIZE, structure=structure)) == 1
    assert len(cluster_outliers(pts, flow, replace(CFG, aperture_share=0.7), SIZE, structure=structure)) == 0
    # Isotropic corners (λmin/λmax 0.8) cannot slide, whatever their direction.
    structure[:] = [0.0, 1.0, 0.8]
    assert len(cluster_outliers(pts, flow, CFG, SIZE, structure=structure)) == 1


def test_a_cluster_too_slow_to_have_a_direction_is_kept() -> None:
    pts, structure = _row_of_corners(100.0, (0.0, 1.0), 0.2)
    assert len(cluster_outliers(pts, np.tile([0.2, 0.0], (8, 1)), CFG, SIZE, structure=structure)) == 1


def test_dropping_a_cluster_renumbers_the_others() -> None:
    """The clusters after a dropped one keep their own boxes (labels are renumbered, not left
    with a hole that would give an empty cluster)."""
    first, s_first = _row_of_corners(250.0, (0.0, 1.0), 0.8)
    gone, s_gone = _row_of_corners(100.0, (0.0, 1.0), 0.2)
    last, s_last = _row_of_corners(400.0, (0.0, 1.0), 0.8)
    pts = np.vstack([first, gone, last])
    flow = np.tile([1.5, 0.0], (24, 1))
    d = cluster_outliers(pts, flow, CFG, SIZE, structure=np.vstack([s_first, s_gone, s_last]))
    np.testing.assert_allclose(np.sort(d.xywh_px[:, 1] + d.xywh_px[:, 3] / 2), [250.0, 400.0])
    np.testing.assert_array_equal(d.n_points, [8, 8])


def test_phantoms_on_lane_markings_go_and_the_vehicles_stay() -> None:
    """Against the simulator's truth: orbit's first 300 frames show blobs on empty road where
    LK slides along the lane dashes' ends. With the aperture test, far fewer detections lie off
    every vehicle, and nearly as many lie on one."""
    from sitl import scenarios
    from sitl.render import Simulator
    from sitl.telemetry import telemetry_at_frames
    from tracking.motion import HomographyPrior
    from tracking.pipeline import Pipeline, PipelineConfig
    from tracking.prior import homography_prior
    from tracking.types import Frame

    sc = scenarios.build("orbit", seed=0, n_frames=300)
    sim, tel = Simulator(sc), telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    pipes = {k: Pipeline(PipelineConfig(detect=replace(CFG, aperture_share=v), learning=None))
             for k, v in (("off", None), ("on", CFG.aperture_share))}
    hits = {k: 0 for k in pipes}
    phantoms = {k: 0 for k in pipes}
    for k in range(sc.n_frames):
        f = sim.render(k)
        prior = HomographyPrior(homography_prior(sim.k, r_bc, tel[k - 1], tel[k]), confident=True) if k else None
        gt = f.truth.xywh_px[f.truth.in_view]
        for key, pipe in pipes.items():
            d = pipe.step(Frame(k, f.t_ns, f.image_bgr), prior).detections.xywh_px
            if len(d):
                best = iou_matrix(d, gt).max(axis=1) if len(gt) else np.zeros(len(d))
                hits[key] += int(np.count_nonzero(best >= 0.3))
                phantoms[key] += int(np.count_nonzero(best == 0))
    assert phantoms["off"] >= 40  # measured 87 off, 2 on
    assert phantoms["on"] <= 0.25 * phantoms["off"]
    assert hits["on"] >= 0.95 * hits["off"]  # measured 672 off, 650 on


def test_aperture_settings_are_validated_by_name() -> None:
    for field, bad in (("aperture_share", 0.0), ("aperture_share", 1.5), ("aperture_share", True),
                       ("aperture_corner_ratio", 0.0), ("aperture_max_cos", float("nan")), ("aperture_max_cos", 2.0)):
        with pytest.raises(ValueError, match=f"DetectConfig.{field}"):
            DetectConfig(**{field: bad})
    assert DetectConfig(aperture_share=None).aperture_share is None
