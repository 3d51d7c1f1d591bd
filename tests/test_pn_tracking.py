"""The full system (P-N learning on) end to end on simulated clips, against the simulator's
ground truth: a target that leaves the view comes back under its old ID, and two look-alike
cars that cross keep theirs (paper §5, issue "P-N learning")."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sitl import scenarios
from sitl.flight import FlightScript, Mount
from sitl.render import Simulator
from sitl.scenarios import Scenario
from sitl.telemetry import telemetry_at_frames
from sitl.vehicles import SpeedProfile, VehicleSpec
from sitl.world import Road, WorldSpec
from tracking.evaluation import recapture_events
from tracking.geometry import iou_matrix
from tracking.motion import HomographyPrior
from tracking.learning.config import LearningConfig, ReacquireConfig
from tracking.pipeline import Pipeline, PipelineConfig
from tracking.prior import homography_prior
from tracking.tracker import published
from tracking.types import Frame


def _fly_each(sc: Scenario, configs: tuple[PipelineConfig, ...]) -> tuple[list[np.ndarray], np.ndarray]:
    """Published track rows of one pipeline per config on the same rendered frames, and the
    ground-truth rows (with visibility), of a whole clip."""
    sim, tel = Simulator(sc), telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    pipes = [Pipeline(c) for c in configs]
    rows: list[list[list[float]]] = [[] for _ in configs]
    gt = []
    for k in range(sc.n_frames):
        f = sim.render(k)
        prior = HomographyPrior(homography_prior(sim.k, r_bc, tel[k - 1], tel[k]), confident=True) if k else None
        for pipe, out in zip(pipes, rows):
            res = pipe.step(Frame(k, f.t_ns, f.image_bgr), prior)
            out += [[k, t.id, *t.xywh_px] for t in published(res.tracks)]
        t = f.truth
        gt += [[k, v, *b, vis] for v, b, vis, iv in zip(t.ids, t.xywh_px, t.visibility, t.in_view) if iv and vis > 0]
    return [np.array(r, float).reshape(-1, 6) for r in rows], np.array(gt, float).reshape(-1, 7)


def _fly(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Published track rows and ground-truth rows (with visibility) of a whole clip."""
    (rows,), gt = _fly_each(sc, (PipelineConfig(),))
    return rows, gt


def _ids_on(vid: int, rows: np.ndarray, gt: np.ndarray, frames: range | None = None) -> tuple[list[int], int]:
    """The published ID covering vehicle ``vid`` (best IoU, >= 0.3) in each frame it is seen
    (within ``frames``), and the number of frames it is in the ground truth there."""
    ids, n_seen = [], 0
    for k in np.unique(gt[gt[:, 1] == vid, 0]).astype(int):
        if frames is not None and k not in frames:
            continue
        n_seen += 1
        g = gt[(gt[:, 0] == k) & (gt[:, 1] == vid)][0]
        r = rows[rows[:, 0] == k]
        if len(r):
            iou = iou_matrix(g[None, 2:6], r[:, 2:6])[0]
            if iou.max() >= 0.3:
                ids.append(int(r[int(np.argmax(iou)), 1]))
    return ids, n_seen


def test_a_target_that_leaves_the_view_is_recaptured_with_its_old_id() -> None:
    """out-of-view to frame 285: the camera yaws away from the convoy at 6 s and back; the
    lead car (vehicle 1) is fully visible again from frame ~261."""
    rows, gt = _fly(scenarios.build("out-of-view", seed=0, n_frames=285))
    events = [e for e in recapture_events(gt, rows) if e.vehicle_id == 1]
    assert len(events) == 1, events  # the premise: it left once and came back within the clip
    (e,) = events
    assert e.old_id is not None, "the car must have been tracked before it left"
    assert e.frames is not None and e.frames <= 15, f"not re-captured under ID {e.old_id} within 15 frames: {e}"


def _crossing() -> Scenario:
    """Two identical grey cars in opposite lanes pass each other under a hovering nadir camera."""
    road = ((0.0, -150.0), (0.0, 150.0))
    grey = (128, 128, 130)
    cars = (
        VehicleSpec(1, road, SpeedProfile.constant(7.0), start_m=150 - 32, colour_bgr=grey),
        VehicleSpec(2, tuple(reversed(road)), SpeedProfile.constant(7.0), start_m=150 - 32, colour_bgr=grey),
    )
    flight = FlightScript(waypoints=((0.0, 0.0, 0.0),), alt_knots=((0.0, 80.0),), yaw_mode="fixed", yaw_deg=0.0,
                          wobble_deg=0.5, mount=Mount(pitch_deg=-90.0))
    world = WorldSpec(n_min_m=-120, n_max_m=120, e_min_m=-160, e_max_m=160, roads=(Road(road),), n_buildings=6,
                      n_tree_clusters=4)
    return Scenario("crossing", 3, 150, 25.0, world, cars, flight)


def test_two_look_alike_cars_crossing_keep_their_ids() -> None:
    rows, gt = _fly(_crossing())
    for vid in (1, 2):
        ids, n_seen = _ids_on(vid, rows, gt)
        assert len(ids) >= 0.8 * n_seen, f"vehicle {vid} covered in only {len(ids)}/{n_seen} frames"
        assert len(set(ids)) == 1, f"vehicle {vid} changed ID while crossing: {sorted(set(ids))}"


