"""ModelPool: per-frame work caps (bounded births and lessons, shared fairly among targets),
the full-frame scan's bar for restoring a lost target, and which lost target a detection's
claim goes to."""

from __future__ import annotations

import dataclasses

import numpy as np

from tracking.geometry import iou_matrix
from tracking.learning.config import LearningConfig, ReacquireConfig
from tracking.learning.pool import ModelPool
from tracking.tracker import MISSING, Track, TrackAction, TrackState

from .scenes import box, car, ground, lookalike, paste


def _track(tid: int, xywh_px: np.ndarray) -> Track:
    b = tuple(float(v) for v in xywh_px)
    return Track(tid, TrackState.CONFIRMED, b, (0.0, 0.0), 1.0, 10, 10, 0, 0.0, TrackAction.CORRECT, False, b)


def test_births_and_lessons_per_frame_are_capped_and_every_target_gets_its_turn() -> None:
    rng = np.random.default_rng(0)
    bg = ground(rng)
    cars = [car(rng) for _ in range(3)]
    pool = ModelPool(LearningConfig(max_lessons_per_frame=1, max_births_per_frame=1))
    taught: list[list[int]] = []
    for k in range(8):
        xy = [(40 + 2 * k, 40), (140 + 2 * k, 120), (240 - 2 * k, 180)]
        grey = paste(bg, *zip(cars, xy))
        tracks = tuple(_track(i + 1, box(c, p)) for i, (c, p) in enumerate(zip(cars, xy)))
        born = set(pool.models)
        lessons = pool.update(grey, tracks, (), k * 40_000_000)
        assert len(set(pool.models) - born) <= 1  # one birth per frame, the oldest ID first
        taught.append(sorted(lessons))
        for t in tracks:  # taught or not, each model knows where its target was seen
            if t.id in pool.models and t.id not in set(pool.models) - born:
                assert np.allclose(pool.models[t.id].last_xywh_px, t.measured_xywh_px)
    assert [sorted(pool.models)] == [[1, 2, 3]]
    assert taught[:3] == [[], [1], [1]]  # births of 1, 2, 3 on frames 0-2; only born models learn
    assert all(len(x) == 1 for x in taught[1:])
    # Once all are born, the one taught (or born) longest ago goes next: any 3 consecutive
    # frames teach each target once.
    for k in range(3, len(taught) - 2):
        assert sorted(sum(taught[k:k + 3], [])) == [1, 2, 3], taught


def test_no_cap_teaches_every_object_target_every_frame() -> None:
    rng = np.random.default_rng(1)
    bg = ground(rng)
    cars = [car(rng) for _ in range(3)]
    pool = ModelPool(LearningConfig(max_lessons_per_frame=0, max_births_per_frame=0))
    for k in range(3):
        xy = [(40 + 2 * k, 40), (140 + 2 * k, 120), (240 - 2 * k, 180)]
        tracks = tuple(_track(i + 1, box(c, p)) for i, (c, p) in enumerate(zip(cars, xy)))
        lessons = pool.update(paste(bg, *zip(cars, xy)), tracks, (), k * 40_000_000)
        assert sorted(lessons) == ([] if k == 0 else [1, 2, 3])
    assert sorted(pool.models) == [1, 2, 3]


