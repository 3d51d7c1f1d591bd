"""The tracker on real footage, where detections come in bursts (VIVID egtest01); skipped,
saying why, without ../shared/data."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bench.datasets import DataNotFoundError, data_root, read_vivid_groundtruth, require_sequence
from companion.sources import open_source
from tracking.evaluation import score_auto_initialised
from tracking.pipeline import Pipeline, PipelineConfig
from tracking.tracker import published

FRAMES = 120


def _egtest01():
    try:
        return require_sequence("vivid/egtest01", root=data_root())
    except DataNotFoundError as e:
        pytest.skip(f"egtest01 is not here: {e}")


@pytest.mark.parametrize("learning", [True, False], ids=["full", "mtd"])
def test_egtest01_car_keeps_its_id_through_its_first_detection_gap(learning: bool) -> None:
    # The car is detected in frames 20-22, then not until 42 (it barely moves against the
    # runway): its track must outlive the gap under one ID, in both configurations. Judging
    # the detection share of young tracks from 20 frames dropped it at frame 40 (recall 0.01).
    seq = _egtest01()
    gt = read_vivid_groundtruth(seq.groundtruth_path)[:FRAMES]
    cv2.setNumThreads(1)
    pipe = Pipeline(PipelineConfig() if learning else PipelineConfig(learning=None))
    rows = []
    with open_source(f"file:{seq.video_path}", resize=(640, 480)) as src:
        for frame in src:
            if frame.index >= FRAMES:
                break
            rows += [[frame.index, t.id, *t.xywh_px] for t in published(pipe.step(frame).tracks)]
    score = score_auto_initialised(gt, np.array(rows, float).reshape(-1, 6))
    assert score.init_frames is not None and score.init_frames <= 30, score
    assert score.recall == 1.0, score
    assert score.mean_iou >= 0.4, score  # coasting through the gap, the box drifts (0.49 here)
