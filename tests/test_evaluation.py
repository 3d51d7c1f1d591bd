"""Metric definitions against hand-computed cases, a plain reference loop and invariants."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking.evaluation import (
    MotScore,
    SingleTargetScore,
    mot_metrics,
    score_auto_initialised,
    score_single_target,
    select_target,
)
from tracking.geometry import box_area, intersection_area, iou_matrix, overlap_ratios

NAN4 = [np.nan] * 4


# --------------------------------------------------------------------------- single target, hand-made


def test_hand_initialised_drift_overlap_and_otb_metrics() -> None:
    gt = np.array([[0, 0, 10, 10]] * 5, dtype=float)
    trk = np.array(
        [
            [0, 0, 10, 10],  # f0: ∩ 100, ∩/|gt| 1,   IoU 1,             centre err 0
            [5, 0, 10, 10],  # f1: ∩ 50,  ∩/|gt| .5,  IoU 50/150 = 1/3,  centre (10,5) vs (5,5): 5
            [0, 0, 10, 16],  # f2: ∩ 100, ∩/|gt| 1,   IoU 100/160 = .625, centre (5,8): 3
            [20, 20, 5, 5],  # f3: ∩ 0 -> drift;      IoU 0,             centre (22.5,22.5): 17.5√2
            [0, 0, 10, 10],  # f4: after drift, not in recall/overlap; IoU 1, err 0
        ],
        dtype=float,
    )
    s = score_single_target(gt, trk)
    assert s.tracked_frames == 3 and s.init_frames == 0 and s.target_id is None
    assert s.recall == pytest.approx(3 / 5) and s.recall_all == pytest.approx(3 / 5)
    assert s.overlap_pct == pytest.approx(100 * (1 + 0.5 + 1) / 3)  # 83.33
    assert s.mean_iou == pytest.approx((1 + 1 / 3 + 0.625) / 3)  # 0.6528
    # IoUs over all GT frames [1, 1/3, .625, 0, 1]; fraction > t for t = 0, .05, ..., 1:
    # t in {0,...,.3} (7 values): 4/5; t in {.35..., .6} (6): 3/5; t in {.65..., .95} (7): 2/5; t=1: 0
    assert s.success_auc == pytest.approx((7 * 0.8 + 6 * 0.6 + 7 * 0.4) / 21)  # 0.5714
    assert s.centre_error_px == pytest.approx((0 + 5 + 3 + 17.5 * math.sqrt(2) + 0) / 5)
    assert s.precision_20px == pytest.approx(4 / 5)  # only f3 (24.7 px) is beyond 20 px


def test_missing_box_is_a_loss_and_absent_gt_frames_are_skipped() -> None:
    gt = np.array([[0, 0, 10, 10], NAN4, [0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], dtype=float)
    trk = np.array([[0, 0, 10, 10], [90, 90, 5, 5], [0, 0, 5, 10], NAN4, [0, 0, 10, 10]], dtype=float)
    s = score_single_target(gt, trk)
    # GT frames {0,2,3,4}; f1 skipped (box there ignored); f3 has no box -> drift at f3.
    assert s.tracked_frames == 2 and s.n_frames == 5
    assert s.recall == pytest.approx(2 / 4)
    assert s.overlap_pct == pytest.approx(100 * (1 + 0.5) / 2)  # f2: ∩ 50 / |gt| 100
    assert s.centre_error_px == pytest.approx((0 + 2.5 + 0) / 3)  # f0, f2, f4 have boxes


def _auto_case() -> tuple[np.ndarray, np.ndarray]:
    gt = np.array([[10, 10, 10, 10]] * 6, dtype=float)
    rows = np.array(
        [
            [0, 7, 40, 40, 10, 10],  # f0: decoy, IoU 0 -> no initialisation yet
            [1, 7, 12, 10, 10, 10],  # f1: IoU 80/120 = .667 >= .3 ...
            [1, 3, 10, 10, 10, 10],  # f1: ... but id 3 has IoU 1 -> target 3, init_frames 1
            [2, 3, 10, 10, 10, 10],  # f2: ∩/|gt| 1, IoU 1
            [3, 3, 15, 10, 10, 10],  # f3: ∩ 50 -> .5, IoU 50/150
            [4, 9, 10, 10, 10, 10],  # f4: perfect box but id 9: id change -> drift
            [5, 3, 10, 10, 10, 10],  # f5: id 3 back, after drift: not counted
        ],
        dtype=float,
    )
    return gt, rows


def test_auto_initialised_delay_and_id_change_is_drift() -> None:
    gt, rows = _auto_case()
    assert select_target(gt, rows) == (3, 1)
    s = score_auto_initialised(gt, rows)
    assert (s.target_id, s.init_frames, s.tracked_frames) == (3, 1, 3)
    assert s.recall == pytest.approx(3 / 5)  # tracked f1..f3 of GT frames f1..f5
    assert s.recall_all == pytest.approx(3 / 6)  # of all six GT frames
    assert s.overlap_pct == pytest.approx(100 * (1 + 1 + 0.5) / 3)
    assert s.mean_iou == pytest.approx((1 + 1 + 1 / 3) / 3)
    # OTB metrics over all 6 frames, id 3 only, nothing before init: IoUs [0, 1, 1, 1/3, 0, 1]
    assert s.success_auc == pytest.approx((7 * 4 + 13 * 3) / 6 / 21)


def test_target_selection_frame_order_beats_iou_and_threshold_is_configurable() -> None:
    gt = np.array([[0, 0, 10, 10]] * 2, dtype=float)
    rows = np.array([[0, 1, 5, 0, 10, 10], [1, 2, 0, 0, 10, 10]], dtype=float)  # f0 id1 IoU 1/3
    assert select_target(gt, rows, min_iou=0.3) == (1, 0)
    assert select_target(gt, rows, min_iou=0.5) == (2, 1)
    never = score_auto_initialised(gt, rows[:1], min_iou=0.5)
    assert never.init_frames is None and never.target_id is None
    assert never.recall == 0 and never.recall_all == 0 and math.isnan(never.overlap_pct)
    assert never.as_dict()["overlap_pct"] is None


def test_ground_truth_against_itself_is_perfect() -> None:
    rng = np.random.default_rng(0)
    gt = np.column_stack([rng.uniform(0, 600, (50, 2)), rng.uniform(5, 80, (50, 2))])
    s = score_single_target(gt, gt)
    assert (s.recall, s.recall_all, s.tracked_frames) == (1.0, 1.0, 50)
    assert s.overlap_pct == pytest.approx(100) and s.mean_iou == pytest.approx(1)
    # OTB's "IoU > t" is false at t = 1, so a perfect tracker scores 20/21.
    assert s.success_auc == pytest.approx(20 / 21) and s.centre_error_px == 0
    rows = np.column_stack([np.arange(50), np.full(50, 4), gt])
    assert score_auto_initialised(gt, rows).as_dict() == {**s.as_dict(), "target_id": 4}


def test_bad_inputs_name_the_argument() -> None:
    gt = np.zeros((3, 4)) + 1
    with pytest.raises(ValueError, match="track_xywh"):
        score_single_target(gt, np.zeros((2, 4)))
    with pytest.raises(ValueError, match="gt_xywh"):
        score_single_target(np.full((3, 4), np.nan), gt)
    with pytest.raises(ValueError, match="recall"):
        SingleTargetScore(1.5, 1, 1, 1, 0, None, 1, 1, 1, 0, 1)


# --------------------------------------------------------------------------- properties


box = st.tuples(
    st.floats(-50, 50), st.floats(-50, 50), st.floats(0.5, 40), st.floats(0.5, 40)
).map(lambda t: np.array(t, dtype=float))


@given(box, box)
def test_iou_symmetric_bounded_and_overlap_ratios_bounded(a: np.ndarray, b: np.ndarray) -> None:
    ab, ba = iou_matrix(a, b)[0, 0], iou_matrix(b, a)[0, 0]
    # geometry computes widths as (x + w) - x, so IoU may exceed 1 by float rounding (~1e-15)
    assert ab == pytest.approx(ba) and 0 <= ab <= 1 + 1e-12
    assert iou_matrix(a, a)[0, 0] == pytest.approx(1)
    r_d, r_t = overlap_ratios(a, b)
    assert 0 <= r_d[0, 0] <= 1 + 1e-12 and 0 <= r_t[0, 0] <= 1 + 1e-12
    assert ab <= min(r_d[0, 0], r_t[0, 0]) + 1e-12  # IoU never exceeds either overlap ratio


def _reference(gt: np.ndarray, trk: np.ndarray) -> tuple[float, float, int]:
    """Plain loop of the paper's definitions (hand-initialised): recall, overlap %, tracked."""
    tracked, ratios, n_gt = 0, [], 0
    drifted = False
    for g, t in zip(gt, trk):
        if np.isnan(g).any():
            continue
        n_gt += 1
        if drifted:
            continue
        inter = 0.0 if np.isnan(t).any() else float(intersection_area(t, g)[0, 0])
        if inter <= 0:
            drifted = True
            continue
        tracked += 1
        ratios.append(inter / float(box_area(g)))
    return tracked / n_gt, (100 * float(np.mean(ratios)) if ratios else math.nan), tracked


