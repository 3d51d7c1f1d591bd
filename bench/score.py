"""Score tracker output against ground truth: ``python -m bench.score --gt GT --tracks T.csv``.

* ``vivid`` / ``uav123`` GT (one target, ``x,y,w,h`` per line): the tracks file is
  MOTChallenge tracks from an automatically initialised tracker; GT line k is tracks frame k
  (VIVID line 1 = video frame 0 = MOT frame 1; UAV123 line k = image k = MOT frame k). The
  target track is chosen by ``tracking.evaluation.select_target`` with ``--iou-threshold``
  (default 0.3) and scored with the paper's recall/overlap and OTB metrics.
* ``mot`` GT: CLEAR-MOT/IDF1 with matches at IoU >= ``--iou-threshold`` (default 0.5).

The format is detected from the GT file when not given (see ``bench.datasets.detect_format``;
4 columns default to vivid). ``--scale`` multiplies the GT boxes, e.g. 0.75 to score VIVID's
640x480 ground truth in the mp4's 480x360 pixels. Bad input prints one line on stderr and
exits 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from bench.datasets import (
    DatasetError,
    detect_format,
    read_mot,
    read_uav123_groundtruth,
    read_vivid_groundtruth,
)
from tracking.evaluation import DEFAULT_INIT_IOU, DEFAULT_MOT_IOU, mot_metrics, score_auto_initialised

FORMATS = ("vivid", "uav123", "mot")


def score_files(
    gt_path: Path,
    tracks_path: Path,
    fmt: str | None = None,
    scale: float = 1.0,
    iou_threshold: float | None = None,
) -> dict[str, float | int | str | None]:
    """Score one tracks file; returns ``{"format": ..., **score.as_dict()}`` (strict-JSON safe).

    Raises :class:`DatasetError` for unreadable files and ``ValueError`` for bad arguments.
    """
    fmt = detect_format(gt_path) if fmt is None else fmt
    if fmt not in FORMATS:
        raise ValueError(f"format: expected one of {FORMATS}, got {fmt!r}")
    if not scale > 0:
        raise ValueError(f"scale: expected a value > 0, got {scale!r}")
    tracks = read_mot(tracks_path).rows()[:, :6]
    if fmt == "mot":
        gt = read_mot(gt_path).rows()
        gt[:, 2:6] *= scale
        thr = DEFAULT_MOT_IOU if iou_threshold is None else iou_threshold
        score = mot_metrics(gt, tracks, thr)
    else:
        gt_xywh = read_vivid_groundtruth(gt_path) if fmt == "vivid" else read_uav123_groundtruth(gt_path)
        tracks[:, 0] -= 1  # MOT frame k -> GT row k-1
        thr = DEFAULT_INIT_IOU if iou_threshold is None else iou_threshold
        score = score_auto_initialised(gt_xywh * scale, tracks, thr)
    return {"format": fmt, **score.as_dict()}


def _table(result: dict) -> str:
    width = max(map(len, result))

    def fmt(v: object) -> str:
        if v is None:
            return "n/a"
        if isinstance(v, float):
            return f"{v:.4f}"
        return str(v)

    return "\n".join(f"{k:<{width}}  {fmt(v)}" for k, v in result.items())


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.score", description=__doc__.split("\n\n")[0])
    p.add_argument("--gt", required=True, type=Path, help="ground-truth file")
    p.add_argument("--tracks", required=True, type=Path, help="MOTChallenge tracks file (1-based frames)")
    p.add_argument("--format", choices=FORMATS, default=None, help="GT format (default: detect)")
    p.add_argument("--scale", type=float, default=1.0, help="multiply GT boxes (0.75: VIVID GT in mp4 pixels)")
    p.add_argument(
        "--iou-threshold", type=float, default=None,
        help=f"single target: IoU to pick the target (default {DEFAULT_INIT_IOU}); "
        f"mot: match IoU (default {DEFAULT_MOT_IOU})",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    try:
        result = score_files(args.gt, args.tracks, args.format, args.scale, args.iou_threshold)
    except (DatasetError, ValueError) as e:
        print(f"bench.score: error: {e}".replace("\n", " "), file=sys.stderr)
        return 2
    print(json.dumps(result, allow_nan=False) if args.json else _table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
