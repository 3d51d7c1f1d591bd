import numpy as np

from tracking.association import TrackAction
from tracking.geometry import iou_matrix
from tracking.learning.config import ExpertConfig, ScannerConfig
from tracking.learning.experts import (iou_with, n_expert, near_other_windows, nearest_others, other_target_negatives, p_expert,
                                       should_learn, training_set)
from tracking.learning.scanner import build_grid, restrict


def shifted(box, dxs):
    return np.array([[box[0] + dx, box[1], box[2], box[3]] for dx in dxs], float)


def test_p_expert_picks_windows_overlapping_the_detection_closest_first():
    det = np.array([100.0, 100.0, 20.0, 20.0])
    # IoU of a box shifted by dx: (20 - dx) / (20 + dx): 0, 2, 4 px -> 1, 0.82, 0.67; 6 px -> 0.54.
    w = shifted(det, [6, 0, 4, 2, 30, -4])
    idx = p_expert(w, det, 0.6)
    assert idx.tolist() == [1, 3, 2, 5]
    assert p_expert(w, det, 0.6, max_n=2).tolist() == [1, 3]
    assert p_expert(w, None).size == 0


def test_n_expert_picks_far_windows_the_classifier_called_positive():
    target = np.array([100.0, 100.0, 20.0, 20.0])
    w = shifted(target, [0, 14, 40, 80, 100])  # IoU 1, 0.18, 0, 0, 0
    positive = np.array([True, True, True, False, True])
    assert n_expert(w, target, positive, 0.2).tolist() == [1, 2, 4]
    assert n_expert(w, target, ~positive, 0.2).tolist() == [3]
    assert n_expert(w, None, positive).size == 0


def test_other_targets_are_negatives_unless_they_overlap_this_one():
    target = np.array([100.0, 100.0, 20.0, 20.0])
    others = np.array([[200.0, 100, 20, 20], [105, 100, 20, 20], [0, 0, 30, 30]])
    assert other_target_negatives(target, others, 0.2).tolist() == [0, 2]
    assert other_target_negatives(None, others).size == 0


def test_training_set_along_a_trajectory():
    """A target drives across a grid; every frame's P-windows sit on it, N-windows off it, and
    the other car's box is a negative; with no detection (unseen) nothing is learnt."""
    cfg = ExpertConfig()
    grid = build_grid((24, 12), (320, 240), ScannerConfig(k_min=-1, k_max=1))
    w = restrict(grid, None).xywh_px.astype(float)
    rng = np.random.default_rng(0)
    for t in range(10):
        det = np.array([40.0 + 15 * t, 100.0 + 4 * t, 24, 12])
        other = np.array([[250.0 - 10 * t, 60, 24, 12]])
        called_positive = rng.random(len(w)) < 0.02  # a noisy classifier
        X, y = training_set(w, det, called_positive, other, cfg)
        iou = iou_matrix(X, det[None])[:, 0]
        assert 0 < y.sum() <= cfg.max_positives
        assert (iou[y == 1] > cfg.p_iou).all() and (iou[y == 0] < cfg.n_iou).all()
        neg = X[y == 0]
        assert any((row == other[0]).all() for row in neg)  # the other target is labelled negative
        far_pos = called_positive & (iou_matrix(w, det[None])[:, 0] < cfg.n_iou)
        near_other = np.argsort(-iou_matrix(w, other)[:, 0])[:cfg.max_positives]
        near_other = near_other[iou_matrix(w[near_other], other)[:, 0] > cfg.p_iou]
        assert len(near_other) > 0
        assert len(neg) == len(np.union1d(np.flatnonzero(far_pos), near_other)) + 1
        X, y = training_set(w, None, called_positive, other, cfg)
        assert len(X) == 0 and len(y) == 0


def test_should_learn_only_from_object_decisions():
    assert should_learn(TrackAction.CORRECT)
    assert not should_learn(TrackAction.CORRECT, searched=True)
    for a in (TrackAction.COAST, TrackAction.RESIZE, TrackAction.SPLIT, TrackAction.MERGE):
        assert not should_learn(a)


def test_nearest_others_and_their_windows():
    target = np.array([100.0, 100.0, 20.0, 10.0])
    others = np.array([[170.0, 100, 20, 10], [130.0, 100, 20, 10], [100.0, 125, 20, 10], [400.0, 100, 20, 10]])
    # Centre distances in box sizes: (3.5, 0), (1.5, 0), (0, 2.5), (15, 0).
    assert nearest_others(target, others, 2).tolist() == [1, 2]
    assert nearest_others(target, others, 10, max_dist=3.0).tolist() == [1, 2]
    assert nearest_others(target, others, 10).tolist() == [0, 1, 2, 3]
    w = shifted(others[1], [0, 2, 4, 8, -40])  # IoU with others[1]: 1, 0.82, 0.67, 0.43, 0
    assert near_other_windows(w, others, 0.6).tolist() == [0, 1, 2]
    assert near_other_windows(w, others, 0.6, max_per_other=2).tolist() == [0, 1]
    assert near_other_windows(w, others[:0], 0.6).size == 0


def test_iou_with_equals_geometry_iou_matrix():
    rng = np.random.default_rng(1)
    w = np.column_stack([rng.uniform(0, 100, (200, 2)), rng.uniform(0, 40, (200, 2))])
    b = np.array([40.0, 30.0, 25.0, 15.0])
    np.testing.assert_allclose(iou_with(w, b), iou_matrix(w, b[None])[:, 0], atol=1e-12)
    assert iou_with(np.array([[0.0, 0, 0, 0]]), np.array([0.0, 0, 0, 0]))[0] == 0.0
