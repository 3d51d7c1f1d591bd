"""Track lifecycle under constructed detection streams."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest

from tracking.association import TrackAction
from tracking.geometry import iou_matrix, shift_to_contain
from tracking.track_config import AssociationConfig, TrackerConfig
from tracking.tracker import MISSING, Track, Tracker, TrackState, next_state, published
from tracking.types import Detections

SIZE = (640, 480)
DT = 1.0 / 30.0
T, C, K, R = TrackState.TENTATIVE, TrackState.CONFIRMED, TrackState.COASTING, TrackState.REMOVED


def dets(*boxes: tuple[float, float, float, float]) -> Detections:
    b = np.array(boxes, float).reshape(-1, 4)
    return Detections(b, np.ones(len(b)), np.full(len(b), 5))


def shift(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def test_birth_confirmation_coasting_and_timeout() -> None:
    trk = Tracker(TrackerConfig(max_coast_s=0.35, max_coast_frames=100))
    (a,) = trk.update(dets((100, 100, 20, 20)), None, 0.1, SIZE)
    assert (a.id, a.state, a.hits, a.age_frames, a.misses) == (1, T, 1, 1, 0)
    assert a.xywh_px == (100, 100, 20, 20) and a.velocity_px_s == (0, 0)
    (a,) = trk.update(dets((101, 100, 20, 20)), shift(0, 0), 0.1, SIZE)
    assert (a.state, a.hits, a.action) == (C, 2, TrackAction.CORRECT)
    states = [trk.update(dets(), None, 0.1, SIZE) for _ in range(4)]
    assert [s[0].state for s in states[:3]] == [K, K, K]
    assert [s[0].misses for s in states[:3]] == [1, 2, 3]
    assert states[2][0].coast_s == pytest.approx(0.3) and states[2][0].confidence == pytest.approx(0.0)
    assert states[3] == () and [(r.id, r.state) for r in trk.removed] == [(1, R)]  # 0.4 s > 0.35 s


def test_frame_limit_and_reacquisition_keep_the_id() -> None:
    trk = Tracker(TrackerConfig(max_coast_s=10.0, max_coast_frames=3))
    box = (200, 200, 20, 20)
    for _ in range(2):
        trk.update(dets(box), None, DT, SIZE)
    for _ in range(3):
        (a,) = trk.update(dets(), None, DT, SIZE)
    assert a.state is K
    (a,) = trk.update(dets(box), None, DT, SIZE)  # back after 3 misses: same track
    assert (a.id, a.state, a.misses) == (1, C, 0)
    for _ in range(3):
        trk.update(dets(), None, DT, SIZE)
    assert trk.update(dets(), None, DT, SIZE) == ()  # 4 misses > 3


def test_unconfirmed_tentative_track_is_dropped() -> None:
    trk = Tracker(TrackerConfig(confirm_hits=2, window_frames=3))
    trk.update(dets((50, 50, 20, 20)), None, DT, SIZE)
    assert trk.update(dets(), None, DT, SIZE)[0].state is T
    assert trk.update(dets(), None, DT, SIZE) == ()
    assert trk.removed[0].hits == 1


def test_leaving_the_view_removes_before_the_timeout() -> None:
    trk = Tracker(TrackerConfig(max_coast_s=5.0, max_coast_frames=1000, exit_margin_px=5.0))
    for k in range(8):  # moving right at 4 px/frame (120 px/s), seen until near the border
        out = trk.update(dets((590.0 + 4 * k, 200, 20, 20)), None, DT, SIZE)
    assert out[0].state is C and out[0].velocity_px_s[0] == pytest.approx(120, rel=0.1)
    coasting = []
    while out := trk.update(dets(), None, DT, SIZE):
        coasting.append(out[0].xywh_px[0] + 10)
    # last seen centroid ~628; coasting on ~4 px/frame it passes 640 + 5 within ~5 frames, not 5 s
    assert 2 <= len(coasting) <= 5 and max(coasting) <= 645 < trk.removed[0].xywh_px[0] + 10
    assert trk.removed[0].state is R


def _leaving_right(seed: int, config: TrackerConfig | None = None) -> tuple[Tracker, list[Track]]:
    """A 20x10 box at 3 px/frame (90 px/s) to the right, detected with +-1.5 px jitter and
    clipped by the image's right border as it leaves; the tracks of every frame."""
    rng = np.random.default_rng(seed)
    trk, seen = Tracker(config), []
    for k in range(80):
        x0, y0 = 400.0 + 3.0 * k + rng.uniform(-1.5, 1.5), 200.0 + rng.uniform(-1.5, 1.5)
        x1 = min(x0 + 20.0, SIZE[0])
        out = trk.update(dets((x0, y0, x1 - x0, 10.0)) if x1 - x0 >= 4 else dets(), shift(0, 0), DT, SIZE)
        seen += list(out)
    return trk, seen


