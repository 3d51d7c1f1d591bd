import numpy as np
import pytest

from tracking.geometry import iou_matrix
from tracking.learning.cascade import TargetModel
from tracking.learning.config import ExpertConfig, FernConfig, LearningConfig, ScannerConfig

from .scenes import box, car, ground, lookalike, paste


def iou(a, b):
    return float(iou_matrix(np.asarray(a, float)[None], np.asarray(b, float)[None])[0, 0])


@pytest.fixture
def world():
    rng = np.random.default_rng(0)
    return ground(rng), car(rng), lookalike(rng)


def birth(bg, tgt, xy=(100, 100), seed=1, config=None):
    return TargetModel.init(paste(bg, (tgt, xy)), box(tgt, xy), np.random.default_rng(seed), config)


def test_finds_the_target_after_it_moved(world):
    bg, tgt, _ = world
    model = birth(bg, tgt)
    truth = box(tgt, (115, 108))
    res = model.detect(paste(bg, (tgt, (115, 108))), box(tgt, (111, 104)))  # prediction 5 px off
    assert res.box_xywh_px is not None and iou(res.box_xywh_px, truth) > 0.7
    assert res.confidence > model.config.nn.threshold
    # Each stage only sees what the previous one passed.
    assert set(res.ferns_ok) <= set(res.variance_ok) and set(res.nn_ok) <= set(res.nn_evaluated) <= set(res.ferns_ok)
    assert len(res.variance_ok) < len(res.windows) and len(res.ferns_ok) < len(res.variance_ok)
    # The target is not where the prediction says, and the frame is the bare ground: nothing.
    assert model.detect(bg, box(tgt, (111, 104))).box_xywh_px is None


def test_variance_filter_rejects_bland_windows(world):
    bg, tgt, _ = world
    model = birth(bg, tgt)
    flat = np.full_like(bg, 110)
    res = model.detect(flat, box(tgt, (100, 100)))
    assert len(res.windows) > 0 and len(res.variance_ok) == 0 and res.box_xywh_px is None


def test_rejects_a_look_alike_once_it_was_a_negative(world):
    bg, tgt, la = world
    model = birth(bg, tgt)
    # Before: the look-alike, alone where the target is predicted, passes the cascade.
    before = model.detect(paste(bg, (la, (130, 112))), box(tgt, (128, 110)))
    assert before.box_xywh_px is not None
    # One "Object" frame with the look-alike nearby as another target's box.
    rep = model.learn(paste(bg, (tgt, (130, 112)), (la, (160, 100))), box(tgt, (130, 112)),
                      np.array([box(la, (160, 100))]))
    assert rep.fern_negatives > 0 and rep.nn_negatives > 0
    after = model.detect(paste(bg, (la, (140, 116))), box(tgt, (139, 115)))
    assert after.box_xywh_px is None
    both = model.detect(paste(bg, (tgt, (146, 118)), (la, (122, 104))), box(tgt, (140, 114)))
    assert both.box_xywh_px is not None and iou(both.box_xywh_px, box(tgt, (146, 118))) > 0.6


def test_full_frame_scan_recaptures_over_several_frames(world):
    bg, tgt, _ = world
    cfg = LearningConfig(scanner=ScannerConfig(max_full_windows=3000))
    model = birth(bg, tgt, config=cfg)
    frame = paste(bg, (tgt, (250, 190)))
    n = -(-len(model.scan_windows(None, None, (0, 1))) // 3000)
    assert n >= 3
    hits = []
    for _ in range(n):
        res = model.detect(frame, None)
        assert len(res.windows) <= 3000
        if res.box_xywh_px is not None:
            hits.append(res.box_xywh_px)
    assert hits and all(iou(h, box(tgt, (250, 190))) > 0.6 for h in hits)


def test_learn_updates_last_box_and_is_deterministic(world):
    bg, tgt, _ = world
    a, b = birth(bg, tgt, seed=3), birth(bg, tgt, seed=3)
    frame = paste(bg, (tgt, (104, 102)))
    ra, rb = a.learn(frame, box(tgt, (104, 102))), b.learn(frame, box(tgt, (104, 102)))
    assert (ra.fern_positives, ra.fern_negatives, ra.nn_positives, ra.nn_negatives) == \
        (rb.fern_positives, rb.fern_negatives, rb.nn_positives, rb.nn_negatives)
    for name in ("windows_xywh_px", "classified_positive", "p_labelled", "n_labelled"):
        np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name))
    np.testing.assert_array_equal(a.last_xywh_px, box(tgt, (104, 102)))
    np.testing.assert_array_equal(a.ferns.posterior_, b.ferns.posterior_)
    np.testing.assert_array_equal(a.nn.positives_.data, b.nn.positives_.data)
    assert a.learn(frame, np.array([-50.0, -50, 10, 10])).fern_positives == 0  # outside: nothing