def test_a_track_without_a_model_that_leaves_the_view_is_born_from_its_last_whole_detection() -> None:
    """A confirmed track whose detections were Resize / Near (never "Object") has no model;
    with ``birth_on_leaving_edge_px`` (on by default) one is born when it is removed at the
    border, so it is kept as lost, not when it ends inside the view, and never from a split
    fragment, a searched box or a tentative track. Nothing is taught from those detections."""
    rng = np.random.default_rng(2)
    bg = ground(rng)
    the_car = car(rng)

    def run(config: LearningConfig, action: TrackAction, state: TrackState = TrackState.CONFIRMED,
            searched: bool = False, leaves: bool = True) -> ModelPool:
        pool = ModelPool(config)
        for k in range(3):
            xy = (60 + 3 * k, 100)
            b = tuple(float(v) for v in box(the_car, xy))
            t = Track(1, state, b, (0.0, 0.0), 1.0, 10, 10, 0, 0.0, action, searched, b)
            assert pool.update(paste(bg, (the_car, xy)), (t,), (), k * 40_000_000) == {}
            assert not pool.models  # no model while it lives
        leaving = dataclasses.replace(t, xywh_px=(bg.shape[1] - 10.0, *t.xywh_px[1:]), action=TrackAction.COAST,
                                      measured_xywh_px=None)
        pool.update(bg, (), (leaving if leaves else t,), 3 * 40_000_000)
        return pool

    on = LearningConfig()  # the default margin
    for action in (TrackAction.RESIZE, TrackAction.NEAR):
        assert list(run(LearningConfig(birth_on_leaving_edge_px=None), action).lost) == []
        pool = run(on, action)
        assert list(pool.lost) == [1]
        seen = box(the_car, (66, 100))  # born from the last detection, and it knows the car there
        assert pool.lost[1].model.similarity(paste(bg, (the_car, (66, 100))), seen) > 0.9
    assert list(run(on, TrackAction.RESIZE, leaves=False).lost) == []  # removed inside the view
    assert list(run(on, TrackAction.SPLIT).lost) == []
    assert list(run(on, TrackAction.RESIZE, searched=True).lost) == []
    assert list(run(on, TrackAction.RESIZE, state=TrackState.TENTATIVE).lost) == []


def _lost_car_pool(config: LearningConfig, rng: np.random.Generator, bg: np.ndarray, the_car: np.ndarray) -> ModelPool:
    """A pool that learnt ``the_car`` for a few frames as track 1, then lost it."""
    pool = ModelPool(config)
    for k in range(6):
        xy = (60 + 3 * k, 100)
        t = _track(1, box(the_car, xy))
        pool.update(paste(bg, (the_car, xy)), (t,), (), k * 40_000_000)
    pool.update(bg, (), (t,), 6 * 40_000_000)
    assert list(pool.lost) == [1] and not pool.models
    return pool


def test_a_full_frame_scan_restores_a_lost_target_only_above_the_scan_bar() -> None:
    rng = np.random.default_rng(2)
    bg = ground(rng)
    the_car = car(rng)
    back = (110, 105)  # where it comes back, within reach of where it was lost
    frame = paste(bg, (the_car, back))
    pool = _lost_car_pool(LearningConfig(), rng, bg, the_car)
    found = pool.recapture(frame, ())
    assert [tid for tid, _ in found] == [1] and 1 in pool.models and not pool.lost
    hit = found[0][1]
    assert float(iou_matrix(hit[None], box(the_car, back)[None])[0, 0]) >= 0.5
    sim = pool.models[1].similarity(frame, hit)
    assert sim >= ReacquireConfig().scan_min_similarity  # the real target clears the default bar
    # The same scan with the bar just above that hit's similarity restores nothing.
    strict = LearningConfig(reacquire=ReacquireConfig(scan_min_similarity=min(sim + 0.01, 0.999)))
    pool = _lost_car_pool(strict, np.random.default_rng(2), bg, the_car)
    assert pool.recapture(frame, ()) == [] and list(pool.lost) == [1]


def test_an_unconfirmed_scan_restoration_returns_the_target_to_where_it_was_lost() -> None:
    rng = np.random.default_rng(2)
    bg = ground(rng)
    the_car = car(rng)
    back = (110, 105)
    frame = paste(bg, (the_car, back))
    for confirmed in (False, True):
        pool = _lost_car_pool(LearningConfig(), np.random.default_rng(2), bg, the_car)
        before = pool.lost[1]
        lost_at, lost_t_ns = before.xywh_px.copy(), before.lost_t_ns
        [(tid, hit)] = pool.recapture(frame, ())
        elsewhere = np.array([300.0, 200.0, 30.0, 18.0])  # where the restored track went on to
        b = tuple(float(v) for v in hit)
        seen = Track(1, TrackState.CONFIRMED, b, (0.0, 0.0), 1.0, 1, 2, 0, 0.0, TrackAction.CORRECT,
                     not confirmed, b)  # searched (no detection) unless confirmed
        pool.begin_frame(np.eye(3), 0.04)
        pool.update(frame, (seen,), (), 8 * 40_000_000)
        pool.begin_frame(np.eye(3), 0.04)
        pool.update(bg, (), (_track(1, elsewhere),), 9 * 40_000_000)
        lt = pool.lost[1]
        if confirmed:  # a detection confirmed it: lost anew, from where it was last tracked
            assert lt is not before and lt.lost_t_ns == 9 * 40_000_000 and np.allclose(lt.xywh_px, elsewhere)
        else:  # a chance match: lost as before, its model and its first loss kept
            assert lt is before and lt.lost_t_ns == lost_t_ns and np.allclose(lt.xywh_px, lost_at)
        assert not pool.models