def test_travel_velocity_averages_the_jitter_and_ignores_the_clipped_boxes() -> None:
    truth = np.array([90.0, 0.0])
    for seed in range(3):
        last_v = {}
        for contain in (False, True):
            trk, seen = _leaving_right(seed, TrackerConfig(contain_resize=contain))
            inside = [t for t in seen if t.state is C and t.xywh_px[0] + t.xywh_px[2] < SIZE[0] - 1 and t.age_frames > 20]
            kf_err = [np.linalg.norm(np.subtract(t.velocity_px_s, truth)) for t in inside]
            travel_err = [np.linalg.norm(np.subtract(t.travel_velocity_px_s, truth)) for t in inside]
            assert np.mean(travel_err) < 0.5 * np.mean(kf_err), (np.mean(travel_err), np.mean(kf_err))
            last = seen[-1] if not trk.removed else trk.removed[0]
            assert np.linalg.norm(np.subtract(last.travel_velocity_px_s, truth)) < 12.0
            last_v[contain] = last.velocity_px_s[0]
        # Clipped at the border, a blob's centroid slows and so does a filter corrected to it;
        # the travel velocity does not. A resize that only holds the clipped blob slows less.
        assert last_v[False] < 0.8 * truth[0]
        assert abs(last_v[True] - truth[0]) < abs(last_v[False] - truth[0])


def test_travel_velocity_is_carried_into_the_new_image() -> None:
    trk = Tracker()
    for k in range(12):
        (t,) = trk.update(dets((100.0 + 3 * k, 200, 20, 10)), shift(0, 0), DT, SIZE)
    assert t.travel_velocity_px_s == pytest.approx((90.0, 0.0), abs=5.0)
    zoom = np.diag([2.0, 2.0, 1.0])  # the camera zooms in 2x: image velocities double
    (t,) = trk.update(dets(), zoom, DT, SIZE)
    assert t.travel_velocity_px_s == pytest.approx((180.0, 0.0), abs=10.0)


def test_a_detection_driving_the_other_way_does_not_measure_the_track() -> None:
    """A look-alike of the next lane, driving the other way, passes through a track whose car
    the detector missed that frame: it must not pull the track (a hand-over, the ID then goes
    with it). One driving the track's way, or with no known motion, measures it."""
    def drive(flow: tuple[float, float] | None, cfg: TrackerConfig = TrackerConfig()) -> Track:
        trk = Tracker(cfg)
        for k in range(12):
            (t,) = trk.update(Detections(np.array([[100.0 + 3 * k, 200, 20, 10]]), np.ones(1), np.full(1, 5),
                                         np.array([[3.0, 0.0]])), shift(0, 0), DT, SIZE)
        assert t.travel_velocity_px_s == pytest.approx((90.0, 0.0), abs=5.0)  # 3 px/frame
        other = np.array([[136.0 + 6, 204, 20, 10]])  # overlapping the prediction, 6 px ahead of it
        (t,) = trk.update(Detections(other, np.ones(1), np.full(1, 5),
                                     None if flow is None else np.array([flow])), shift(0, 0), DT, SIZE)
        return t
    against = drive((-3.0, 0.0))
    assert against.measured_xywh_px is None and against.xywh_px[0] == pytest.approx(136.0, abs=1.0)  # coasts on
    for flow in ((3.0, 0.0), None, (-0.5, 0.0)):  # its way, unknown, too slow to have a direction
        assert drive(flow).measured_xywh_px == pytest.approx((142.0, 204, 20, 10)), flow
    assert drive((-3.0, 0.0), TrackerConfig(max_heading_deg=180.0)).measured_xywh_px is not None


@pytest.mark.parametrize("flow_var", [0.25, None])
def test_a_blobs_flow_measures_the_velocity_and_a_search_does_not(flow_var: float | None) -> None:
    """A car at 2 px/frame whose blob is its rear, the front under an occluder: the blob's
    centroid stands still, its corners' flow says 2 px/frame."""
    from tracking.track_config import KalmanConfig
    trk = Tracker(TrackerConfig(kalman=KalmanConfig(flow_var=flow_var)))

    def blob(x: float, w: float) -> Detections:
        return Detections(np.array([[x, 100.0, w, 20.0]]), np.ones(1), np.full(1, 5), np.array([[2.0, 0.0]]))
    for k in range(6):  # driving in the open
        (a,) = trk.update(blob(100.0 + 2 * k, 40.0), shift(0, 0), DT, SIZE)
    for k in range(6, 14):  # the front hides: the visible rear's box keeps its centre
        (a,) = trk.update(blob(100.0 + 2 * k, 40.0 - 4 * (k - 5)), shift(0, 0), DT, SIZE)
    v = a.velocity_px_s[0] * DT
    if flow_var is None:
        assert v < 1.0  # the centroid alone: the standing blob
    else:
        assert v > 1.5  # nearer the car's 2 px/frame than the blob's 0 (the centroid still pulls)
    # A search's box has no flow: it measures the position only.
    trk = Tracker(TrackerConfig(kalman=KalmanConfig(flow_var=flow_var)))
    found = iter([(100.0 + 2 * k, 100.0, 40.0, 20.0) for k in range(2, 12)])
    for k in range(2):
        trk.update(blob(100.0 + 2 * k, 40.0), shift(0, 0), DT, SIZE)
    for _ in range(10):
        (a,) = trk.update(Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), np.zeros((0, 2))), shift(0, 0),
                          DT, SIZE, search=lambda t: next(found))
    assert a.velocity_px_s[0] * DT == pytest.approx(2.0, rel=0.2)  # learnt from the positions alone


