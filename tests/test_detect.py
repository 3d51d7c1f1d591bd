"""Outlier clustering and the persistency rule."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking.config import DetectConfig
from tracking.detect import CandidateSet, carry_boxes, cluster_outliers, update_persistence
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
    assert len(cluster_outliers(pts, flow, replace(CFG, flow_weight=0.0), SIZE)) == 1
    assert len(cluster_outliers(pts, flow, replace(CFG, flow_weight=4.0), SIZE)) == 2


def test_no_points_no_detections() -> None:
    d = cluster_outliers(np.zeros((0, 2)), np.zeros((0, 2)), CFG, SIZE)
    assert len(d) == 0 and d.xywh_px.shape == (0, 4)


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