def _two_lost_cars(config: LearningConfig, bg: np.ndarray, a: np.ndarray, b: np.ndarray) -> ModelPool:
    """A pool that learnt ``a`` (track 1, top) and ``b`` (track 2, below it) for a few frames,
    then lost both; a second later, both could be anywhere near."""
    pool = ModelPool(config)
    for k in range(6):
        xy_a, xy_b = (60 + 3 * k, 40), (60 + 3 * k, 140)
        tracks = (_track(1, box(a, xy_a)), _track(2, box(b, xy_b)))
        pool.update(paste(bg, (a, xy_a), (b, xy_b)), tracks, (), k * 40_000_000)
    pool.update(bg, (), tracks, 6 * 40_000_000)
    pool.begin_frame(np.eye(3), 1.0)
    assert sorted(pool.lost) == [1, 2]
    return pool


def test_a_clearly_more_similar_lost_target_outbids_a_nearer_one_only_where_position_does_not_decide() -> None:
    # Two cars return together, the same model in different finishes (the other one similar
    # enough to pass the claim's bars); carried positions are off after a long absence.
    rng = np.random.default_rng(3)
    bg = ground(rng)
    first, other = car(rng), lookalike(rng)
    rc = ReacquireConfig()
    # About as near to where either should be (within 1.5x): appearance decides.
    at = (80, 95)
    frame, det = paste(bg, (first, at)), box(first, at)
    pool = _two_lost_cars(LearningConfig(), bg, first, other)
    d1, d2 = pool.lost[1].distance_boxes(det), pool.lost[2].distance_boxes(det)
    assert d2 < d1 < rc.claim_distinct_ratio * d2 and d1 <= rc.claim_near_boxes
    sims = {tid: pool.lost[tid].model.similarity(frame, det) for tid in (1, 2)}
    assert sims[1] > sims[2] + rc.claim_similarity_margin
    assert pool.claim(frame)(det) == 1 and 1 in pool.models and list(pool.lost) == [2]
    # Position alone (an infinite margin) cannot tell the two apart here: nobody claims.
    by_position = LearningConfig(reacquire=ReacquireConfig(claim_similarity_margin=float("inf")))
    pool = _two_lost_cars(by_position, bg, first, other)
    assert pool.claim(frame)(det) is None
    # Distinctly where track 2 should be (and near): track 2's, though track 1's model likes it
    # more (among look-alikes that is chance); with claim_position_decides off, track 1 outbids.
    at = (80, 120)
    frame, det = paste(bg, (first, at)), box(first, at)
    pool = _two_lost_cars(LearningConfig(), bg, first, other)
    d1, d2 = pool.lost[1].distance_boxes(det), pool.lost[2].distance_boxes(det)
    assert d2 <= rc.claim_near_boxes and d1 >= rc.claim_distinct_ratio * d2
    assert pool.lost[1].model.similarity(frame, det) > pool.lost[2].model.similarity(frame, det) + rc.claim_similarity_margin
    assert pool.claim(frame)(det) == 2
    outbid = LearningConfig(reacquire=ReacquireConfig(claim_position_decides=False))
    assert _two_lost_cars(outbid, bg, first, other).claim(frame)(det) == 1


def test_where_position_decides_the_target_there_may_refuse_a_claim_but_no_other_takes_it() -> None:
    """The trade: a detection distinctly where one lost target should be, which that target's
    model rejects, gets a new ID even when another lost target's model likes it. Right for a
    look-alike whose model was learnt on a bad box fit (pan-convoy seed 0, frame 271: it went
    to the car behind, a swap costing two identities); for a car of another look returning
    where its neighbour should be, it costs the one identity a claim by appearance would have
    kept."""
    rng = np.random.default_rng(5)
    bg = ground(rng)
    first, other = car(rng), car(rng, body=200.0, glass=60.0, roof=110.0)  # another look
    at = (80, 120)
    frame, det = paste(bg, (first, at)), box(first, at)
    rc = ReacquireConfig()
    pool = _two_lost_cars(LearningConfig(), bg, first, other)
    assert pool.lost[2].distance_boxes(det) <= rc.claim_near_boxes
    assert pool.lost[1].distance_boxes(det) >= rc.claim_distinct_ratio * pool.lost[2].distance_boxes(det)
    assert pool.lost[2].model.similarity(frame, det) < rc.claim_near_min_similarity < pool.lost[1].model.similarity(frame, det)
    assert pool.claim(frame)(det) is None and sorted(pool.lost) == [1, 2]
    outbid = LearningConfig(reacquire=ReacquireConfig(claim_position_decides=False))
    assert _two_lost_cars(outbid, bg, first, other).claim(frame)(det) == 1