def test_ids_are_never_reused_and_come_from_the_injected_counter() -> None:
    trk = Tracker(TrackerConfig(), ids=itertools.count(100))
    box = (300, 300, 20, 20)
    seen = []
    for _ in range(3):
        for _ in range(2):
            seen += [t.id for t in trk.update(dets(box), None, DT, SIZE)]
        while trk.update(dets(), None, 0.5, SIZE):
            pass
    assert sorted(set(seen)) == [100, 101, 102]


def test_merge_coasts_both_and_separation_restores_them() -> None:
    trk = Tracker(TrackerConfig())
    a_box, b_box = (100, 100, 20, 20), (122, 100, 20, 20)
    for _ in range(2):
        trk.update(dets(a_box, b_box), None, DT, SIZE)
    out = trk.update(dets((100, 100, 42, 20)), None, DT, SIZE)
    assert [(t.id, t.state, t.action) for t in out] == [(1, K, TrackAction.MERGE), (2, K, TrackAction.MERGE)]
    out = trk.update(dets(a_box, b_box), None, DT, SIZE)
    assert [(t.id, t.state) for t in out] == [(1, C), (2, C)]


def test_split_keeps_the_track_and_spawns_nothing() -> None:
    trk = Tracker(TrackerConfig())
    for _ in range(2):
        trk.update(dets((100, 100, 40, 20)), None, DT, SIZE)
    (a,) = trk.update(dets((100, 100, 18, 20), (122, 100, 14, 20)), None, DT, SIZE)
    assert (a.id, a.state, a.action) == (1, C, TrackAction.SPLIT)
    assert a.xywh_px[2:] == pytest.approx((40, 20))  # a fragment moves the centroid, not the size
    assert a.hits == 2  # a fragment is not an Object hit


def test_shift_to_contain_moves_a_box_as_little_as_it_must() -> None:
    box = np.array([100.0, 100, 40, 20])
    np.testing.assert_allclose(shift_to_contain(box, (110, 105, 8, 8)), box)  # a part inside: stays
    np.testing.assert_allclose(shift_to_contain(box, (95, 115, 8, 8)), (95, 103, 40, 20))  # juts out left, below
    np.testing.assert_allclose(shift_to_contain(box, (130, 90, 60, 50)), (130, 100, 40, 20))  # a larger blob: inside it
    np.testing.assert_allclose(shift_to_contain(box, (300, 100, 8, 8)), (268, 100, 40, 20))  # far off: just reaches it


@pytest.mark.parametrize("contain", [True, False])
def test_a_fragment_with_no_search_moves_the_track_only_as_far_as_it_must(contain: bool) -> None:
    # The car's two ends came out as two blobs (Split): both lie inside the track's box, so
    # with containment its centre stays at (120, 110); corrected to the better fragment's
    # centre it is pulled to that end.
    trk = Tracker(TrackerConfig(contain_fragments=contain))
    for _ in range(3):
        trk.update(dets((100, 100, 40, 20)), None, DT, SIZE)
    (a,) = trk.update(dets((100, 104, 12, 12), (128, 104, 12, 12)), None, DT, SIZE)
    assert a.action is TrackAction.SPLIT and a.xywh_px[2:] == pytest.approx((40, 20))
    cx = a.xywh_px[0] + a.xywh_px[2] / 2
    if contain:
        assert cx == pytest.approx(120.0, abs=0.01)
    else:
        assert abs(cx - 120.0) > 3.0