def test_three_look_alike_cars_in_a_queue_keep_their_ids_through_stale_merged_blobs() -> None:
    """occlusion (seed 0), frames 60-148: three identical grey cars (vehicles 1, 2 and 4)
    creep through a junction, 2 and 4 a car's length apart diagonally; now and then the
    persistency rule carries over a blob that had merged 2 and 4 while each is also detected
    on its own. With ``AssociationConfig.merge_takes_own`` each track takes its car's own
    detection and every car keeps one ID; without it, car 4's own detection is born as a second
    track beside its coasting one, which is dropped as the duplicate (an ID switch at frame 81).
    That premise holds where the carried blob stays behind with the ground
    (``DetectConfig.carry_flow`` off); carried on by its flow, it keeps up with the pair and no
    longer costs car 4 its ID either way: the defaults keep all three. (The premise also needs
    the duplicate rule that keeps the detected track, ``TrackerConfig.duplicate_keeps_whole``
    off: with the larger kept, car 4 keeps its ID with Merge first too.)"""
    own = PipelineConfig()
    static = replace(own, detect=replace(own.detect, carry_flow=False))
    merge_first = replace(static, tracker=replace(own.tracker, duplicate_keeps_whole=False, association=replace(
        own.tracker.association, merge_takes_own=False)))
    (rows, rows_static, rows_before), gt = _fly_each(scenarios.build("occlusion", seed=0, n_frames=149),
                                                      (own, static, merge_first))
    span = range(60, 149)
    for r in (rows, rows_static):
        for vid in (1, 2, 4):
            ids, n_seen = _ids_on(vid, r, gt, span)
            assert len(ids) >= 0.8 * n_seen, f"vehicle {vid} covered in only {len(ids)}/{n_seen} frames"
            assert len(set(ids)) == 1, f"vehicle {vid} changed ID: {ids}"
    assert len(set(_ids_on(4, rows_before, gt, span)[0])) > 1  # the premise: Merge first loses car 4's ID


def test_track_then_learn_is_step_and_a_scan_recapture_shows_next_frame() -> None:
    """The real-time path (report ``track``'s result, ``learn`` afterwards, or let the next
    ``track`` do it) gives the very tracks ``step`` gives; a target the full-frame scan finds
    is tracked from the next frame on (out-of-view: the scan restores ID 2 at about frame 251).
    Claims by new detections and the scan's own similarity bar are off, so that the scan is
    what restores it (whether rightly is not this test's concern)."""
    sc = scenarios.build("out-of-view", seed=0, n_frames=260)
    sim, tel = Simulator(sc), telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    cfg = PipelineConfig(learning=LearningConfig(reacquire=ReacquireConfig(claim_candidates=0, scan_min_similarity=0.0)))
    whole, split = Pipeline(cfg), Pipeline(cfg)
    scan_found: list[tuple[int, int]] = []
    ids_at: list[set[int]] = []
    for k in range(sc.n_frames):
        f = sim.render(k)
        prior = HomographyPrior(homography_prior(sim.k, r_bc, tel[k - 1], tel[k]), confident=True) if k else None
        frame = Frame(k, f.t_ns, f.image_bgr)
        a = whole.step(frame, prior)
        b = split.track(frame, prior)
        assert b.lessons == {} and b.timings_ms["learn"] == 0.0
        tracked = [(t.id, t.state, t.xywh_px) for t in b.tracks]
        assert tracked == [(t.id, t.state, t.xywh_px) for t in a.tracks], f"frame {k}"
        ids_at.append({t.id for t in b.tracks})
        if k % 3:  # every third frame the next track() learns what is owed
            learnt = split.learn(b)
            assert split.learn(learnt) is learnt  # nothing owed twice
            assert learnt.tracks is b.tracks and set(learnt.lessons) == set(a.lessons) and learnt.recaptured == a.recaptured
            scan_found += [(k, tid) for tid in learnt.recaptured if tid not in b.recaptured]
        elif a.recaptured != b.recaptured:
            scan_found += [(k, tid) for tid in a.recaptured if tid not in b.recaptured]
    assert scan_found, "the scan re-captured nothing: the premise of the test"
    for k, tid in scan_found:
        assert tid not in ids_at[k] and (k + 1 >= len(ids_at) or tid in ids_at[k + 1]), (k, tid)


def test_a_convoy_car_merged_with_the_one_ahead_does_not_take_the_id_of_the_car_behind() -> None:
    """pan-convoy (seed 1) to frame 191: cars 7 and 8, look-alikes two car lengths apart in a
    convoy driving left. At frame 178 car 7's blob merges with the one of the car ahead; its track, left
    in the Merge, took the nearest new detection within the near gate: car 8's, behind it, and
    the two swapped IDs by frame 187. With ``AssociationConfig.merge_near_ahead`` (a detection
    clear of the blob only ahead of the track) both keep their IDs; the premise is checked
    without it and without ``TrackerConfig.merge_near_on_course`` (which refuses car 8's
    detection too: it lies off car 7's course)."""
    own = PipelineConfig()
    any_near = replace(own, tracker=replace(own.tracker, merge_near_on_course=False, association=replace(
        own.tracker.association, merge_near_ahead=False)))
    (rows, rows_before), gt = _fly_each(scenarios.build("pan-convoy", seed=1, n_frames=192), (own, any_near))
    span = range(150, 192)
    for vid in (7, 8):
        ids, n_seen = _ids_on(vid, rows, gt, span)
        # Car 8 enters the view at the right border within the span (14 of 21 frames covered),
        # car 7's box lags it while coasting in the merged blob (23 of 29).
        assert len(ids) >= 0.6 * n_seen, f"vehicle {vid} covered in only {len(ids)}/{n_seen} frames"
        assert len(set(ids)) == 1, f"vehicle {vid} changed ID: {ids}"
        assert _ids_on(vid, rows, gt, range(187, 192))[0], f"vehicle {vid} not tracked after the merge"
    before = [set(_ids_on(vid, rows_before, gt, span)[0]) for vid in (7, 8)]
    assert any(len(s) > 1 for s in before), before  # the premise: any near detection swaps them