def test_among_look_alikes_the_nearest_lost_target_claims() -> None:
    rng = np.random.default_rng(4)
    bg = ground(rng)
    one = car(rng)
    at = (80, 120)  # nearer to where track 2 was lost
    frame = paste(bg, (one, at))
    pool = _two_lost_cars(LearningConfig(), bg, one, one.copy())
    sims = [pool.lost[tid].model.similarity(frame, box(one, at)) for tid in (1, 2)]
    assert abs(sims[0] - sims[1]) <= ReacquireConfig().claim_similarity_margin
    assert pool.claim(frame)(box(one, at)) == 2


def test_a_lost_target_where_it_should_be_is_claimed_on_less_similarity() -> None:
    rng = np.random.default_rng(2)
    bg = ground(rng)
    the_car = car(rng)
    pool = _lost_car_pool(LearningConfig(), rng, bg, the_car)
    lost_at = pool.lost[1].xywh_px  # lost standing still: it should be where it was
    length = float(lost_at[2:].max())
    near_xy, far_xy = (int(lost_at[0]) + 3, int(lost_at[1])), (int(lost_at[0] + 3 * length), int(lost_at[1]))
    # It returns seen anew (another angle, light, blur): like itself, but not exactly.
    seen = np.clip(the_car * 0.8 + rng.normal(0.0, 25.0, the_car.shape), 0, 255).astype(np.uint8)
    sims = {}
    for name, xy in (("near", near_xy), ("far", far_xy)):
        sims[name] = pool.lost[1].model.similarity(paste(bg, (seen, xy)), box(seen, xy))
    assert 0.3 < min(sims.values()) and max(sims.values()) < 0.98, sims
    # Bars set around the real similarities: both below the general bar, above the near one.
    rc = ReacquireConfig(claim_min_similarity=min(max(sims.values()) + 0.01, 0.99),
                         claim_near_min_similarity=min(sims.values()) - 0.01)
    for name, xy, claimed in (("near", near_xy, 1), ("far", far_xy, None)):
        pool = _lost_car_pool(LearningConfig(reacquire=rc), np.random.default_rng(2), bg, the_car)
        pool.begin_frame(np.eye(3), 1.0)  # a second unseen: 3 box lengths is within reach
        det = box(seen, xy)
        assert pool.lost[1].reachable(det, rc)
        assert (pool.lost[1].distance_boxes(det) <= rc.claim_near_boxes) == (name == "near")
        assert pool.claim(paste(bg, (seen, xy)))(det) == claimed, name
    # Without the near rule the near one is turned away too.
    strict = LearningConfig(reacquire=dataclasses.replace(rc, claim_near_boxes=0.0))
    pool = _lost_car_pool(strict, np.random.default_rng(2), bg, the_car)
    pool.begin_frame(np.eye(3), 1.0)
    assert pool.claim(paste(bg, (seen, near_xy)))(box(seen, near_xy)) is None


def test_a_blob_of_the_lost_car_and_a_neighbour_does_not_claim_it() -> None:
    rng = np.random.default_rng(2)
    bg = ground(rng)
    the_car, other = car(rng), car(rng)
    back, beside = (84, 100), (110, 118)  # it returns with a car in the next lane, touching it
    frame = paste(bg, (the_car, back), (other, beside))
    alone = box(the_car, back)
    pair = np.concatenate([alone[:2], box(other, beside)[:2] + box(other, beside)[2:] - alone[:2]])
    for bound, claims_pair in ((ReacquireConfig().claim_max_area_ratio, False), (float("inf"), True)):
        rc = ReacquireConfig(claim_max_area_ratio=bound, claim_near_boxes=3.0, claim_near_min_similarity=0.0)
        pool = _lost_car_pool(LearningConfig(reacquire=rc), np.random.default_rng(2), bg, the_car)
        pool.begin_frame(np.eye(3), 0.5)
        lt = pool.lost[1]
        assert lt.reachable(pair, rc) and lt.distance_boxes(pair) <= rc.claim_near_boxes
        assert pair[2] * pair[3] > 3 * alone[2] * alone[3]
        assert (pool.claim(frame)(pair) == 1) == claims_pair
    # The car alone is its own, at the default bound.
    pool = _lost_car_pool(LearningConfig(), np.random.default_rng(2), bg, the_car)
    pool.begin_frame(np.eye(3), 0.5)
    assert pool.claim(frame)(alone) == 1