@pytest.mark.parametrize("contain", [True, False])
@pytest.mark.parametrize("blob, centre_x_meas", [
    ((100, 98, 60, 24), 121.5),  # the car and its shadow to the right (a lone Merge)
    ((128, 103, 10, 14), 120.25),  # only the car's right end (a lone Split)
])
def test_a_resize_moves_the_box_only_as_far_as_its_new_size_must(contain: bool, blob, centre_x_meas) -> None:
    # The track (100, 100, 40, 20) meets one blob nothing else claims, within the resize
    # bounds: its size moves by size_alpha toward the blob's. With containment the centre is
    # measured where a box of that new size, moved as little as it must, holds the blob (or
    # lies within it): x 120 -> centre_x_meas; without, at the blob's centre, 130 or 133.
    cfg = TrackerConfig(contain_resize=contain)
    trk = Tracker(cfg)
    for _ in range(3):
        trk.update(dets((100, 100, 40, 20)), None, DT, SIZE)
    (a,) = trk.update(dets(blob), None, DT, SIZE)
    assert a.action is TrackAction.RESIZE
    alpha = cfg.kalman.size_alpha
    box = np.asarray(a.xywh_px)
    assert box[2:] == pytest.approx((1 - alpha) * np.array([40, 20]) + alpha * np.array(blob[2:]))
    cx, cy = box[:2] + box[2:] / 2
    assert cy == pytest.approx(110.0, abs=0.01)  # the new height holds (or fits in) the blob as it is
    if contain:
        assert 120.0 <= cx <= centre_x_meas + 1e-9
    else:
        assert cx > 123.0


@pytest.mark.parametrize("contain", [True, False])
def test_a_small_near_blob_pulls_the_track_only_to_reach_it_and_keeps_its_size(contain: bool) -> None:
    # egtest01's case: the only blob is a small part of the car, just past the track's lower
    # edge (no overlap: a Near match, far smaller than the track).
    trk = Tracker(TrackerConfig(contain_fragments=contain))
    for _ in range(3):
        trk.update(dets((100, 100, 40, 20)), None, DT, SIZE)
    (a,) = trk.update(dets((104, 121, 6, 8)), None, DT, SIZE)
    assert a.action is TrackAction.NEAR
    cy = a.xywh_px[1] + a.xywh_px[3] / 2
    if contain:
        assert a.xywh_px[2:] == pytest.approx((40, 20))
        assert 110.0 < cy <= 119.0 + 1e-6  # the box at most moves down until it holds the blob
    else:
        assert a.xywh_px[2] < 40.0  # the fragment's size leaks into the track's


def _into_occluder(config: TrackerConfig, leftward: bool) -> tuple[list[Track], list[float]]:
    """A 30x14 car at 2.5 px/frame (75 px/s) drives behind an occluder whose near edge is at x
    = 250 (still camera): only the part of it short of the edge is detected, with its corners'
    flow, until it is gone. Rightward it comes from x = 100; leftward, the picture is mirrored
    about the edge (it comes from x = 400). The tracks of every frame, and the car's true centre x."""
    trk, seen, truth = Tracker(config), [], []
    for k in range(70):
        x0 = 100.0 + 2.5 * k
        x1 = min(x0 + 30.0, 250.0)
        if leftward:
            x0, x1 = 500.0 - x1, 500.0 - x0
        blob = [(x0, 200.0, x1 - x0, 14.0)] if x1 - x0 >= 3.0 else []
        d = Detections(np.array(blob, float).reshape(-1, 4), np.ones(len(blob)), np.full(len(blob), 5),
                       np.tile([-2.5 if leftward else 2.5, 0.0], (len(blob), 1)))
        (t,) = trk.update(d, shift(0, 0), DT, SIZE)
        seen.append(t)
        centre_x = 115.0 + 2.5 * k
        truth.append(500.0 - centre_x if leftward else centre_x)
    return seen, truth


@pytest.mark.parametrize("leftward", [False, True])
def test_a_car_going_behind_an_occluder_keeps_its_size(leftward: bool) -> None:
    # From frame 49 the car's rear alone is seen: an Object while 0.7 of the track's width or
    # more shows, then a lone Split, down to 5 px at frame 58; then nothing. Kept at its size,
    # the box only holds the sliver and coasts on around the car; resized to the sliver, it
    # shrinks (the gates that scale with it, near and course, shrink too) and its centre falls
    # further back.
    kept, truth = _into_occluder(TrackerConfig(), leftward)
    resized, _ = _into_occluder(TrackerConfig(hide_shrink_ratio=None), leftward)
    assert [t.action for t in kept[53:59]] == [TrackAction.RESIZE] * 6
    assert min(t.xywh_px[2] for t in kept) > 25.0
    assert resized[-1].xywh_px[2] < 17.0
    # How far the track's centre is behind the car's, along its travel.
    lag = lambda t, x: (-1.0 if leftward else 1.0) * (x - (t.xywh_px[0] + t.xywh_px[2] / 2))
    assert lag(kept[-1], truth[-1]) < 5.0  # 11 frames after the car was gone
    assert lag(resized[-1], truth[-1]) > lag(kept[-1], truth[-1]) + 2.0


