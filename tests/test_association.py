"""Overlap-rate flags (Algorithm 1) and their resolution into track actions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking.association import DetStatus, Flag, TrackAction, associate, overlap_flags
from tracking.geometry import overlap_ratios
from tracking.track_config import AssociationConfig

CFG = AssociationConfig()


def run(dets: list, trks: list, cfg: AssociationConfig = CFG):
    return associate(np.array(dets, float).reshape(-1, 4), np.array(trks, float).reshape(-1, 4), cfg)


def test_object_corrects_the_track() -> None:
    a = run([(12, 10, 20, 20)], [(10, 10, 20, 20)])  # R_D = R_T = 18/20 = 0.9
    assert a.flags.tolist() == [[Flag.OBJECT]]
    assert a.track_action.tolist() == [TrackAction.CORRECT] and a.track_det.tolist() == [0]
    assert a.det_status.tolist() == [DetStatus.USED] and a.new_dets.size == 0


def test_split_keeps_the_largest_fragment_and_suppresses_the_rest() -> None:
    # Track 40x20; fragments 18x20 (R_T 0.45) and 14x20 (R_T 0.35), both fully inside (R_D 1).
    a = run([(22, 0, 14, 20), (0, 0, 18, 20)], [(0, 0, 40, 20)])
    assert a.flags.tolist() == [[Flag.SPLIT, Flag.SPLIT]]
    assert a.track_action.tolist() == [TrackAction.SPLIT] and a.track_det.tolist() == [1]
    assert a.det_status.tolist() == [DetStatus.SUPPRESSED, DetStatus.USED]
    assert a.new_dets.size == 0 and a.suppressed_dets.tolist() == [0]


def test_merge_of_two_tracks_corrects_neither() -> None:
    # One blob over two cars: each track lies inside (R_T 1), the blob is 840 px^2 (R_D 0.48).
    a = run([(0, 0, 42, 20)], [(0, 0, 20, 20), (22, 0, 20, 20)])
    assert a.flags.tolist() == [[Flag.MERGE], [Flag.MERGE]]
    assert a.track_action.tolist() == [TrackAction.MERGE, TrackAction.MERGE]
    assert a.track_det.tolist() == [0, 0]
    assert a.det_status.tolist() == [DetStatus.SUPPRESSED] and a.new_dets.size == 0


def test_unrelated_detection_is_a_new_candidate_and_the_track_coasts() -> None:
    a = run([(200, 200, 20, 20)], [(0, 0, 20, 20)])
    assert a.flags.tolist() == [[Flag.NA]]
    assert a.track_action.tolist() == [TrackAction.COAST] and a.track_det.tolist() == [-1]
    assert a.new_dets.tolist() == [0]


def test_object_conflict_goes_to_the_highest_iou() -> None:
    # IoU with track 0 = 380/420, with track 1 = 360/440: both Object, track 0 wins.
    a = run([(1, 0, 20, 20)], [(3, 0, 20, 20), (0, 0, 20, 20)])
    assert (a.flags == Flag.OBJECT).all()
    assert a.track_action.tolist() == [TrackAction.COAST, TrackAction.CORRECT]
    assert a.track_det.tolist() == [-1, 0]


def test_object_loser_is_suppressed_not_born() -> None:
    # Two near-identical blobs on one track: the better one corrects, the other is a duplicate.
    a = run([(0, 0, 20, 20), (1, 0, 20, 20)], [(0, 0, 20, 20)])
    assert a.track_det.tolist() == [0]
    assert a.det_status.tolist() == [DetStatus.USED, DetStatus.SUPPRESSED]


def test_lone_split_or_merge_is_a_resize_unless_disabled() -> None:
    shrunk, grown = [(3, 3, 14, 14)], [(-5, -5, 30, 30)]  # areas 0.49 and 2.25 x the track's
    for det, flag in ((shrunk, Flag.SPLIT), (grown, Flag.MERGE)):
        a = run(det, [(0, 0, 20, 20)])
        assert a.flags.tolist() == [[flag]]
        assert a.track_action.tolist() == [TrackAction.RESIZE] and a.det_status.tolist() == [DetStatus.USED]
        paper = run(det, [(0, 0, 20, 20)], AssociationConfig(lone_as_resize=False))
        assert paper.track_action.tolist() == [TrackAction(int(flag) + 1)]  # SPLIT or MERGE action
        assert paper.new_dets.size == 0


def test_a_blob_much_larger_than_the_track_is_a_merge_not_a_resize() -> None:
    two_cars = [(-2, -2, 60, 24)]  # the track's car and its neighbour in one blob: 3.6 x the area
    a = run(two_cars, [(0, 0, 20, 20)])
    assert a.flags.tolist() == [[Flag.MERGE]] and a.track_action.tolist() == [TrackAction.MERGE]
    b = run(two_cars, [(0, 0, 20, 20)], AssociationConfig(resize_max_area_ratio=float("inf")))
    assert b.track_action.tolist() == [TrackAction.RESIZE]


def test_a_lone_blob_inside_an_oversized_track_shrinks_it_within_the_split_bound() -> None:
    # The track is left 4x its car's area by an earlier merge; its car alone is the only blob.
    car, track = [(10, 5, 20, 10)], [(0, 0, 40, 20)]
    a = run(car, track)
    assert a.flags.tolist() == [[Flag.SPLIT]] and a.track_action.tolist() == [TrackAction.RESIZE]
    assert a.det_status.tolist() == [DetStatus.USED]
    # Beyond the split bound it stays a Split (centroid only), as with the Merge bound.
    b = run(car, track, AssociationConfig(split_resize_max_area_ratio=3.0))
    assert b.track_action.tolist() == [TrackAction.SPLIT]
    # The Merge bound does not apply to a Split, nor the other way round.
    c = run(car, track, AssociationConfig(resize_max_area_ratio=1.0))
    assert c.track_action.tolist() == [TrackAction.RESIZE]


def test_a_known_larger_area_judges_the_resize_bound_in_place_of_the_box() -> None:
    # out-of-view seed 2, frame 546: a restored car's 8x18 box (a fragment it was claimed
    # from) inside its own whole blob, 26x27: 4.9 x the box (it had 683 px² when lost). Here
    # the known area is an 11x28 car's: the blob is 2.3 x that, within the bound.
    blob, fragment = [(466, 382, 26, 27)], [(469, 391, 8, 18)]
    a = run(blob, fragment)
    assert a.flags.tolist() == [[Flag.MERGE]] and a.track_action.tolist() == [TrackAction.MERGE]
    b = associate(np.array(blob, float), np.array(fragment, float), CFG, known_area_px2=np.array([11 * 28.0]))
    assert b.track_action.tolist() == [TrackAction.RESIZE] and b.track_det.tolist() == [0]
    # A known area smaller than the box changes nothing; nor does one the blob still outgrows.
    for known in (50.0, 100.0):
        c = associate(np.array(blob, float), np.array(fragment, float), CFG, known_area_px2=np.array([known]))
        assert c.track_action.tolist() == [TrackAction.MERGE], known


def test_weak_overlap_is_na_and_optionally_blocks_birth() -> None:
    det, trk = [(10, 0, 20, 20)], [(0, 0, 20, 20)]  # R_D = R_T = 0.5
    a = run(det, trk, AssociationConfig(near_gate=0.0))  # Algorithm 1 alone
    assert a.flags.tolist() == [[Flag.WEAK]]
    assert a.track_action.tolist() == [TrackAction.COAST] and a.new_dets.tolist() == [0]
    b = run(det, trk, AssociationConfig(weak_blocks_birth=True, near_gate=0.0))
    assert b.new_dets.size == 0 and b.suppressed_dets.tolist() == [0]


def test_near_gate_lets_a_drifted_track_take_the_closest_new_detection() -> None:
    trk = [(0, 0, 20, 20)]
    dets_ = [(10, 0, 20, 20), (60, 0, 20, 20)]  # centres 10 px (0.5 sizes) and 60 px (3 sizes) away
    a = run(dets_, trk)  # default near_gate = 2 track sizes
    assert a.track_action.tolist() == [TrackAction.NEAR] and a.track_det.tolist() == [0]
    assert a.new_dets.tolist() == [1]  # the far one is still a newcomer
    far = run([(60, 0, 20, 20)], trk)
    assert far.track_action.tolist() == [TrackAction.COAST] and far.new_dets.tolist() == [0]


def test_threshold_equality_counts_as_high() -> None:
    r = np.array([[0.7, 0.7, 0.69]])
    assert overlap_flags(r, np.array([[0.7, 0.69, 0.7]]), 0.7).tolist() == [[Flag.OBJECT, Flag.SPLIT, Flag.MERGE]]


@pytest.mark.parametrize("n_d, n_t", [(0, 0), (0, 3), (2, 0)])
def test_empty_sides(n_d: int, n_t: int) -> None:
    a = run([(0, 0, 10, 10)] * n_d, [(0, 0, 10, 10)] * n_t)
    assert a.flags.shape == (n_t, n_d)
    assert a.track_action.tolist() == [TrackAction.COAST] * n_t
    assert a.new_dets.tolist() == list(range(n_d if n_t == 0 else 0))


box = st.tuples(st.floats(-50, 150), st.floats(-50, 150), st.floats(0, 80), st.floats(0, 80))


@settings(max_examples=200, deadline=None)
@given(st.lists(box, max_size=6), st.lists(box, max_size=6), st.floats(0.05, 0.95))
def test_resolution_invariants(dets: list, trks: list, th: float) -> None:
    d, t = np.array(dets, float).reshape(-1, 4), np.array(trks, float).reshape(-1, 4)
    r_d, r_t = overlap_ratios(d, t)
    assert ((0 <= r_d) & (r_d <= 1) & (0 <= r_t) & (r_t <= 1)).all()
    a = associate(d, t, AssociationConfig(overlap_th=th, near_gate=0.0))  # Algorithm 1's rules
    assert ((a.flags == Flag.OBJECT) == ((r_d >= th) & (r_t >= th))).all()
    users = a.track_det[np.isin(a.track_action, [TrackAction.CORRECT, TrackAction.RESIZE, TrackAction.SPLIT])]
    assert len(set(users.tolist())) == len(users)  # a detection serves at most one track
    assert sorted(users.tolist()) == np.flatnonzero(a.det_status == DetStatus.USED).tolist()
    assert ((a.track_det >= 0) == (a.track_action != TrackAction.COAST)).all()
    claimed = np.isin(a.flags, [Flag.OBJECT, Flag.SPLIT, Flag.MERGE]).any(axis=0)
    assert not claimed[a.new_dets].any()  # nothing is born inside or around a track
    corrected = a.track_action == TrackAction.CORRECT
    assert (a.flags[corrected, a.track_det[corrected]] == Flag.OBJECT).all()


@pytest.mark.parametrize("takes_own", [True, False])
def test_a_track_inside_a_merged_blob_takes_its_cars_own_detection(takes_own: bool) -> None:
    """Two cars inside one blob (carried over by the persistency rule from a frame where they
    were merged), and car 0 also detected on its own, a little off its prediction (R_D 0.49:
    Weak, centres 0.34 track sizes apart). With ``merge_takes_own`` track 0 takes it (Near) and
    track 1 stays in the Merge; without, track 0 coasts and its car is a new candidate."""
    trks = [(0, 0, 40, 20), (40, 10, 40, 20)]
    dets_ = [(0, 0, 80, 30), (12, 6, 40, 20)]
    a = run(dets_, trks, AssociationConfig(merge_takes_own=takes_own))
    assert a.flags[:, 0].tolist() == [Flag.MERGE, Flag.MERGE]
    if takes_own:
        assert a.track_action.tolist() == [TrackAction.NEAR, TrackAction.MERGE] and a.track_det.tolist() == [1, 0]
        assert a.new_dets.size == 0
    else:
        assert a.track_action.tolist() == [TrackAction.MERGE, TrackAction.MERGE] and a.new_dets.tolist() == [1]
    # Its own fragment inside its box (R_D 0.9, R_T 0.63: a Split) is the track's best fragment,
    # not suppressed as a part of a track that stays in the Merge.
    b = run([(0, 0, 80, 30), (4, 2, 40, 14)], trks, AssociationConfig(merge_takes_own=takes_own))
    assert b.flags[0, 1] == Flag.SPLIT
    if takes_own:
        assert b.track_action.tolist() == [TrackAction.SPLIT, TrackAction.MERGE] and b.track_det.tolist() == [1, 0]
        assert b.det_status.tolist() == [DetStatus.SUPPRESSED, DetStatus.USED]
    else:
        assert b.track_action.tolist() == [TrackAction.MERGE, TrackAction.MERGE]
        assert b.det_status.tolist() == [DetStatus.SUPPRESSED, DetStatus.SUPPRESSED]


@pytest.mark.parametrize("ahead_only", [True, False])
def test_a_track_in_a_convoys_merged_blob_does_not_take_the_car_behind(ahead_only: bool) -> None:
    """pan-convoy seed 1, frame 178 (boxes as traced, cars driving left): car B's blob merged
    with the car ahead (track A, detected on its own too); the car behind B is detected 1.9 of
    B's sizes away, inside the near gate, clear of the blob. With ``merge_near_ahead`` B stays
    in the Merge and the car behind stays new; without, B takes it (the look-alike swap seen
    there). Unknown headings refuse it too: clear of the blob, nothing says it is ahead."""
    trks = [(481, 219, 29, 9), (534, 217, 29, 9)]
    dets_ = [(490, 217, 80, 11), (482, 219, 28, 9), (591, 215, 26, 11)]
    cfg = AssociationConfig(merge_near_ahead=ahead_only)
    left = np.array([[-56.0, 3.0], [-56.0, 2.0]])
    for heading in (left, None):
        a = associate(np.array(dets_, float), np.array(trks, float), cfg, heading=heading)
        assert a.track_action[0] == TrackAction.CORRECT and a.track_det[0] == 1
        assert a.flags[1, 0] == Flag.MERGE
        if ahead_only:
            assert a.track_action[1] == TrackAction.MERGE and a.track_det[1] == 0 and a.new_dets.tolist() == [2]
        else:
            assert a.track_action[1] == TrackAction.NEAR and a.track_det[1] == 2 and a.new_dets.size == 0


@pytest.mark.parametrize("behind_max_boxes", [0.5, None])
def test_a_track_in_a_merged_blob_does_not_take_the_car_behind_at_the_blobs_rear_end(behind_max_boxes) -> None:
    """pan-convoy seed 9, frame 119 (boxes as traced, cars driving left): car 7's track lies in
    a blob of car 7 and car 8 behind it, and car 8 is also detected on its own at the blob's
    rear end, inside the blob, 1.8 track sizes behind the track and inside the near gate.
    Taken, car 7's track would jump onto car 8 (the swap seen there). A detection at most half
    a size behind (the car's own, off by the prediction's error) is still taken."""
    trk = np.array([(546, 116, 24, 15)], float)
    heading = np.array([[-57.0, 6.0]])
    cfg = AssociationConfig(merge_near_behind_max_boxes=behind_max_boxes)
    blob_and_car_behind = np.array([(548, 103, 68, 30), (587, 104, 29, 11)], float)
    a = associate(blob_and_car_behind, trk, cfg, heading=heading)
    assert a.flags[0, 0] == Flag.MERGE
    if behind_max_boxes is None:
        assert a.track_action.tolist() == [TrackAction.NEAR] and a.track_det.tolist() == [1]
    else:
        assert a.track_action.tolist() == [TrackAction.MERGE] and a.new_dets.tolist() == [1]
    # The car's own detection off the prediction by 9 px back and 10 px across (0.33 sizes
    # behind), overlapping the track only weakly, inside a blob around both.
    own_dets = np.array([(540, 103, 76, 40), (555, 126, 24, 15)], float)
    own = associate(own_dets, trk, cfg, heading=heading)
    assert own.flags[0, 1] == Flag.WEAK
    assert own.track_action.tolist() == [TrackAction.NEAR] and own.track_det.tolist() == [1]
    strict = associate(own_dets, trk, AssociationConfig(merge_near_behind_max_boxes=0.2), heading=heading)
    assert strict.track_action.tolist() == [TrackAction.MERGE]
    # Unknown heading: nothing is behind, the detection inside the blob is taken.
    unknown = associate(blob_and_car_behind, trk, cfg, heading=np.full((1, 2), np.nan))
    assert unknown.track_action.tolist() == [TrackAction.NEAR]


def test_a_track_in_a_merged_blob_takes_its_car_coming_out_ahead() -> None:
    """occlusion seed 1, frame 229 (boxes as traced): car 1's track, held back inside another
    car's blob while car 1 drove under an occluder, and car 1's front emerging 1.9 track sizes
    ahead, clear of that blob. Heading right, the track takes it; were it heading left, the
    detection would lie behind it and stay new."""
    trks = [(183, 300, 34, 9)]
    dets_ = np.array([(181, 299, 41, 34), (257, 299, 16, 17)], float)
    right = associate(dets_, np.array(trks, float), AssociationConfig(), heading=np.array([[80.0, -20.0]]))
    assert right.track_action.tolist() == [TrackAction.NEAR] and right.track_det.tolist() == [1]
    left = associate(dets_, np.array(trks, float), AssociationConfig(), heading=np.array([[-80.0, 20.0]]))
    assert left.track_action.tolist() == [TrackAction.MERGE] and left.new_dets.tolist() == [1]


def test_a_track_in_a_merged_blob_takes_a_near_detection_only_on_its_cars_course() -> None:
    """The boxes of the test above, heading right: ``near_course`` False for the pair (the
    tracker's: further ahead than the car can have driven) keeps the track in the Merge and
    the detection new. It binds only a track left in a Merge: a free track (no blob around
    it) takes the same detection."""
    trks = np.array([(183, 300, 34, 9)], float)
    dets_ = np.array([(181, 299, 41, 34), (257, 299, 16, 17)], float)
    right = np.array([[80.0, -20.0]])
    off = np.array([[True, False]])
    a = associate(dets_, trks, AssociationConfig(), heading=right, near_course=off)
    assert a.track_action.tolist() == [TrackAction.MERGE] and a.new_dets.tolist() == [1]
    on = associate(dets_, trks, AssociationConfig(), heading=right, near_course=np.ones((1, 2), bool))
    assert on.track_action.tolist() == [TrackAction.NEAR] and on.track_det.tolist() == [1]
    free = associate(dets_[1:], trks, AssociationConfig(), heading=right, near_course=off[:, 1:])
    assert free.track_action.tolist() == [TrackAction.NEAR] and free.track_det.tolist() == [0]


def test_two_cars_merged_with_nothing_of_their_own_both_stay_in_the_merge() -> None:
    a = run([(0, 0, 80, 30), (300, 300, 20, 20)], [(0, 0, 40, 20), (40, 10, 40, 20)])
    assert a.track_action.tolist() == [TrackAction.MERGE, TrackAction.MERGE] and a.new_dets.tolist() == [1]