def test_look_alikes_equally_far_from_where_they_should_be_claim_nothing() -> None:
    rng = np.random.default_rng(4)
    bg = ground(rng)
    one = car(rng)
    at = (185, 83)  # about as far from where track 1 (above) and track 2 (below) were lost
    frame, det = paste(bg, (one, at)), box(one, at)
    pool = _two_lost_cars(LearningConfig(), bg, one, one.copy())
    rc = ReacquireConfig()
    d1, d2 = pool.lost[1].distance_boxes(det), pool.lost[2].distance_boxes(det)
    assert d1 < d2 < rc.claim_distinct_ratio * d1
    assert all(pool.lost[t].reachable(det, rc) for t in (1, 2))
    assert pool.claim(frame)(det) is None and sorted(pool.lost) == [1, 2]
    # With no margin for doubt the nearer one takes it.
    pool = _two_lost_cars(LearningConfig(reacquire=ReacquireConfig(claim_distinct_ratio=1.0)), bg, one, one.copy())
    assert pool.claim(frame)(det) == 1


def test_a_detection_moving_against_a_lost_cars_heading_does_not_claim_it() -> None:
    """Two convoys of look-alikes passing each other: where the lost car should be, a car
    driving the other way is another car; one driving its way, or whose motion is unknown or
    too slow to have a direction, may be it."""
    rng = np.random.default_rng(2)
    bg = ground(rng)
    the_car = car(rng)
    back = (81, 100)  # where it would be a frame after it was lost, driving +x at 3 px/frame
    frame, det = paste(bg, (the_car, back)), box(the_car, back)

    def lost_pool() -> ModelPool:
        pool = ModelPool(LearningConfig())
        for k in range(6):
            xy = (60 + 3 * k, 100)
            t = dataclasses.replace(_track(1, box(the_car, xy)), velocity_px_s=(75.0, 0.0))  # 3 px/frame at 25 fps
            pool.update(paste(bg, (the_car, xy)), (t,), (), k * 40_000_000)
        pool.update(bg, (), (t,), 6 * 40_000_000)
        pool.begin_frame(np.eye(3), 0.04)
        return pool

    for flow, claimed in (((3.0, 0.0), 1), ((-3.0, 0.0), None), ((-1.0, 3.0), None), ((1.0, 3.0), 1),
                          (None, 1), ((np.nan, np.nan), 1), ((-0.5, 0.0), 1)):
        pool = lost_pool()
        f = None if flow is None else np.array(flow)
        assert pool.claim(frame)(det, f) == claimed, flow
    # 180 degrees allowed: never judged.
    rc = ReacquireConfig(claim_max_heading_deg=180.0)
    lt = lost_pool().lost[1]
    assert not lt.heads_away(np.array([-3.0, 0.0]), 0.04, rc)
    assert lt.heads_away(np.array([-3.0, 0.0]), 0.04, ReacquireConfig())


def test_a_scans_unconfirmed_restoration_can_still_be_claimed_unless_its_id_is_taken() -> None:
    rng = np.random.default_rng(2)
    bg = ground(rng)
    the_car = car(rng)
    back = (110, 105)
    for taken, claimed in ((frozenset(), 1), (frozenset({1}), None)):
        pool = _lost_car_pool(LearningConfig(), np.random.default_rng(2), bg, the_car)
        assert [tid for tid, _ in pool.recapture(paste(bg, (the_car, back)), ())] == [1]  # on probation
        pool.begin_frame(np.eye(3), 0.04)
        real = (86, 100)  # where the car really is, near where it was lost
        assert pool.claim(paste(bg, (the_car, real)))(box(the_car, real), None, taken) == claimed
        assert 1 in pool.models and not pool.lost
        assert (1 in pool._probation) == (claimed is None)  # taken over: no restoration to undo


