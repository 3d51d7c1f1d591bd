"""Lost targets and their return: the re-capture metric, the tracker's restore/claim seams,
duplicate suppression and the reach gate of lost targets (paper §5.3)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from tracking.evaluation import recapture_events
from tracking.learning.config import ReacquireConfig
from tracking.geometry import (
    CameraPose,
    apply_homography,
    image_to_plane_homography,
    intrinsic_matrix,
    plane_homography_between,
    plane_to_image_homography,
    rotation_body_from_camera,
)
from tracking.learning.pool import LostTarget
from tracking.track_config import TrackerConfig
from tracking.association import TrackAction
from tracking.tracker import Track, Tracker, TrackState, published
from tracking.types import Detections


def _dets(*boxes) -> Detections:
    b = np.array(boxes, float).reshape(-1, 4)
    return Detections(b, np.ones(len(b)), np.full(len(b), 5))


def _gt(vid: int, frames, box=(100, 100, 20, 10), vis: float = 1.0) -> list[list[float]]:
    return [[f, vid, *box, vis] for f in frames]


def test_recapture_events_measure_frames_to_the_old_id_and_note_a_new_one() -> None:
    gt = np.array(_gt(1, range(0, 20)) + _gt(1, range(40, 60)) + _gt(2, range(0, 10), (300, 50, 20, 10))
                  + _gt(2, range(30, 40), (300, 50, 20, 10)), float)
    tracks = ([[f, 7, 101, 100, 20, 10] for f in range(0, 20)] + [[f, 9, 100, 101, 20, 10] for f in range(40, 45)]
              + [[f, 7, 100, 100, 20, 10] for f in range(45, 60)])
    ev = {e.vehicle_id: e for e in recapture_events(gt, np.array(tracks, float))}
    assert (ev[1].left_frame, ev[1].return_frame, ev[1].old_id, ev[1].frames, ev[1].new_id) == (19, 40, 7, 5, 9)
    assert ev[2].old_id is None and ev[2].frames is None  # never tracked: does not count


def test_a_partly_hidden_return_starts_counting_when_it_is_visible_enough() -> None:
    gt = np.array(_gt(1, range(0, 20)) + _gt(1, range(40, 45), vis=0.5) + _gt(1, range(45, 60)), float)
    tracks = [[f, 3, 100, 100, 20, 10] for f in list(range(0, 20)) + list(range(47, 60))]
    (e,) = recapture_events(gt, np.array(tracks, float))
    assert (e.return_frame, e.frames) == (45, 2)


def test_a_claimed_detection_is_born_confirmed_under_the_lost_id() -> None:
    trk = Tracker(TrackerConfig(), ids=itertools.count(1))
    trk.update(_dets((10, 10, 20, 10)), np.eye(3), 0.04, (640, 480))
    out = trk.update(_dets((10, 10, 20, 10), (300, 200, 20, 10)), np.eye(3), 0.04, (640, 480),
                     claim=lambda box, flow, taken: 42 if box[0] > 100 else None)
    by_id = {t.id: t for t in out}
    assert set(by_id) == {1, 42}
    assert by_id[42].state is TrackState.CONFIRMED and by_id[42].measured_xywh_px == (300, 200, 20, 10)
    nxt = trk.update(_dets((12, 10, 20, 10), (303, 200, 20, 10), (500, 400, 20, 10)), np.eye(3), 0.04, (640, 480))
    assert sorted(t.id for t in nxt) == [1, 2, 42]  # the counter is not consumed by a restoration


@pytest.mark.parametrize("when_confirmed", [True, False])
def test_a_tentative_track_may_be_claimed_in_the_frame_it_would_be_shown(when_confirmed: bool) -> None:
    """pan-convoy seed 0, frame 271: car 3 came back into view; its lost model scored its first
    detection, a box off the car, below the claim's bar, so it was born tentative, and the next
    detection (which the model accepted) confirmed it in the same frame: it was shown under a
    new ID before any claim saw it. With ``claim_when_confirmed`` the confirming frame is still
    offered to the claim; without, only frames in which the track stays tentative are."""
    cfg = dataclasses.replace(TrackerConfig(), claim_when_confirmed=when_confirmed)
    trk = Tracker(cfg, ids=itertools.count(1))
    looks = iter([None, 3])  # the lost model: refuses the first box, accepts the second
    asked = []

    def claim(box, flow, taken):
        asked.append(tuple(box))
        return next(looks)

    (t,) = trk.update(_dets((300, 200, 30, 16)), np.eye(3), 0.04, (640, 480), claim=claim)
    assert (t.id, t.state) == (1, TrackState.TENTATIVE) and not published(trk.tracks)
    (t,) = trk.update(_dets((302, 200, 30, 16)), np.eye(3), 0.04, (640, 480), claim=claim)
    assert t.state is TrackState.CONFIRMED
    if when_confirmed:
        assert t.id == 3 and asked == [(300, 200, 30, 16), (302, 200, 30, 16)]
    else:
        assert t.id == 1 and asked == [(300, 200, 30, 16)]
    assert [x.id for x in published(trk.tracks)] == [t.id]


def _a_lost_car(config: TrackerConfig, w_px: float, h_px: float) -> tuple[Tracker, Track]:
    """A tracker whose one car, confirmed at ``w_px`` x ``h_px``, drove out of sight: it
    coasted, then was removed (lost, not dropped). Returns the tracker and the car's track."""
    trk = Tracker(config, ids=itertools.count(1))
    for k in range(10):
        trk.update(_dets((300 + 2 * k, 200, w_px, h_px)), np.eye(3), 0.04, (640, 480))
    (car,) = trk.tracks
    assert car.state is TrackState.CONFIRMED
    for _ in range(200):
        trk.update(_dets(), np.eye(3), 0.04, (640, 480))
        if trk.removed:
            break
    assert [t.id for t in trk.removed] == [car.id] and not trk.dropped
    return trk, car