@pytest.mark.parametrize("car_offset_px", [0.0, 18.0])
def test_a_track_too_large_for_its_car_still_shrinks(car_offset_px: float) -> None:
    # Born on a 60 px blob (the car and another in line, parted since): from frame 20 only the
    # 24 px car is seen, inside the track. At the track's rear (offset 0), it could be a car
    # going behind something, which takes the time to travel its length, 60 px at 75 px/s (24
    # frames); a blob still that small after it is the car's size, and the track resizes
    # toward it. Anywhere else (offset 18 px, past a quarter of the length) it resizes at once.
    trk, sizes = Tracker(), []
    for k in range(90):
        x0 = 100.0 + 2.5 * k
        blob = (x0, 200.0, 60.0, 14.0) if k < 20 else (x0 + car_offset_px, 200.0, 24.0, 14.0)
        d = Detections(np.array([blob], float), np.ones(1), np.full(1, 5), np.array([[2.5, 0.0]]))
        (t,) = trk.update(d, shift(0, 0), DT, SIZE)
        sizes.append(t.xywh_px[2])
    if car_offset_px == 0.0:
        assert min(sizes[20:40]) > 59.0  # kept while it could be a car going behind something
    else:
        assert sizes[25] < 50.0
    assert sizes[-1] < 30.0


def test_search_seam_feeds_coasting_tracks() -> None:
    calls: list[Track] = []

    def search(t: Track) -> tuple[float, float, float, float] | None:
        calls.append(t)
        return (t.xywh_px[0] + 1, t.xywh_px[1], 20, 20) if t.id == 1 else None

    trk = Tracker(TrackerConfig())
    trk.update(dets((100, 100, 20, 20), (300, 300, 20, 20)), None, DT, SIZE, search=search)
    assert calls == []  # tentative tracks are not searched
    trk.update(dets((100, 100, 20, 20), (300, 300, 20, 20)), None, DT, SIZE, search=search)
    assert calls == []  # both corrected by association
    out = trk.update(dets(), None, DT, SIZE, search=search)
    assert [c.id for c in calls] == [1, 2] and calls[0].action is TrackAction.COAST
    assert [(t.state, t.searched, t.misses) for t in out] == [(C, True, 0), (K, False, 1)]


@pytest.mark.parametrize("accel", [None, 2.0])
def test_search_finds_off_the_cars_course_are_refused(accel: float | None) -> None:
    """The camera pans 2 px/frame, and a car (20 px long) drives with it at 2 px/frame over
    the ground: it stands still in the image at x = 150. Detected for 30 frames, it goes behind
    a tree; the search's finds are a patch of ground it passed 8 frames before (16 px behind
    it, moving with the ground). Taken, they carry the track off with the ground; refused
    (further from where the car's course puts it than 0.5 box lengths plus 1 box length/s²
    times t²), the track coasts on with its car, and its model counts as having looked and
    missed. A car that brakes at 1 box length/s² (20 px/s²), followed by finds where it
    really is, is searched throughout."""
    cfg = TrackerConfig(search_reckon_accel_boxes_s2=accel, max_coast_s=2.0)
    pan = shift(-2.0, 0.0)
    dt = 0.04
    trk = Tracker(cfg, ids=itertools.count(1))
    for k in range(45):
        patch = np.array([134.0 - 2.0 * max(k - 30, 0), 100, 20, 10])
        out = trk.update(dets((150, 100, 20, 10)) if k < 30 else dets(), pan, dt, SIZE, search=lambda t: patch)
    (t,) = out
    if accel is None:
        assert t.searched and t.xywh_px[0] == pytest.approx(patch[0], abs=2)
    else:
        assert not t.searched and t.state is K and t.unseen
        assert t.xywh_px[0] == pytest.approx(150, abs=1)
    braking = Tracker(cfg, ids=itertools.count(1))
    x, v = 150.0, 50.0  # image x; v: px/s over the ground
    for k in range(60):
        if k >= 30:
            v = max(v - 20.0 * dt, 0.0)
        x += v * dt - 2.0
        out = braking.update(dets((x, 100, 20, 10)) if k < 30 else dets(), pan, dt, SIZE,
                             search=lambda t: np.array([x, 100, 20, 10]))
        if k >= 30:
            assert out[0].searched, k
    assert out[0].xywh_px[0] == pytest.approx(x, abs=1)