def test_what_a_full_frame_scan_restores_stays_off_the_live_tracks() -> None:
    """The hit is the average of the accepted windows around the nearest; windows on a live
    track's vehicle are not candidates, and neither may the average reach into it."""
    rng = np.random.default_rng(2)
    bg = ground(rng)
    the_car = car(rng)
    back = (110, 105)
    frame = paste(bg, (the_car, back))
    truth = box(the_car, back)
    bar = ReacquireConfig().live_iou
    restored = 0
    for dx in np.linspace(0.5, 1.1, 13) * truth[2]:  # a live track beside the car, overlapping it less and less
        live = truth + [dx, 0.0, 0.0, 0.0]
        pool = _lost_car_pool(LearningConfig(), np.random.default_rng(2), bg, the_car)
        for _, hit in pool.recapture(frame, (_track(7, live),)):
            restored += 1
            assert float(iou_matrix(hit[None], live[None])[0, 0]) < bar
    assert restored >= 3  # where the live track leaves room, the car is still found


def test_a_scan_does_not_restore_a_look_alike_that_another_lost_target_explains_better() -> None:
    """pan-convoy: the car lost behind another comes back first; the scan of the one lost
    ahead finds it (within reach), but the car should be far nearer to the other's predicted
    position, so it is left to that target, whose own scan (or a claim) takes it."""
    rng = np.random.default_rng(4)
    bg = ground(rng)
    one = car(rng)
    at = (80, 132)  # just beside where track 2 (below) was lost; within track 1's reach
    frame, truth = paste(bg, (one, at)), box(one, at)
    rc = ReacquireConfig()
    pool = _two_lost_cars(LearningConfig(), bg, one, one.copy())
    d1, d2 = pool.lost[1].distance_boxes(truth), pool.lost[2].distance_boxes(truth)
    assert d2 * rc.claim_distinct_ratio <= d1 and pool.lost[1].reachable(truth, rc)
    assert pool.recapture(frame, ()) == [] and sorted(pool.lost) == [1, 2]  # track 1's turn: deferred
    [(tid, hit)] = pool.recapture(frame, ())  # track 2's turn
    assert tid == 2 and float(iou_matrix(hit[None], truth[None])[0, 0]) >= 0.5 and list(pool.lost) == [1]
    # Without the deferral, track 1's scan takes the car.
    pool = _two_lost_cars(LearningConfig(reacquire=ReacquireConfig(scan_defer_to_nearer=False)), bg, one, one.copy())
    assert [t for t, _ in pool.recapture(frame, ())] == [1]


def test_a_track_moved_without_a_lesson_searches_by_flow_only_near_its_prediction() -> None:
    """After a frame a detection moved the track without a lesson (resized), the model's last
    box is stale: its median flow is accepted only inside the Parzen gate of the prediction.
    After an "Object" frame it is accepted anywhere (the flow is then the evidence)."""
    rng = np.random.default_rng(0)
    bg, the_car = ground(rng), car(rng)
    blind = LearningConfig(nn=dataclasses.replace(LearningConfig().nn, threshold=0.999, gated_threshold=0.999))
    at, then = (100, 100), (104, 103)
    prev, cur = paste(bg, (the_car, at)), paste(bg, (the_car, then))
    far = box(the_car, (200, 40))  # the prediction gone wrong
    for action, found_it in ((TrackAction.CORRECT, True), (TrackAction.RESIZE, False)):
        pool = ModelPool(blind)
        pool.update(prev, (_track(1, box(the_car, at)),), (), 0)  # born
        t = dataclasses.replace(_track(1, box(the_car, at)), action=action)
        pool.update(prev, (t,), (), 40_000_000)
        found = pool.search(cur, prev)(dataclasses.replace(_track(1, far), state=TrackState.COASTING))
        assert (found is not MISSING) == found_it, action  # MISSING: looked with the model, not found
        if found_it:
            assert np.abs(np.asarray(found) - box(the_car, then)).max() < 1.0