def _restored_from_a_fragment(frames: int) -> list:
    """A car confirmed at 11x28, lost, claimed back from an 8x18 fragment, then its whole blob
    (26x27) for five frames: the track after each of those frames."""
    trk, car = _a_lost_car(dataclasses.replace(TrackerConfig(), restored_resize_frames=frames), 11, 28)
    (t,) = trk.update(_dets((469, 391, 8, 18)), np.eye(3), 0.04, (640, 480), claim=lambda box, flow, taken: car.id)
    assert (t.id, t.state, t.xywh_px) == (car.id, TrackState.CONFIRMED, (469, 391, 8, 18))
    return [trk.update(_dets((466 - k, 382 - k, 26, 27)), np.eye(3), 0.04, (640, 480))[0] for k in range(5)]


def test_a_target_restored_from_a_fragment_takes_its_whole_blob() -> None:
    """out-of-view seed 2, frame 545: car 2 came back turned round and was claimed from an 8x18
    fragment of itself; the next blob, the whole car (26x27), is 4.9 times that box, a Merge by
    the area bound, but about the area it had when lost (683 px²): a resize. Here the car is
    lost at 11x28, and the blob is 2.3 times that. Once no longer a
    fragment of that car (over half its area) the usual bound applies again. Without the rule
    (``restored_resize_frames=0``) it coasted inside its own blob, kept small by its search."""
    with_rule, without = _restored_from_a_fragment(10), _restored_from_a_fragment(0)
    assert with_rule[0].action is TrackAction.RESIZE and with_rule[0].measured_xywh_px == (466, 382, 26, 27)
    grown = with_rule[0].xywh_px[2] * with_rule[0].xywh_px[3]
    assert grown > 11 * 28 / 2  # no longer a fragment of the car it was: the usual bound again
    assert all(t.action is TrackAction.MERGE for t in with_rule[1:])
    assert all(t.action is TrackAction.MERGE and t.measured_xywh_px is None for t in without)
    assert without[-1].xywh_px[2] * without[-1].xywh_px[3] == pytest.approx(8 * 18)  # kept a fragment


