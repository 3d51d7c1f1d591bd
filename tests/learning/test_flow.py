import cv2
import numpy as np
import pytest

from tracking.learning.cascade import TargetModel
from tracking.learning.config import FlowConfig, LearningConfig, NNConfig
from tracking.learning.flow import median_flow, moves_with_ground
from tracking.learning.search import locate, recapture, search_fn
from tracking.tracker import MISSING, Track, TrackState

from .scenes import box, car, ground, paste


def shift(img, dx, dy, scale=1.0, centre=(0.0, 0.0)):
    m = cv2.getRotationMatrix2D(centre, 0.0, scale)
    m[:, 2] += (dx, dy)
    return cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def track(tid, xywh):
    return Track(tid, TrackState.COASTING, tuple(float(v) for v in xywh), (0.0, 0.0), 0.5, 5, 3, 1, 0.03)


def test_median_flow_follows_a_translated_patch():
    img = ground(np.random.default_rng(0), sigma_px=1.5)
    b = np.array([100.0, 80.0, 40.0, 30.0])
    for dx, dy in [(2.5, -1.5), (6.0, 4.0), (-8.0, 0.0)]:
        moved = median_flow(img, shift(img, dx, dy), b)
        assert moved is not None
        np.testing.assert_allclose(moved, b + [dx, dy, 0, 0], atol=0.25)


def test_median_flow_measures_scale():
    img = ground(np.random.default_rng(1), sigma_px=1.5)
    b = np.array([100.0, 80.0, 40.0, 30.0])
    c = (120.0, 95.0)  # the box centre
    moved = median_flow(img, shift(img, 0, 0, 1.1, c), b)
    assert moved is not None
    np.testing.assert_allclose(moved[2:], b[2:] * 1.1, rtol=0.03)
    np.testing.assert_allclose(moved[:2] + moved[2:] / 2, c, atol=0.5)


def test_median_flow_refuses_what_it_cannot_track():
    flat = np.full((120, 160), 100, np.uint8)
    assert median_flow(flat, flat, np.array([40.0, 40, 30, 20])) is None
    rng = np.random.default_rng(2)
    a, b = ground(rng, (120, 160)), ground(rng, (120, 160))  # unrelated frames: FB errors everywhere
    assert median_flow(a, b, np.array([40.0, 40, 30, 20]), FlowConfig(fb_max_px=0.5)) is None
    assert median_flow(a, a, np.array([40.0, 40, 1, 1])) is None


@pytest.fixture
def scene():
    rng = np.random.default_rng(0)
    bg, tgt = ground(rng), car(rng)
    model = TargetModel.init(paste(bg, (tgt, (100, 100))), box(tgt, (100, 100)), np.random.default_rng(1))
    return bg, tgt, model


def test_search_fn_returns_the_cascade_box_missing_when_not_found_and_none_without_a_model(scene):
    bg, tgt, model = scene
    prev, cur = paste(bg, (tgt, (100, 100))), paste(bg, (tgt, (108, 104)))
    search = search_fn({7: model}, cur, prev)
    found = search(track(7, box(tgt, (105, 102))))
    assert found is not None and found is not MISSING and np.abs(np.asarray(found) - box(tgt, (108, 104))).max() < 3
    np.testing.assert_array_equal(model.last_xywh_px, found)
    assert search(track(8, box(tgt, (105, 102)))) is None  # nothing to look with
    # The car gone (under a tree): the model looked where it was and did not find it.
    assert search_fn({7: model}, bg, cur)(track(7, box(tgt, (108, 104)))) is MISSING


def test_flow_takes_over_when_the_cascade_finds_nothing(scene):
    bg, tgt, model = scene
    prev = paste(bg, (tgt, (100, 100)))
    cur = paste(shift(bg, 0, 0), (tgt, (104, 103)))
    wrong_prediction = box(tgt, (200, 40))  # the Kalman filter went astray: the region misses the car
    assert model.detect(cur, wrong_prediction).box_xywh_px is None
    found, how = locate(model, cur, prev, wrong_prediction)
    assert how == "flow" and np.abs(found - box(tgt, (104, 103))).max() < 1.0
    # Without a previous frame there is no fallback: None, and the model waits at the prediction.
    found, how = locate(model, cur, None, wrong_prediction)
    assert found is None and how == "none"
    np.testing.assert_array_equal(model.last_xywh_px, wrong_prediction)