def test_a_target_lost_again_soon_after_its_return_keeps_the_velocity_it_was_lost_with() -> None:
    """pan-convoy, seed 0: car 1 came back into view for 7 frames, too few for a travel
    velocity of its own, and left again. Carried on at its filter's few-frame velocity
    ((109, 37) px/s against the (66, 9) it was lost with, the truth about (70, 5)), it was
    looked for 6 box lengths from where it came back. The old velocity goes on, carried into
    each new image like the lost box; a travel velocity of its own, once it has one, wins."""
    rng = np.random.default_rng(3)
    bg = ground(rng)
    the_car = car(rng)
    travel = (66.0, 9.0)
    zoom = np.diag([1.5, 1.5, 1.0])  # the camera descends between the return and the new loss

    def life(pool: ModelPool, xy: tuple[int, int], t0_ns: int, frames: int, travel_px_s) -> Track:
        for k in range(frames):
            b = tuple(float(v) for v in box(the_car, xy))
            t = Track(1, TrackState.CONFIRMED, b, (109.0, 37.0), 1.0, 10, 10, 0, 0.0, TrackAction.CORRECT, False, b,
                      travel_px_s)
            pool.begin_frame(np.eye(3), 0.04)
            pool.update(paste(bg, (the_car, xy)), (t,), (), t0_ns + k * 40_000_000)
        return t

    for own in (None, (90.0, 5.0)):
        pool = ModelPool(LearningConfig())
        gone = life(pool, (60, 100), 0, 6, travel)
        pool.update(bg, (), (gone,), 6 * 40_000_000)
        np.testing.assert_allclose(pool.lost[1].velocity_px_s, travel)
        back = (62, 100)
        pool.begin_frame(np.eye(3), 0.04)
        assert pool.claim(paste(bg, (the_car, back)))(box(the_car, back)) == 1 and not pool.lost
        gone = life(pool, back, 8 * 40_000_000, 6, own)
        pool.begin_frame(zoom, 0.04)
        pool.update(bg, (), (gone,), 15 * 40_000_000)
        np.testing.assert_allclose(pool.lost[1].velocity_px_s, np.multiply(1.5, travel) if own is None else own)
    # A target never lost before has only its filter's velocity to go on.
    pool = ModelPool(LearningConfig())
    gone = life(pool, (60, 100), 0, 6, None)
    pool.update(bg, (), (gone,), 6 * 40_000_000)
    np.testing.assert_allclose(pool.lost[1].velocity_px_s, (109.0, 37.0))


def test_a_target_that_left_the_view_is_put_on_the_ground_one_lost_inside_it_is_not() -> None:
    """Dead reckoning on the ground (``LostTarget.carry``) is for targets that left the view:
    one lost inside the image, hidden or undetected, stays carried in the image."""
    rng = np.random.default_rng(5)
    bg = ground(rng)
    the_car = car(rng)
    g = np.array([[0.0, -0.1, 30.0], [0.1, 0.0, -5.0], [0.0, 0.0, 1.0]])  # 10 cm/px, north up the image
    travel = (-50.0, 0.0)  # px/s, towards the left edge: 5 m/s west

    def lost_at(xy: tuple[int, int], config: LearningConfig, ground_from_image) -> ModelPool:
        pool = ModelPool(config)
        for k in range(6):
            b = tuple(float(v) for v in box(the_car, xy))
            t = Track(1, TrackState.CONFIRMED, b, travel, 1.0, 10, 10, 0, 0.0, TrackAction.CORRECT, False, b, travel)
            pool.begin_frame(np.eye(3), 0.04, ground_from_image)
            pool.update(paste(bg, (the_car, xy)), (t,), (), k * 40_000_000)
        pool.begin_frame(np.eye(3), 0.04, ground_from_image)
        pool.update(bg, (), (t,), 6 * 40_000_000)
        return pool

    at_edge, inside = (1, 100), (150, 100)
    lt = lost_at(at_edge, LearningConfig(), g).lost[1]
    centre = np.add(at_edge, (15.0, 9.0))
    np.testing.assert_allclose(lt.ground_ne_m, [30.0 - 0.1 * centre[1], -5.0 + 0.1 * centre[0]])
    np.testing.assert_allclose(lt.ground_velocity_ne_m_s, [0.0, -5.0])
    for pool in (lost_at(inside, LearningConfig(), g),  # lost inside the image
                 lost_at(at_edge, LearningConfig(), None),  # no position in the telemetry
                 lost_at(at_edge, LearningConfig(reacquire=ReacquireConfig(ground_reckoning_edge_px=None)), g)):
        assert pool.lost[1].ground_ne_m is None and pool.lost[1].ground_velocity_ne_m_s is None