def test_a_target_claiming_a_track_born_of_a_merged_blob_takes_the_claimed_detections_size() -> None:
    """pan-convoy seed 3, frames 380-381: two cars came back into view as one 56x23 blob (too
    large to be either lost car: a new tentative track), and the next frame the lost car 2
    claimed that track from a 31x14 detection. The track had been smoothing the pair's size:
    over the next ten frames its box went from 53 to 34 px wide (the cars are about 20),
    partly on the other car. The claimed detection is the car's size."""
    trk, car = _a_lost_car(TrackerConfig(), 20, 14)
    asked = []

    def claim(box, flow, taken):
        asked.append(tuple(box))
        return car.id if box[2] * box[3] <= 2.5 * 20 * 14 else None  # the pool refuses an outgrown blob

    (pair,) = trk.update(_dets((556, 136, 56, 23)), np.eye(3), 0.04, (640, 480), claim=claim)
    assert pair.id != car.id and pair.state is TrackState.TENTATIVE
    (t,) = trk.update(_dets((523, 131, 31, 14)), np.eye(3), 0.04, (640, 480), claim=claim)
    assert asked == [(556, 136, 56, 23), (523, 131, 31, 14)]
    assert (t.id, t.state) == (car.id, TrackState.CONFIRMED)
    assert t.xywh_px[2:] == pytest.approx((31, 14))
    # A claim from a detection no larger than the target was keeps the usual smoothing.
    trk2, car2 = _a_lost_car(TrackerConfig(), 20, 14)
    trk2.update(_dets((556, 136, 24, 16)), np.eye(3), 0.04, (640, 480), claim=lambda box, flow, taken: None)
    (t2,) = trk2.update(_dets((560, 136, 20, 14)), np.eye(3), 0.04, (640, 480), claim=lambda box, flow, taken: car2.id)
    assert t2.id == car2.id and t2.xywh_px[2:] == pytest.approx((24 - 0.15 * 4, 16 - 0.15 * 2))


def test_restore_refuses_a_live_id() -> None:
    trk = Tracker(TrackerConfig(), ids=itertools.count(1))
    trk.update(_dets((10, 10, 20, 10)), np.eye(3), 0.04, (640, 480))
    assert trk.restore(5, np.array([200, 200, 20, 10.0])).id == 5
    assert [t.id for t in trk.tracks] == [1, 5]
    with pytest.raises(ValueError, match="live"):
        trk.restore(5, np.array([300, 200, 20, 10.0]))


def test_a_searched_sliver_inside_a_detected_track_is_dropped_as_a_duplicate() -> None:
    trk = Tracker(TrackerConfig(confirm_hits=1, window_frames=1), ids=itertools.count(1))
    trk.update(_dets((100, 100, 40, 20), (100, 130, 30, 8)), np.eye(3), 0.04, (640, 480))
    # Frame 2: the big car is detected; the sliver's search locks onto the car's top edge
    # (IoU 0.18 with the car's track: under search_exclusive_iou, so the find is taken).
    out = trk.update(_dets((100, 100, 40, 20)), np.eye(3), 0.04, (640, 480),
                     search=lambda t: np.array([104, 102, 24, 6.0]) if t.id == 2 else None)
    assert [t.id for t in out] == [1]
    assert [t.id for t in trk.dropped] == [2] and trk.removed == ()
    # A find overlapping the car's track by more is refused: the sliver coasts where it was.
    trk3 = Tracker(TrackerConfig(confirm_hits=1, window_frames=1), ids=itertools.count(1))
    trk3.update(_dets((100, 100, 40, 20), (100, 130, 30, 8)), np.eye(3), 0.04, (640, 480))
    out = trk3.update(_dets((100, 100, 40, 20)), np.eye(3), 0.04, (640, 480),
                      search=lambda t: np.array([104, 102, 30, 8.0]) if t.id == 2 else None)
    assert [(t.id, t.searched) for t in out] == [(1, False), (2, False)] and trk3.dropped == ()
    # Side by side (a convoy) they are not duplicates.
    trk2 = Tracker(TrackerConfig(confirm_hits=1, window_frames=1), ids=itertools.count(1))
    trk2.update(_dets((100, 100, 40, 20), (145, 100, 40, 20)), np.eye(3), 0.04, (640, 480))
    assert len(trk2.update(_dets((100, 100, 40, 20), (145, 100, 40, 20)), np.eye(3), 0.04, (640, 480))) == 2


@pytest.mark.parametrize("outer, kept", [((96, 98, 30, 16), 2), ((90, 95, 40, 24), 1)])
def test_of_two_tracks_one_inside_the_other_the_whole_vehicle_stays_unless_its_box_holds_several(outer, kept) -> None:
    """A car (track 1, older) whose box lies inside a truck's (track 2): a vehicle passing
    another, or a sliver on it. Twice its area (within association's resize bound of 2.5), the
    outer box is one vehicle, whose track stays (truck4: a white car passing the truck took its
    track over); four times its area, the outer box is a merge of several, and the older stays."""
    trk = Tracker(TrackerConfig(confirm_hits=1, window_frames=1), ids=itertools.count(1))
    for _ in range(2):  # both born in the first frame; duplicates are judged from the next
        out = trk.update(_dets((100, 100, 20, 12), outer), np.eye(3), 0.04, (640, 480))
    assert [t.id for t in out] == [kept]
    assert [t.id for t in trk.dropped] == [3 - kept] and trk.removed == ()


