"""The detection benchmark: its scoring rules on hand-made boxes, and the CLI end to end."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.detect import (
    FP_CAUSES,
    MISS_CAUSES,
    MatchCounts,
    STRICT_IOU,
    eligible_mask,
    error_causes,
    fast_pan_mask,
    homography_error_px,
    match_frame,
    target_coverage,
)

ROOT = Path(__file__).resolve().parent.parent


def test_match_frame_counts_by_hand() -> None:
    gt = np.array([
        (0.0, 0.0, 10.0, 10.0),  # A: demanded
        (100.0, 100.0, 10.0, 10.0),  # B: demanded, never detected
        (200.0, 200.0, 10.0, 10.0),  # C: not demanded (parked, say)
    ])
    eligible = np.array([True, True, False])
    det = np.array([
        (1.0, 1.0, 10.0, 10.0),  # on A, IoU 81/119 = 0.68
        (0.0, 0.0, 10.0, 10.0),  # on A, IoU 1: wins A, so the first is a second box -> FP
        (201.0, 201.0, 10.0, 10.0),  # on C only -> ignored
        (400.0, 400.0, 10.0, 10.0),  # on nothing -> FP
    ])
    m = match_frame(det, gt, eligible)
    assert m == MatchCounts(tp=1, fp=2, fn=1, ignored=1)
    assert m.precision == pytest.approx(1 / 3) and m.recall == pytest.approx(1 / 2)


def test_match_threshold_is_inclusive_and_demanded_vehicles_go_first() -> None:
    a = np.array([(0.0, 0.0, 10.0, 10.0)])
    # Shifted 5 px: intersection 50, union 150, IoU 1/3 >= 0.3. Shifted 6 px: 40/160 = 0.25.
    assert match_frame(np.array([(5.0, 0.0, 10.0, 10.0)]), a, [True]) == MatchCounts(1, 0, 0, 0)
    assert match_frame(np.array([(6.0, 0.0, 10.0, 10.0)]), a, [True]) == MatchCounts(0, 1, 1, 0)
    # At the tracking benchmarks' IoU the 1/3 box is a false positive and a miss; 3 px off
    # (70/130 = 0.54) still fits.
    assert match_frame(np.array([(5.0, 0.0, 10.0, 10.0)]), a, [True], STRICT_IOU) == MatchCounts(0, 1, 1, 0)
    assert match_frame(np.array([(3.0, 0.0, 10.0, 10.0)]), a, [True], STRICT_IOU) == MatchCounts(1, 0, 0, 0)
    # A box on an excused vehicle (IoU 1) that also overlaps a demanded one (IoU 1/3) serves
    # the demanded one.
    gt = np.array([(0.0, 0.0, 10.0, 10.0), (5.0, 0.0, 10.0, 10.0)])
    straddle = np.array([(5.0, 0.0, 10.0, 10.0)])
    assert match_frame(straddle, gt, [True, False]) == MatchCounts(1, 0, 0, 0)
    # Nothing demanded and nothing detected: precision and recall are undefined, not 0 or 1.
    empty = match_frame(np.zeros((0, 4)), gt, [False, False])
    assert empty == MatchCounts() and np.isnan(empty.precision) and np.isnan(empty.recall)
    with pytest.raises(ValueError, match="eligible"):
        match_frame(straddle, gt, [True])


def _cause_frame() -> dict:
    """One frame with a vehicle missed for each cause, and a false positive for each."""
    row = lambda x, y=0.0, w=20.0: (x, y, w, 10.0)  # noqa: E731
    gt = [row(0), row(100), row(104), row(200), row(300), row(322), row(400), row(500), row(600), row(700),
          row(800), row(900),  # demanded: 0 found, the rest missed (below)
          row(0, 100), row(22, 100), row(100, 100), row(200, 100)]  # not demanded
    eligible = [True] * 12 + [False] * 4
    det = [row(0), row(102),  # on 0; one box on 100 and 104 (IoU 2/3 with each): one is taken
           row(1),  # a second box on 0
           (-5.0, 95.0, 52.0, 20.0),  # on two vehicles, IoU 0.19 with each
           row(100, 100, 5.0),  # a part of one, IoU 0.25
           row(212, 100),  # overlapping one by 0.4 of its box, IoU 0.25
           row(500, 300)]  # on nothing
    blobs = [row(200),  # 200: a blob with IoU 1, not confirmed
             (295.0, -5.0, 52.0, 20.0),  # 300 and 322 in one blob, IoU 0.19 with each
             row(400, 0, 5.0),  # a fragment of 400, IoU 0.25
             row(512)]  # misfit on 500: IoU 0.25, 0.4 of it on the vehicle
    corners = [(605, 2), (610, 5), (615, 8),  # 3 outliers on 600: enough for DBSCAN, no blob
               (705, 5), (710, 5),  # 1 outlier and 1 inlier on 700
               (805, 5), (810, 5)]  # inliers only on 800; nothing on 900
    outlier = [True, True, True, True, False, False, False]
    return dict(det_xywh_px=np.array(det), blob_xywh_px=np.array(blobs), corners_px=np.array(corners, float),
                outlier_mask=np.array(outlier), gt_xywh_px=np.array(gt), in_view=np.ones(len(gt), bool),
                eligible=np.array(eligible), min_points=3)


def test_error_causes_name_each_miss_and_false_positive() -> None:
    f = _cause_frame()
    miss, fp = error_causes(**f)
    assert list(miss) == list(MISS_CAUSES) and list(fp) == list(FP_CAUSES)
    assert miss == dict(taken=1, unconfirmed=1, merged=2, fragment=1, misfit=1, unclustered=1, few_outliers=1,
                        inliers_only=1, no_corners=1, no_estimate=0)
    assert fp == dict(duplicate=1, merged=1, part=1, misfit=1, background=1)
    # They split match_frame's misses and false positives exactly.
    m = match_frame(f["det_xywh_px"], f["gt_xywh_px"], f["eligible"])
    assert (sum(miss.values()), sum(fp.values())) == (m.fn, m.fp) == (10, 5)
    # Without a motion estimate the vehicles no blob touches have no corners to judge.
    miss, _ = error_causes(**{**f, "corners_px": None, "outlier_mask": None})
    assert miss["no_estimate"] == 4 and miss["unclustered"] == miss["few_outliers"] == miss["no_corners"] == 0
    # A blob on two vehicles that are not both in view is not a merge: a misfit.
    gone = np.ones(16, bool)
    gone[5] = False
    miss, _ = error_causes(**{**f, "in_view": gone, "eligible": f["eligible"] & gone})
    assert miss["merged"] == 0 and miss["misfit"] == 2


def test_counts_add_up_over_frames() -> None:
    total = MatchCounts(1, 2, 3, 4) + MatchCounts(4, 3, 2, 1)
    assert total == MatchCounts(5, 5, 5, 5) and total.precision == 0.5 and total.recall == 0.5
    with pytest.raises(ValueError, match="MatchCounts.fp"):
        MatchCounts(fp=-1)


def test_eligible_vehicles_are_moving_visible_and_big_enough() -> None:
    boxes = np.array([(0, 0, 20, 10), (0, 0, 20, 5.9), (0, 0, 20, 10), (0, 0, 20, 10), (0, 0, 0, 0)], float)
    in_view = np.array([True, True, True, True, False])
    moving = np.array([True, True, False, True, True])
    visibility = np.array([0.5, 1.0, 1.0, 0.49, 1.0])
    np.testing.assert_array_equal(eligible_mask(boxes, in_view, moving, visibility), [True, False, False, False, False])


def test_homography_error_and_failures_as_identity() -> None:
    shift = np.array([[1.0, 0.0, 3.0], [0.0, 1.0, 4.0], [0.0, 0.0, 1.0]])
    assert homography_error_px(shift, shift, (640, 480)) == pytest.approx(0.0)
    assert homography_error_px(np.eye(3), shift, (640, 480)) == pytest.approx(5.0)
    assert homography_error_px(None, shift, (640, 480)) == pytest.approx(5.0)


def test_fast_pan_mask_takes_the_largest_motions() -> None:
    motion = np.array([1.0, 5.0, 3.0, 2.0])
    np.testing.assert_array_equal(fast_pan_mask(motion, 0.5), [False, True, True, False])
    np.testing.assert_array_equal(fast_pan_mask(motion, 0.05), [False, True, False, False])  # at least one


def test_target_coverage_skips_the_first_frames_and_absent_targets() -> None:
    gt = np.array([(0.0, 0.0, 10.0, 10.0)] * 4 + [(np.nan,) * 4, (0.0, 0.0, 10.0, 10.0)])
    on, off = (0.0, 0.0, 10.0, 10.0), (300.0, 300.0, 10.0, 10.0)
    dets = [np.array([on])] * 2 + [np.array([on, off]), np.array([off]), np.array([on]), np.zeros((0, 4))]
    coverage, others, n = target_coverage(dets, gt, skip=2)
    # Scored: frames 2 (covered, 1 other), 3 (missed, 1 other) and 5 (missed, none); 4 has no target.
    assert n == 3 and coverage == pytest.approx(1 / 3) and others == pytest.approx(2 / 3)


def test_cli_json_on_a_short_run() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "bench.detect", "--json", "--frames", "40", "--scenarios", "pan-convoy", "--no-real"]
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "not updated" in out.stderr and "pan-convoy" in out.stderr  # progress and the docs notice
    res = json.loads(out.stdout)
    assert list(res) == ["pan-convoy"]
    r = res["pan-convoy"]
    assert r["n_frames"] == 40
    for key in ("precision", "recall", "precision_iou50", "recall_iou50"):
        # No vehicle is in view in the first 40 frames of pan-convoy: undefined, not invented.
        assert key in r and (r[key] is None if r["tp"] + r["fp"] + r["fn"] == 0 else 0 <= r[key] <= 1)
    for key in ("h_err_px", "h_err_prior_px", "h_err_fast_px", "h_err_fast_prior_px"):
        assert 0 <= r[key] < 1.0, key  # the motion is estimated to well under a pixel here
    assert 0 <= r["h_fail_rate"] <= 1 and 0 <= r["h_fail_rate_prior"] <= 1
    # The lower-frame-rate runs: every s-th of the 40 frames, so 39 // s pairs, each s times the pan.
    steps = r["frame_steps"]
    assert list(steps) == ["2", "4", "6"] and [v["n_pairs"] for v in steps.values()] == [19, 9, 6]
    motion = [v["fast_motion_px"] for v in steps.values()]
    assert motion == sorted(motion) and motion[0] > 0
    for v in steps.values():
        assert 0 <= v["h_err_fast_px"] < 1.0 and 0 <= v["h_err_fast_prior_px"] < 1.0  # slow here: both converge
    assert 0 < r["ms_motion"] <= r["ms_per_frame"] < 200
    assert set(r["miss_causes"]) == set(MISS_CAUSES) and sum(r["miss_causes"].values()) == r["fn"]
    assert set(r["fp_causes"]) == set(FP_CAUSES) and sum(r["fp_causes"].values()) == r["fp"]


def test_cli_refuses_unknown_scenarios() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-m", "bench.detect", "--scenarios", "nowhere", "--no-real"],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "nowhere" in out.stderr