def test_flow_from_a_stale_box_must_land_where_the_target_was_predicted():
    """pan-convoy: a track moved by detections it did not learn from kept a last box five
    frames old; after a fast pan its flow followed another car 2 box lengths from the
    (right) prediction. From a stale box the flow must pass the cascade's Parzen gate."""
    rng = np.random.default_rng(0)
    bg, tgt = ground(rng), car(rng)
    # A cascade that accepts nothing, so every answer below is the flow's.
    blind = LearningConfig(nn=NNConfig(threshold=0.999, gated_threshold=0.999))
    prev, cur = paste(bg, (tgt, (100, 100))), paste(bg, (tgt, (104, 103)))
    truth = box(tgt, (104, 103))
    gate = NNConfig().parzen_sigma * 2  # box sizes per axis at the default minimum weight
    for prediction, stale, found_it in ((box(tgt, (200, 40)), False, True), (box(tgt, (200, 40)), True, False),
                                        (box(tgt, (104 + int(0.8 * gate * 30), 103)), True, True)):
        model = TargetModel.init(prev, box(tgt, (100, 100)), np.random.default_rng(1), blind)
        found, how = locate(model, cur, prev, prediction, stale=stale)
        if found_it:
            assert how == "flow" and np.abs(found - truth).max() < 1.0, (prediction, stale)
        else:
            assert found is None and how == "none"
            np.testing.assert_array_equal(model.last_xywh_px, prediction)


def _translation(dx, dy):
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def test_a_flow_moving_with_the_ground_is_told_from_a_travelling_car():
    last = np.array([100.0, 80.0, 30.0, 16.0])
    h, dt = _translation(-3.0, -2.0), 0.04  # the camera pans: the ground moves (-3, -2) px a frame
    with_ground = last + [-3.0, -2.0, 0.0, 0.0]
    with_car = with_ground + [3.0, 0.0, 0.0, 0.0]  # 75 px/s along x relative to the ground
    assert moves_with_ground(last, with_ground, h, (75.0, 0.0), dt)
    assert not moves_with_ground(last, with_car, h, (75.0, 0.0), dt)
    # The bound is a share of the travel speed: 0.3 x 75 = 22.5 px/s, 0.9 px a frame.
    assert moves_with_ground(last, with_ground + [0.8, 0, 0, 0], h, (75.0, 0.0), dt)
    assert not moves_with_ground(last, with_ground + [1.0, 0, 0, 0], h, (75.0, 0.0), dt)
    # What cannot be told: a car too slow, no travel velocity, no homography, the test off.
    assert not moves_with_ground(last, with_ground, h, (20.0, 0.0), dt)
    assert not moves_with_ground(last, with_ground, h, None, dt)
    assert not moves_with_ground(last, with_ground, None, (75.0, 0.0), dt)
    assert not moves_with_ground(last, with_ground, h, (75.0, 0.0), dt, FlowConfig(ground_speed_ratio=None))


def test_a_stale_flow_that_stays_with_the_ground_while_the_car_travels_is_refused():
    """occlusion: a car drove under a bridge; its model found nothing and was left at the
    prediction. A flow from there follows the bridge, which moves with the ground, and the
    track stopped with it while the car drove on beneath (every seed, frames 600-690)."""
    rng = np.random.default_rng(3)
    bg, tgt = ground(rng), car(rng)
    # The flow's similarity test off and a cascade that accepts nothing: the ground test alone.
    cfg = LearningConfig(nn=NNConfig(threshold=0.999, gated_threshold=0.999), flow=FlowConfig(min_similarity=0.0))
    seen = paste(bg, (tgt, (100, 100)))
    hidden, hidden_next = bg, shift(bg, -3, -2)  # the car gone; the camera pans, the ground moves
    h, dt = _translation(-3.0, -2.0), 0.04
    guess = box(tgt, (104, 102))  # where the car was predicted: the bridge lies there now
    pred = guess + [-3.0 + 3.0, -2.0, 0.0, 0.0]  # carried on with the ground and 75 px/s along x
    for travel, expect in (((75.0, 0.0), "none"), (None, "flow"), ((20.0, 0.0), "flow")):
        model = TargetModel.init(seen, box(tgt, (100, 100)), np.random.default_rng(1), cfg)
        assert locate(model, hidden, None, guess) == (None, "none")  # nothing found: left at the guess
        np.testing.assert_array_equal(model.last_xywh_px, guess)
        found, how = locate(model, hidden_next, hidden, pred, stale=True, h_prev_to_cur=h, travel_px_s=travel, dt_s=dt)
        assert how == expect, travel
        if how == "flow":  # the ground under the guess, not the car
            np.testing.assert_allclose(found, guess + [-3.0, -2.0, 0.0, 0.0], atol=0.5)
    # From a box where the car was seen last frame the flow is the evidence, and is not
    # tested: a car can stop dead (with every flow tested, busy seed 0's followed car was lost:
    # recall 1.00 -> 0.77).
    model = TargetModel.init(seen, box(tgt, (100, 100)), np.random.default_rng(1), cfg)
    stopped = paste(shift(bg, -3, -2), (tgt, (97, 98)))
    found, how = locate(model, stopped, seen, guess, stale=False, h_prev_to_cur=h, travel_px_s=(75.0, 0.0), dt_s=dt)
    assert how == "flow" and np.abs(found - box(tgt, (97, 98))).max() < 1.0


def test_recapture_scans_lost_models_on_one_shared_frame(scene):
    bg, tgt, model = scene
    frame = paste(bg, (tgt, (240, 60)))
    hits = {}
    for _ in range(40):  # at most this many chunks
        hits = recapture({3: model}, frame)
        if hits:
            break
    assert 3 in hits and np.abs(hits[3][0] - box(tgt, (240, 60))).max() < 4