def test_a_lost_target_is_looked_for_where_its_ground_went_and_within_its_reach() -> None:
    cfg = ReacquireConfig(reach_base_boxes=2.0, max_speed_boxes_s=3.0)
    lt = LostTarget(model=None, lost_t_ns=0, xywh_px=np.array([-30.0, 100, 20, 10]))  # left through the left edge
    pan = np.array([[1, 0, 50.0], [0, 1, 0], [0, 0, 1]])  # the camera pans back: ground moves right
    for _ in range(4):
        lt.carry(pan, 0.04)
    np.testing.assert_allclose(lt.xywh_px, [170, 100, 20, 10])
    assert lt.reachable(np.array([175, 102, 20, 10.0]), cfg)
    assert not lt.reachable(np.array([500, 300, 20, 10.0]), cfg)  # a look-alike across the image
    for _ in range(100):  # 4 s unseen: reach 2 + 12 box lengths = 280 px
        lt.carry(np.eye(3), 0.04)
    assert lt.reachable(np.array([420, 100, 20, 10.0]), cfg) and not lt.reachable(np.array([520, 100, 20, 10.0]), cfg)


def test_a_lost_target_carried_far_off_the_image_keeps_a_cars_size_and_past_the_horizon_is_nowhere() -> None:
    # A frame-to-frame homography with perspective: it sends the line y = -2500 to infinity.
    # Far above the image its derivative is large, and compounded frame after frame it would
    # blow the lost car's box up until every detection in the image lay "within reach".
    cfg = ReacquireConfig(reach_base_boxes=2.0, max_speed_boxes_s=3.0)
    h = np.array([[1, 0, 0], [0, 1, 0], [0, 4e-4, 1.0]])
    lt = LostTarget(model=None, lost_t_ns=0, xywh_px=np.array([300.0, -410, 20, 20]),
                    velocity_px_s=np.array([0.0, -50]))  # left through the top
    for _ in range(5):
        lt.carry(h, 0.04, (640, 480))
    assert not lt.beyond_horizon
    assert np.all(lt.xywh_px[2:] < 25), lt.xywh_px  # the ground's stretch at the image's edge
    assert not lt.reachable(np.array([300, 240, 20, 20.0]), cfg)  # a car in the image is not it
    for _ in range(3):  # its centre crosses the line sent to infinity: mapped onto the far side
        lt.carry(h, 0.04, (640, 480))
    assert lt.beyond_horizon
    assert not lt.reachable(lt.xywh_px.copy(), cfg)  # not even where it was carried to
    assert not any(lt.reachable(np.array([x, y, 20, 20.0]), cfg) for x in (0, 300, 620) for y in (0, 240, 460))


def _tilting_up(t_s: float) -> CameraPose:
    """60 m above the origin looking north, the gimbal 50 deg down until 3 s, then tilting up
    to 35 deg down over 4 s (following a convoy that drove away)."""
    tilt_deg = -50.0 + 15.0 * min(max(t_s - 3.0, 0.0), 4.0) / 4.0
    return CameraPose.from_attitude(0.0, 0.0, 0.0, np.array([0.0, 0.0, -60.0]),
                                    rotation_body_from_camera(0.0, np.radians(tilt_deg), 0.0))