@pytest.mark.parametrize("on_course", [True, False])
def test_a_track_in_a_merge_does_not_take_the_car_in_front(on_course: bool) -> None:
    """Car A (20 px long) drives right at 2 px/frame, detected for 20 frames. Then its blob
    merges with the car behind it (a 60x20 blob around its track: a Merge) while car B, which
    follows 1.6 box lengths in front, is detected on its own, clear of the blob and within the
    near gate. A cannot have got that far ahead in a frame: with ``merge_near_on_course`` its
    track stays in the Merge and B is born a new track; without, A's track takes B (the ID
    swap of pan-convoy seed 4, frame 384)."""
    trk = Tracker(TrackerConfig(merge_near_on_course=on_course), ids=itertools.count(1))
    for k in range(20):
        trk.update(dets((100 + 2 * k, 100, 20, 10)), None, DT, SIZE)
    x = 100 + 2 * 20
    out = {t.id: t for t in trk.update(dets((x - 40, 95, 60, 20), (x + 32, 100, 20, 10)), None, DT, SIZE)}
    if on_course:
        assert out[1].action is TrackAction.MERGE and out[1].measured_xywh_px is None
        assert out[2].state is T and out[2].xywh_px == pytest.approx((x + 32, 100, 20, 10))
    else:
        assert out[1].action is TrackAction.NEAR and out[1].measured_xywh_px == pytest.approx((x + 32, 100, 20, 10))
        assert set(out) == {1}


def test_a_coasting_track_its_model_looked_for_and_missed_is_not_published() -> None:
    """Car 1's model searched and did not find it (MISSING: under a tree); car 2 has no model to
    look with (None). Both coast, only car 2's prediction is shown; found again, car 1 is."""
    answer: dict[int, object] = {1: MISSING, 2: None}
    trk = Tracker(TrackerConfig(unseen_grace_frames=0))
    for _ in range(3):
        trk.update(dets((100, 100, 20, 20), (300, 300, 20, 20)), None, DT, SIZE, search=lambda t: answer[t.id])
    out = trk.update(dets(), None, DT, SIZE, search=lambda t: answer[t.id])
    assert [(t.id, t.state, t.unseen) for t in out] == [(1, K, True), (2, K, False)]
    assert [t.id for t in published(out)] == [2]
    answer[1] = (101.0, 100.0, 20.0, 20.0)
    out = trk.update(dets(), None, DT, SIZE, search=lambda t: answer[t.id])
    assert [(t.id, t.state, t.unseen, t.searched) for t in out] == [(1, C, False, True), (2, K, False, False)]
    assert [t.id for t in published(out)] == [1, 2]


def test_a_search_refused_as_another_tracks_vehicle_leaves_the_track_unseen() -> None:
    """Car 1's search finds car 2 where car 2's track is predicted: refused, car 1 was looked for
    and not found, so its coasting prediction is not shown."""
    trk = Tracker(TrackerConfig(search_exclusive_iou=0.3, unseen_grace_frames=0))
    search = lambda t: (130.0, 100.0, 20.0, 20.0) if t.id == 1 else None  # noqa: E731
    for _ in range(3):
        trk.update(dets((100, 100, 20, 20), (130, 100, 20, 20)), None, DT, SIZE, search=search)
    out = trk.update(dets(), None, DT, SIZE, search=search)
    assert [(t.id, t.state, t.unseen) for t in out] == [(1, K, True), (2, K, False)]
    assert [t.id for t in published(out)] == [2]


@pytest.mark.parametrize("grace", [0, 3])
def test_an_unseen_track_is_hidden_only_after_its_grace_of_missed_looks(grace: int) -> None:
    """The search misses car 1 in frames 1-2, finds it in frame 3 (the count starts again),
    then misses it for good: its prediction is shown while the misses in a row are at most
    ``grace``, hidden from the next one on."""
    answer: list[object] = [MISSING, MISSING, (101.0, 100.0, 20.0, 20.0)] + [MISSING] * 6
    trk = Tracker(TrackerConfig(unseen_grace_frames=grace))
    for _ in range(3):
        trk.update(dets((100, 100, 20, 20)), None, DT, SIZE)
    shown_at, misses_in_a_row = [], 0
    for a in answer:
        (t,) = trk.update(dets(), None, DT, SIZE, search=lambda _t, a=a: a)
        misses_in_a_row = misses_in_a_row + 1 if a is MISSING else 0
        assert t.unseen == (misses_in_a_row > grace)
        shown_at.append(bool(published((t,))))
    assert shown_at == [n <= grace for n in (1, 2, 0, 1, 2, 3, 4, 5, 6)]


@pytest.mark.parametrize("exclusive", [0.3, None])
def test_a_search_that_finds_another_tracks_vehicle_is_refused(exclusive: float | None) -> None:
    """Two cars side by side, undetected for a frame: car 1's search finds car 2 (a look-alike)
    where car 2's track is predicted. Refused, car 1's track coasts and both keep their IDs;
    taken, the two tracks are duplicates and car 2's is dropped. (A jump of a car length in a
    frame is off any car's course: the reckoning gate would refuse it too, so it is off here.)"""

    def search(t: Track) -> tuple[float, float, float, float] | None:
        return (130.0, 100.0, 20.0, 20.0) if t.id == 1 else None  # both searches see car 2

    trk = Tracker(TrackerConfig(search_exclusive_iou=exclusive, search_reckon_accel_boxes_s2=None))
    for _ in range(3):
        trk.update(dets((100, 100, 20, 20), (130, 100, 20, 20)), None, DT, SIZE, search=search)
    out = {t.id: t for t in trk.update(dets(), None, DT, SIZE, search=search)}
    if exclusive is not None:
        assert sorted(out) == [1, 2]
        assert (out[1].state, out[1].searched, out[1].xywh_px[0]) == (K, False, pytest.approx(100.0, abs=0.5))
        assert (out[2].state, out[2].searched) == (K, False)
    else:
        assert sorted(out) == [1] and out[1].searched and out[1].measured_xywh_px == (130.0, 100.0, 20.0, 20.0)
        assert [t.id for t in trk.dropped] == [2]