def test_turning_target_gets_a_new_grid(world):
    bg, tgt, _ = world
    model = birth(bg, tgt)
    turned = np.ascontiguousarray(tgt.T)  # 18 x 30: the car after a 90 degree turn
    model.learn(paste(bg, (turned, (120, 100))), box(turned, (120, 100)))
    assert model.grid.base_wh_px == (18, 30)
    res = model.detect(paste(bg, (turned, (124, 103))), box(turned, (120, 100)))
    assert res.box_xywh_px is not None and iou(res.box_xywh_px, box(turned, (124, 103))) > 0.6
    w = model.scan_windows(box(turned, (120, 100)))
    assert (w.xywh_px[:, 3] > w.xywh_px[:, 2]).all()


def test_init_refuses_boxes_without_a_window_level(world):
    bg, _, _ = world
    with pytest.raises(ValueError, match="min_window_px"):
        TargetModel.init(bg, np.array([10.0, 10, 3, 3]), np.random.default_rng(0))
    with pytest.raises(ValueError, match="inside the image"):
        TargetModel.init(bg, np.array([-20.0, -20, 5, 5]), np.random.default_rng(0))


def test_far_other_targets_become_negatives(world):
    bg, tgt, la = world
    model = birth(bg, tgt, config=LearningConfig(experts=ExpertConfig(other_max_dist=float("inf"))))
    frame = paste(bg, (tgt, (100, 100)), (la, (250, 200)))  # far outside the search region
    far = box(la, (250, 200))
    assert model.similarity(frame, far) > model.config.nn.threshold  # it looks like the target
    n_before = model.nn.negatives_.n
    model.learn(frame, box(tgt, (100, 100)), np.array([far]))
    assert model.nn.negatives_.n > n_before
    assert model.similarity(frame, far) < 0.5  # now closer to a negative than to any positive


def test_other_targets_beyond_the_range_are_not_taught(world):
    bg, tgt, la = world
    model = birth(bg, tgt)  # default other_max_dist: 3 box sizes
    frame = paste(bg, (tgt, (100, 100)), (la, (250, 200)))
    n_before = model.nn.negatives_.n
    model.learn(frame, box(tgt, (100, 100)), np.array([box(la, (250, 200))]))
    assert model.nn.negatives_.n == n_before


def test_the_n_expert_spares_windows_on_the_track_when_the_detection_caught_a_fragment(world):
    bg, tgt, _ = world
    frame = paste(bg, (tgt, (100, 100)))
    whole = box(tgt, (100, 100))
    x, y, w, h = whole
    fragment = np.array([x, y, max(3, w // 3), h])  # motion caught only the car's rear third
    cfg = LearningConfig(ferns=FernConfig(threshold=0.05))  # permissive: many windows called positive
    a, b = birth(bg, tgt, config=cfg), birth(bg, tgt, config=cfg)
    ra = a.learn(frame, fragment)
    rb = b.learn(frame, fragment, track_xywh_px=whole)
    on_car = lambda r: {i for i in r.n_labelled.tolist() if iou(r.windows_xywh_px[i], whole) >= 0.2}
    assert on_car(ra), "premise: around a fragment the N-expert labels windows on the rest of the car negative"
    assert not on_car(rb)