@pytest.mark.parametrize("on_the_ground", [True, False])
def test_a_car_lost_through_the_top_is_dead_reckoned_on_the_ground_to_where_it_comes_back(on_the_ground: bool) -> None:
    # A car drives north at 13 m/s out through the top of an oblique view; the camera then
    # tilts up and the car comes back in. In an oblique view a car's image speed changes with
    # its distance, so carried on at its image velocity at loss it is looked for 2.4 box
    # lengths from where it is (past claim_near_boxes). On the ground it is where it is.
    k = intrinsic_matrix(640, 480, 60.0)
    dt_s = 0.04
    car_ne_m = lambda t_s: np.array([90.0 + 13.0 * t_s, -3.0])
    seen = lambda t_s: apply_homography(plane_to_image_homography(k, _tilting_up(t_s)), car_ne_m(t_s)[None])[0]
    t_s = 0.0
    while seen(t_s)[1] > 4.0:  # its centre reaches the top edge: lost there, 2.16 s in
        t_s += dt_s
    t_lost_s = t_s
    c = seen(t_s)
    lt = LostTarget(model=None, lost_t_ns=0, xywh_px=np.array([c[0] - 5, c[1] - 3, 10, 6]),
                    velocity_px_s=(seen(t_s + dt_s) - c) / dt_s)
    if on_the_ground:
        lt.put_on_ground(image_to_plane_homography(k, _tilting_up(t_s)), (640, 480))
        np.testing.assert_allclose(lt.ground_ne_m, car_ne_m(t_s), atol=0.05)
        np.testing.assert_allclose(lt.ground_velocity_ne_m_s, [13.0, 0.0], atol=0.3)
    for _ in range(100):  # 4 s unseen
        h = plane_homography_between(k, _tilting_up(t_s), _tilting_up(t_s + dt_s))
        t_s += dt_s
        lt.carry(h, dt_s, (640, 480), plane_to_image_homography(k, _tilting_up(t_s)))
    assert seen(t_s)[1] > 40  # back in view
    predicted = lt.xywh_px[:2] + lt.xywh_px[2:] / 2 + lt.moved_px
    off_boxes = np.linalg.norm(predicted - seen(t_s)) / 10.0
    if on_the_ground:
        assert off_boxes < 0.2, (predicted, seen(t_s))
    else:  # no ground position: the image-space velocity, as without telemetry
        assert off_boxes > ReacquireConfig().claim_near_boxes, (predicted, seen(t_s))
    assert t_s - t_lost_s == pytest.approx(4.0)


def test_a_track_living_on_searches_between_rare_detections_is_dropped_not_lost() -> None:
    cfg = TrackerConfig(confirm_hits=1, window_frames=1, min_detected_share=0.2, share_window_frames=20,
                        max_undetected_s=10.0)
    trk = Tracker(cfg, ids=itertools.count(1))
    box = (100, 100, 20, 10)
    trk.update(_dets(box), np.eye(3), 0.04, (640, 480))
    gone_at = None
    for k in range(1, 60):  # detected every 10th frame, the search finds it in between
        dets = _dets(box) if k % 10 == 0 else _dets()
        trk.update(dets, np.eye(3), 0.04, (640, 480), search=lambda t: np.array(box, float))
        if not trk.tracks:
            gone_at = k
            break
    assert gone_at == 20, gone_at  # the first full 20-frame window holds 2 detections (k = 10, 20): 0.1 < 0.2
    assert [t.id for t in trk.dropped] == [1] and trk.removed == ()
    # Detected every other frame it stays.
    trk2 = Tracker(cfg, ids=itertools.count(1))
    for k in range(60):
        trk2.update(_dets(box) if k % 2 == 0 else _dets(), np.eye(3), 0.04, (640, 480), search=lambda t: np.array(box, float))
    assert [t.id for t in trk2.tracks] == [1]


@pytest.mark.parametrize("established_share", [None, 0.5])
def test_a_vehicle_detected_most_of_its_life_is_not_judged_by_the_share_rule_and_is_lost(established_share) -> None:
    """A car detected for 40 frames that then stops (or goes behind the near lane's cars): the
    search follows it. Without ``established_share`` the share rule ends it as it ends a
    phantom, when its last 20 frames hold fewer than 4 detections, and drops it. With it, its
    lifetime record (40 detections in 57 frames) exempts it: it lives on searches until
    ``max_undetected_s`` ends it, and is lost (its model kept for a claim). A phantom detected
    every 10th frame is still ended by the share rule and dropped."""
    cfg = TrackerConfig(confirm_hits=1, window_frames=1, min_detected_share=0.2, share_window_frames=20,
                        max_undetected_s=1.0, established_share=established_share)
    box = (100, 100, 20, 10)
    search = lambda t: np.array(box, float)  # noqa: E731
    trk = Tracker(cfg, ids=itertools.count(1))
    for k in range(100):
        trk.update(_dets(box) if k < 40 else _dets(), np.eye(3), 0.04, (640, 480), search=search)
        if not trk.tracks:
            break
    ended = (k, [t.id for t in trk.removed], [t.id for t in trk.dropped])
    # 56: the window k = 37..56 holds 3 detections (37, 38, 39), 0.15 < 0.2; 65: 26 frames
    # (1.04 s) since the last detection at k = 39.
    assert ended == ((56, [], [1]) if established_share is None else (65, [1], []))
    phantom = Tracker(cfg, ids=itertools.count(1))
    for k in range(100):
        phantom.update(_dets(box) if k % 10 == 0 else _dets(), np.eye(3), 0.04, (640, 480), search=search)
        if not phantom.tracks:
            break
    assert k == 20 and [t.id for t in phantom.dropped] == [1] and phantom.removed == ()