def _cv_run(frame_steps: list[int], h_known: bool = True, seed: int = 0, near_gate: float = 1.0) -> tuple[list, list]:
    """A car moving at (3, 1) px/frame over the ground under an unsteady camera pan.

    The pan swings by up to 6 px/frame, so the car's image motion is far from constant velocity:
    only the carry through H makes it so. ``frame_steps`` are the frames elapsed between updates
    (2 = one frame dropped). Returns the IDs of published tracks and their IoU with the truth.
    """
    rng = np.random.default_rng(seed)
    trk = Tracker(TrackerConfig(association=AssociationConfig(near_gate=near_gate)))
    car_world, cam, k = np.array([200.0, 200.0]), np.zeros(2), 0
    ids, ious = [], []
    for n in frame_steps:
        pan = np.zeros(2)
        for _ in range(n):
            k += 1
            pan += (6 * np.sin(k / 4), 4 * np.cos(k / 3))
        car_world += n * np.array([3.0, 1.0])
        cam += pan
        truth = np.array([*(car_world - cam), 24.0, 16.0])
        seen = truth + np.r_[rng.uniform(-1, 1, 2), rng.uniform(-1.5, 1.5, 2)]  # DBSCAN-ish jitter
        h = shift(*-pan) if h_known else None
        out = [t for t in trk.update(dets(tuple(seen)), h, n * DT, SIZE) if t.state is not T]
        if out:
            ids.append(tuple(t.id for t in out))
            ious.append(float(iou_matrix(np.array(out[0].xywh_px), truth)[0, 0]))
    return ids, ious


def test_constant_velocity_under_camera_pan_keeps_one_id_and_overlap() -> None:
    ids, ious = _cv_run([1] * 60)
    assert set(ids) == {(1,)} and len(ids) >= 57  # confirmed on the 2nd or 3rd frame (jitter)
    assert min(ious) >= 0.5 and np.mean(ious) > 0.8
    def n_ids(frames: list) -> int:
        return len({i for frame_ids in frames for i in frame_ids})

    # The same stream without the carry breaks up under Algorithm 1 alone, and the near-gate
    # step is what holds it together better when the homography is missing.
    paper = n_ids(_cv_run([1] * 60, h_known=False, near_gate=0.0)[0])
    assert paper > 1 and n_ids(_cv_run([1] * 60, h_known=False)[0]) < paper


def test_dropped_frames_use_the_real_dt() -> None:
    steps = [1] * 10 + [2, 1, 3, 1, 1, 2] * 5
    ids, ious = _cv_run(steps, seed=1)
    assert set(ids) == {(1,)} and min(ious) >= 0.5


def test_deterministic() -> None:
    assert _cv_run([1, 2, 1] * 10, seed=3) == _cv_run([1, 2, 1] * 10, seed=3)


def test_next_state_rules() -> None:
    cfg = TrackerConfig(confirm_hits=2, window_frames=3, max_coast_s=1.0, max_coast_frames=5)
    assert next_state(T, True, 2, 2, 0, 0.0, False, cfg) is C
    assert next_state(T, False, 1, 2, 1, 0.1, False, cfg) is T
    assert next_state(T, False, 1, 3, 2, 0.1, False, cfg) is R
    assert next_state(C, False, 5, 9, 1, 0.03, False, cfg) is K
    assert next_state(K, True, 5, 9, 0, 0.0, False, cfg) is C
    assert next_state(K, False, 5, 9, 6, 0.2, False, cfg) is R
    assert next_state(K, False, 5, 9, 2, 1.01, False, cfg) is R
    assert next_state(C, True, 5, 9, 0, 0.0, True, cfg) is R


def test_bad_dt_is_refused() -> None:
    with pytest.raises(ValueError, match="dt_s must be"):
        Tracker().update(dets(), None, -0.1, SIZE)