frames = st.lists(st.tuples(box, st.one_of(box, st.none()), st.booleans()), min_size=1, max_size=25)


@settings(max_examples=200)
@given(frames)
def test_recall_and_overlap_match_plain_reference(seq: list) -> None:
    gt = np.array([g if keep else NAN4 for g, _, keep in seq], dtype=float)
    trk = np.array([NAN4 if t is None else t for _, t, _ in seq], dtype=float)
    if np.isnan(gt).all():
        return
    s = score_single_target(gt, trk)  # its __post_init__ checks every range
    recall, overlap, tracked = _reference(gt, trk)
    assert s.recall == pytest.approx(recall) and s.tracked_frames == tracked
    assert (math.isnan(s.overlap_pct) and math.isnan(overlap)) or s.overlap_pct == pytest.approx(overlap)
    if tracked:
        assert 100 * s.mean_iou <= s.overlap_pct + 1e-9
    assert json.dumps(s.as_dict(), allow_nan=False)


# --------------------------------------------------------------------------- multi target


def _rows(*r: tuple) -> np.ndarray:
    return np.array(r, dtype=float)


def test_mot_hand_computed() -> None:
    gt = _rows(*[(f, i, x, 0, 10, 10, 1) for f in (1, 2, 3) for i, x in ((1, 0), (2, 50))])
    trk = _rows(
        (1, 11, 0, 0, 10, 10), (1, 12, 52, 0, 10, 10),  # f1: both matched, IoUs 1 and 80/120
        (2, 11, 0, 0, 10, 10), (2, 13, 100, 100, 10, 10),  # f2: gt 2 missed, 13 is a false positive
        (3, 11, 0, 0, 10, 10), (3, 14, 50, 0, 10, 10),  # f3: gt 2 now matched to 14: id switch
    )
    m = mot_metrics(gt, trk)
    # 6 GT boxes, TP 5, FN 1, FP 1, IDSW 1 -> MOTA = 1 - 3/6
    assert m.mota == pytest.approx(0.5)
    assert m.motp == pytest.approx((4 + 80 / 120) / 5)
    assert m.precision == pytest.approx(5 / 6) and m.recall == pytest.approx(5 / 6)
    # identities: 1<->11 for 3 frames, 2<->12 or 2<->14 for 1 -> IDTP 4, IDF1 = 2*4/(6+6)
    assert m.idf1 == pytest.approx(8 / 12)
    assert (m.id_switches, m.fragmentations, m.num_frames, m.num_gt_ids) == (1, 1, 3, 2)
    assert (m.mostly_tracked, m.mostly_lost) == (1, 0)  # gt 2 tracked 2/3 < 80 %