def _rarely_detected_lifetime(cfg: TrackerConfig, claim_answers: list, every: int = 10,
                              first: int = 1) -> tuple[int, list[int]]:
    """Frames a track lives when detected in its ``first`` frames, then every ``every``-th
    frame and searched in between; ``claim_answers`` are what the lost targets answer to
    each claim (None: no lost target). Returns the frame it went and the IDs dropped then."""
    answers = iter(claim_answers)
    trk = Tracker(cfg, ids=itertools.count(1))
    box = (100, 100, 20, 10)
    search = lambda t: np.array(box, float)  # noqa: E731
    claim = lambda d, flow, taken: next(answers, None)  # noqa: E731
    for k in range(100):
        dets = _dets(box) if k < first or k % every == 0 else _dets()
        trk.update(dets, np.eye(3), 0.04, (640, 480), search=search, claim=claim)
        if not trk.tracks:
            return k, [t.id for t in trk.dropped]
    return 100, [t.id for t in trk.tracks]


def test_a_young_track_is_judged_early_but_a_restored_one_waits_for_the_whole_window() -> None:
    cfg = TrackerConfig(confirm_hits=1, window_frames=1, min_detected_share=0.2, share_window_frames=40,
                        share_min_frames=10, max_undetected_s=10.0)
    # A new track: judged once it has 10 frames after its birth (1 detection in 10: 0.1 < 0.2).
    assert _rarely_detected_lifetime(cfg, []) == (10, [1])
    # Detected every 3rd frame it stays (a third of any window).
    assert _rarely_detected_lifetime(cfg, [], every=3) == (100, [1])
    # A lost target's ID claimed at birth: judged only over the full 40-frame window (4 in 40).
    assert _rarely_detected_lifetime(cfg, [7]) == (40, [7])
    # ... and one claimed while still tentative (its first detection was not recognised).
    tentative = dataclasses.replace(cfg, confirm_hits=3, window_frames=3)
    assert _rarely_detected_lifetime(tentative, [None, 7], first=2) == (40, [7])
    # Not claimed, it is judged early: detected in frames 1, 2 and 10 after its birth, 3 in 16 < 0.2.
    assert _rarely_detected_lifetime(tentative, [None, None], first=3) == (16, [1])


def test_a_scan_restoration_no_detection_confirms_goes_back_to_the_lost_after_its_probation() -> None:
    cfg = TrackerConfig(restore_probation_s=0.4, max_undetected_s=3.0)
    box = np.array([200, 200, 20, 10.0])
    search = lambda t: box  # noqa: E731  (the cascade keeps "finding" it: a chance match)
    trk = Tracker(cfg, ids=itertools.count(1))
    trk.restore(5, box)
    alive = 0
    while trk.tracks:
        trk.update(_dets(), np.eye(3), 0.04, (640, 480), search=search)
        alive += 1
    assert alive == 11  # 0.44 s of searches alone > 0.4 s
    assert [t.id for t in trk.removed] == [5] and trk.dropped == ()  # lost, not dropped
    # One detection ends the probation: the restoration was right, the searches carry it on.
    trk = Tracker(cfg, ids=itertools.count(1))
    trk.restore(5, box)
    trk.update(_dets(tuple(box)), np.eye(3), 0.04, (640, 480), search=search)
    for _ in range(20):
        trk.update(_dets(), np.eye(3), 0.04, (640, 480), search=search)
    assert [t.id for t in trk.tracks] == [5]
    # A claim (a detection matched to a lost target) is no probation: it starts detected.
    trk = Tracker(cfg, ids=itertools.count(1))
    trk.update(_dets(tuple(box)), np.eye(3), 0.04, (640, 480), claim=lambda d, flow, taken: 7)
    for _ in range(20):
        trk.update(_dets(), np.eye(3), 0.04, (640, 480), search=search)
    assert [t.id for t in trk.tracks] == [7]