@pytest.mark.parametrize("cls, field, value, allowed", [
    (TrackerConfig, "confirm_hits", 0, ">= 1"),
    (TrackerConfig, "window_frames", 1, ">= confirm_hits=2"),
    (TrackerConfig, "max_coast_s", 0.0, "> 0"),
    (TrackerConfig, "max_coast_frames", 0, ">= 1"),
    (TrackerConfig, "exit_margin_px", -1.0, ">= 0"),
    (TrackerConfig, "restore_probation_s", -0.1, ">= 0 (0 disables)"),
    (TrackerConfig, "travel_alpha", 0.0, "in (0, 1]"),
    (TrackerConfig, "max_heading_deg", -1.0, "in [0, 180]"),
    (TrackerConfig, "heading_min_speed_px", float("inf"), "a finite number >= 0"),
    (TrackerConfig, "contain_fragments", 1, "a bool"),
    (TrackerConfig, "contain_resize", 1, "a bool"),
    (TrackerConfig, "hide_shrink_ratio", 1.0, "None or in (0, 1)"),
    (TrackerConfig, "hide_rear_tolerance_boxes", -0.1, "in [0, 1]"),
    (TrackerConfig, "duplicate_keeps_whole", 1, "a bool"),
    (TrackerConfig, "claim_when_confirmed", 1, "a bool"),
    (TrackerConfig, "unseen_grace_frames", -1, "an int >= 0"),
    (TrackerConfig, "search_exclusive_iou", 0.0, "None or in (0, 1]"),
    (TrackerConfig, "search_exclusive_iou", 1.5, "None or in (0, 1]"),
    (TrackerConfig, "share_min_frames", 51, "None or an int in [1, share_window_frames=50]"),
    (TrackerConfig, "share_min_frames", 0, "None or an int in [1, share_window_frames=50]"),
    (TrackerConfig, "established_share", 1.5, "None or in [0, 1]"),
    (TrackerConfig, "established_share", float("nan"), "None or in [0, 1]"),
    (TrackerConfig, "search_reckon_accel_boxes_s2", -1.0, "None or a finite number >= 0"),
    (TrackerConfig, "search_reckon_slack_boxes", float("inf"), "a finite number >= 0"),
    (TrackerConfig, "merge_near_on_course", 1, "a bool"),
    (AssociationConfig, "overlap_th", 1.0, "in (0, 1)"),
    (AssociationConfig, "merge_near_ahead", "yes", "a bool"),
    (AssociationConfig, "merge_near_behind_max_boxes", -0.5, "None or a finite number >= 0"),
    (AssociationConfig, "split_resize_max_area_ratio", 0.5, "a number >= 1 (inf: no limit)"),
])
def test_config_errors_name_the_field(cls: type, field: str, value: float, allowed: str) -> None:
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.{field} must be .*{re.escape(allowed)}, got"):
        cls(**{field: value})


def test_moves_against_judges_only_known_motions_with_a_direction() -> None:
    from tracking.geometry import moves_against

    east = np.array([3.0, 0.0])
    assert moves_against(east, -east, 90.0, 1.0)
    assert moves_against(east, np.array([-1.0, 3.0]), 90.0, 1.0)  # 108 degrees apart
    assert not moves_against(east, np.array([1.0, 3.0]), 90.0, 1.0)  # 72 degrees apart
    assert moves_against(east, np.array([1.0, 3.0]), 45.0, 1.0)
    assert not moves_against(east, -east, 180.0, 1.0)
    for unknown in (None, np.array([np.nan, np.nan]), np.array([-0.5, 0.0])):
        assert not moves_against(east, unknown, 90.0, 1.0) and not moves_against(unknown, east, 90.0, 1.0)


@pytest.mark.parametrize("merged, in_merge_lost", [(True, True), (False, True), (True, False)])
def test_a_car_the_share_rule_ends_inside_a_merged_blob_is_lost_not_dropped(merged: bool, in_merge_lost: bool) -> None:
    """Two cars, detected apart for three frames, then one blob (or nothing) while the cascade
    keeps finding each where predicted: after the share window the share rule ends both. In
    the blob they are cars the detector merged, lost (their models kept for a claim); found
    by searches alone they may be phantoms on static texture, dropped."""
    trk = Tracker(TrackerConfig(share_lost_in_merge=in_merge_lost))
    a_box, b_box = (100, 100, 20, 20), (122, 100, 20, 20)
    for _ in range(3):
        trk.update(dets(a_box, b_box), None, DT, SIZE)
    blob = dets((100, 100, 42, 20)) if merged else dets()
    for k in range(100):
        out = trk.update(blob, None, DT, SIZE, search=lambda t: t.xywh_px)
        if trk.removed or trk.dropped:
            break
        assert [(t.action, t.searched) for t in out] == [(TrackAction.MERGE if merged else TrackAction.COAST, True)] * 2
    # Ended as its detection history filled the share window (two detected frames after birth,
    # then none), not by a timeout.
    assert k + 3 == TrackerConfig().share_window_frames
    ended = sorted(t.id for t in (trk.removed if merged and in_merge_lost else trk.dropped))
    assert ended == [1, 2] and (trk.dropped if merged and in_merge_lost else trk.removed) == ()