def test_mot_gt_frames_without_tracks_are_misses() -> None:
    gt = _rows((1, 1, 0, 0, 10, 10), (2, 1, 0, 0, 10, 10))
    m = mot_metrics(gt, _rows((1, 5, 0, 0, 10, 10)))
    assert m.num_frames == 2 and m.mota == pytest.approx(0.5) and m.recall == pytest.approx(0.5)


def test_mot_track_frames_without_gt_are_false_positives() -> None:
    gt = _rows((1, 1, 0, 0, 10, 10))
    m = mot_metrics(gt, _rows((1, 5, 0, 0, 10, 10), (2, 5, 0, 0, 10, 10)))
    assert m.num_frames == 2 and m.mota == pytest.approx(0.0) and m.precision == pytest.approx(0.5)


def test_mot_conf_zero_gt_is_ignored_not_missed_and_tracks_on_it_are_not_fp() -> None:
    gt = _rows((1, 1, 0, 0, 10, 10, 1), (1, 2, 2, 0, 10, 10, 0), (1, 3, 80, 0, 10, 10, 0))
    trk = _rows(
        (1, 11, 0.5, 0, 10, 10),  # IoU .905 with counted 1, .739 with ignored 2 -> kept, TP
        (1, 12, 2, 0, 10, 10),  # IoU 1 with ignored 2, .667 with counted 1 -> dropped
        (1, 13, 80, 0, 10, 10),  # on ignored 3 -> dropped
    )
    m = mot_metrics(gt, trk)
    # Counting them would give FP 2 (MOTA -1); dropping every track touching an ignored box
    # at IoU >= .5 would drop 11 too (MOTA 0).
    assert (m.mota, m.precision, m.recall, m.num_gt_ids) == (1.0, 1.0, 1.0, 1)


def test_mot_against_itself_is_perfect_and_json_safe() -> None:
    rng = np.random.default_rng(1)
    gt = _rows(*[(f, i, 100 * i + 3 * f, rng.uniform(0, 50), 20, 30, 1) for f in range(1, 30) for i in range(4)])
    m = mot_metrics(gt, gt[:, :6])
    assert (m.mota, m.idf1, m.id_switches, m.mostly_tracked) == (1.0, 1.0, 0, 4)
    assert m.motp == pytest.approx(1.0)  # a mean of IoUs: 1 up to rounding
    d = m.as_dict()
    assert set(d) == set(MotScore.__slots__) and json.dumps(d, allow_nan=False)
    assert all(type(v) in (int, float) for v in d.values())


def test_mot_undefined_metrics_are_nan_and_duplicates_rejected() -> None:
    m = mot_metrics(_rows((1, 1, 0, 0, 0.0, 0, 0)), _rows((1, 5, 50, 50, 10, 10)))
    assert math.isnan(m.mota) and math.isnan(m.recall) and math.isnan(m.motp)
    assert m.as_dict()["mota"] is None
    with pytest.raises(ValueError, match="id 1 appears more than once in frame 2"):
        mot_metrics(_rows((2, 1, 0, 0, 1, 1), (2, 1, 5, 5, 1, 1)), _rows((2, 1, 0, 0, 1, 1)))