def test_a_scan_restoration_is_published_only_once_a_detection_measures_it() -> None:
    """The full-frame scan offers chance look-alikes on static texture: its restoration is a
    candidate, in the tracker but not shown, until a motion detection confirms it."""
    box = np.array([200, 200, 20, 10.0])
    trk = Tracker(TrackerConfig(restore_probation_s=1.0), ids=itertools.count(1))
    trk.restore(5, box)
    for _ in range(3):
        trk.update(_dets(), np.eye(3), 0.04, (640, 480), search=lambda t: box)
        (five,) = trk.tracks
        assert five.id == 5 and five.state is TrackState.CONFIRMED and five.probation
        assert published(trk.tracks) == []
    trk.update(_dets(tuple(box)), np.eye(3), 0.04, (640, 480), search=lambda t: box)
    assert [(t.id, t.probation) for t in published(trk.tracks)] == [(5, False)]


def test_a_scan_restoration_is_confirmed_on_its_car_not_by_a_neighbour_near_it() -> None:
    """Out-of-view, seed 0, frame 265: the scan restored car 2 as two look-alikes came back
    side by side, and the first detection was car 1's, 1.5 box lengths off. Within the near
    gate, a confirmed track takes such a detection; the restoration must not (it would take
    car 2's ID onto car 1): the detection is car 1's to claim, or a new track."""
    restored, neighbour = np.array([200.0, 200, 30, 16]), (155.0, 200, 30, 16)
    asked: list[tuple[float, ...]] = []

    def claim(d, flow, taken):
        asked.append(tuple(d))
        return 1

    trk = Tracker(TrackerConfig(), ids=itertools.count(10))
    trk.restore(2, restored)
    trk.update(_dets(neighbour), np.eye(3), 0.04, (640, 480), search=lambda t: restored, claim=claim)
    tracks = {t.id: t for t in trk.tracks}
    assert asked == [neighbour] and sorted(tracks) == [1, 2]
    assert tracks[2].probation and tracks[2].xywh_px == pytest.approx(tuple(restored))
    assert tracks[1].xywh_px == pytest.approx(neighbour)
    # A confirmed track (not on probation) takes the same near detection as its own.
    trk = Tracker(TrackerConfig(confirm_hits=1, window_frames=1), ids=itertools.count(1))
    trk.update(_dets(tuple(restored)), np.eye(3), 0.04, (640, 480))
    (t,) = trk.update(_dets(neighbour), np.eye(3), 0.04, (640, 480))
    assert t.id == 1 and t.action.name == "NEAR"


def test_a_detection_takes_over_the_id_of_a_scans_unconfirmed_restoration() -> None:
    """The scan restored ID 5 on a chance match (out-of-view, seed 0: on empty ground at the
    top while the car came back at the bottom). The car's detection may claim 5 all the same:
    the phantom ends, the car has the ID, and no ID is ever live twice."""
    phantom, car = np.array([200.0, 20, 50, 24]), (100.0, 400, 34, 20)
    asked: list[frozenset[int]] = []

    def claim(d, flow, taken):
        asked.append(taken)
        return None if 5 in taken else 5

    trk = Tracker(TrackerConfig(), ids=itertools.count(1))
    trk.update(_dets((400.0, 300, 30, 18)), np.eye(3), 0.04, (640, 480))  # track 1, a live car
    trk.restore(5, phantom)
    trk.update(_dets((403.0, 300, 30, 18), car), np.eye(3), 0.04, (640, 480), search=lambda t: t.xywh_px, claim=claim)
    assert asked[-1] == frozenset({1})  # the live car's ID is taken, the probation's is not
    ids = [t.id for t in trk.tracks]
    assert sorted(ids) == [1, 5] and len(set(ids)) == len(ids)
    (five,) = [t for t in trk.tracks if t.id == 5]
    assert five.xywh_px == pytest.approx(car, abs=1.0) and five.state is TrackState.CONFIRMED
    assert trk.removed == () and trk.dropped == ()  # the phantom simply ends: its ID goes on
    # Once a detection has measured the restoration, its ID is taken like any other.
    trk = Tracker(TrackerConfig(), ids=itertools.count(1))
    trk.restore(5, phantom)
    trk.update(_dets(tuple(phantom)), np.eye(3), 0.04, (640, 480))
    trk.update(_dets(tuple(phantom), car), np.eye(3), 0.04, (640, 480), claim=claim)
    assert asked[-1] == frozenset({5}) and sorted(t.id for t in trk.tracks) == [1, 5]  # the car: a new ID
