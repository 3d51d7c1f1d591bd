"""Benchmark of moving-target detection: ``python -m bench.detect``.

``python -m bench.detect [--json] [--scenarios a,b] [--frames N] [--seed S] [--no-real] [--data DIR]``

Every simulated scenario is rendered once and each frame is fed to two pipelines at default
settings: vision only, and with the telemetry homography prior (``confident=True``, as the
companion runs it). Scored, with the definitions written into the report:

* **precision / recall** of the vision-only pipeline's confirmed detections against the moving
  vehicles, per frame, by :func:`match_frame` (IoU >= 0.3, one-to-one; vehicles under
  :data:`MIN_SIDE_PX` a side, under :data:`MIN_VISIBILITY` visible or not moving are not
  demanded, and detections matching only those are ignored); and again at :data:`STRICT_IOU`
  (0.5, the tracking benchmarks'): how well the boxes fit;
* **homography error**: :func:`homography_error_px` of each frame pair's estimate against the
  renderer's exact ground-plane homography, without and with the prior, over all pairs and over
  the fastest-pan pairs (:data:`FAST_PAN_SHARE` of pairs with the largest true image motion);
  a pair without an estimate counts as the identity (what the pipeline then assumes) and the
  failure rate is reported beside it;
* **where recall and precision are lost**: each miss and false positive by the first cause
  that holds (:func:`error_causes`, :data:`MISS_CAUSES`, :data:`FP_CAUSES`), found by going
  back down the detection chain: confirmed boxes, raw blobs, outlier corners, tracked corners;
* **lower frame rates**: the same clip at 1/s of its frame rate (every s-th frame, s in
  :data:`FRAME_STEPS`, through fresh pipelines: pans s times as fast per pair), scored on its
  fastest-pan pairs: where LK's own reach ends and the prior's seed is what converges;
* **ms/frame** per stage: CPU time of the pipeline's thread (``time.thread_time``) with
  ``cv2.setNumThreads(1)``, so the figure is the work done, not other load on the machine;
  rendering is not included.

Real sequences (skipped, saying why, when the data is absent): VIVID egtest01 resized to
640x480 (its ground truth's grid) and UAV123 truck4 at its native 1280x720: **coverage** =
share of frames from frame 5 on where a detection has IoU >= 0.3 with the annotated target,
and the number of other detections per frame (other vehicles move there too, unannotated, so
these are not all false).

Writes the tables to ``docs/benchmarks.md`` (section ``bench.detect``) unless ``--frames``
shortens the runs. Exit status 2 on bad arguments or unreadable data.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from bench.datasets import (
    DataNotFoundError,
    DatasetError,
    data_root,
    read_uav123_groundtruth,
    read_vivid_groundtruth,
    require_uav123,
    require_vivid,
)
from bench.report import BENCHMARKS_MD, provenance, reference_ms, reference_note, write_section
from tracking.config import MotionConfig
from tracking.geometry import apply_homography, iou_matrix, overlap_ratios
from tracking.motion import HomographyPrior
from tracking.pipeline import Pipeline
from tracking.types import Frame

__all__ = [
    "MATCH_IOU",
    "STRICT_IOU",
    "MIN_SIDE_PX",
    "MIN_VISIBILITY",
    "FAST_PAN_SHARE",
    "REAL_SKIP_FRAMES",
    "MatchCounts",
    "eligible_mask",
    "match_frame",
    "MISS_CAUSES",
    "FP_CAUSES",
    "error_causes",
    "homography_error_px",
    "fast_pan_mask",
    "target_coverage",
    "SimResult",
    "RealResult",
    "run_scenario",
    "run_real",
    "render_markdown",
    "main",
]

MATCH_IOU = 0.3
"""IoU for a detection to count as a vehicle (loose: corner hulls are smaller than silhouettes)."""
STRICT_IOU = 0.5
"""The tracking benchmarks' IoU (CLEAR-MOT's): precision and recall there say how well boxes fit."""
MIN_SIDE_PX = 6.0
"""Vehicles with a (clipped) box side under this are too small to demand."""
MIN_VISIBILITY = 0.5
"""Vehicles less visible than this (occluded, or mostly outside the image) are not demanded."""


@dataclass(frozen=True, slots=True)
class MatchCounts:
    """Per-frame (or summed) outcome of matching detections to vehicles.

    ``ignored`` detections matched only vehicles that are not demanded (parked, tiny, mostly
    hidden): they are neither right nor wrong, so they count in neither precision nor recall.
    """

    tp: int = 0
    fp: int = 0
    fn: int = 0
    ignored: int = 0

    def __post_init__(self) -> None:
        for name in ("tp", "fp", "fn", "ignored"):
            if getattr(self, name) < 0:
                raise ValueError(f"MatchCounts.{name} must be >= 0, got {getattr(self, name)}")

    def __add__(self, other: MatchCounts) -> MatchCounts:
        return MatchCounts(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn, self.ignored + other.ignored)

    @property
    def precision(self) -> float:
        """tp / (tp + fp); NaN when nothing was detected."""
        n = self.tp + self.fp
        return self.tp / n if n else float("nan")

    @property
    def recall(self) -> float:
        """tp / (tp + fn); NaN when nothing was to be found."""
        n = self.tp + self.fn
        return self.tp / n if n else float("nan")


def eligible_mask(
    xywh_px: np.ndarray,
    in_view: np.ndarray,
    moving: np.ndarray,
    visibility: np.ndarray,
    min_side_px: float = MIN_SIDE_PX,
    min_visibility: float = MIN_VISIBILITY,
) -> np.ndarray:
    """Vehicles recall demands: in view, moving, at least half visible, sides >= ``min_side_px``."""
    b = np.asarray(xywh_px, float).reshape(-1, 4)
    return (
        np.asarray(in_view, bool)
        & np.asarray(moving, bool)
        & (np.asarray(visibility, float) >= min_visibility)
        & (np.minimum(b[:, 2], b[:, 3]) >= min_side_px)
    )


def match_frame(
    det_xywh_px: np.ndarray, gt_xywh_px: np.ndarray, eligible: np.ndarray, iou_threshold: float = MATCH_IOU
) -> MatchCounts:
    """Score one frame's detections against its vehicles.

    1. Detections and *eligible* vehicles are matched one-to-one maximising the summed IoU of
       pairs with IoU >= ``iou_threshold`` (Hungarian), keeping those pairs: those detections are true
       positives, the eligible vehicles left over false negatives.
    2. Each remaining detection with IoU >= ``iou_threshold`` with some *non-eligible* vehicle
       is ignored; every other remaining detection (including a second detection of an eligible
       vehicle) is a false positive.

    Eligible vehicles are matched first so that a detection straddling a demanded and an
    excused vehicle serves the demanded one.
    """
    m = _match(det_xywh_px, gt_xywh_px, eligible, iou_threshold)
    rest = ~m.det_matched
    return MatchCounts(int(m.det_matched.sum()), int(np.count_nonzero(rest & ~m.excused)),
                       int(np.count_nonzero(m.eligible & ~m.gt_matched)), int(np.count_nonzero(rest & m.excused)))


@dataclass(frozen=True, slots=True)
class _Matching:
    """:func:`match_frame`'s pairing: which detections and vehicles it matched, and which
    left-over detections are excused (IoU >= the threshold with a vehicle not demanded)."""

    iou: np.ndarray  # (detections, vehicles)
    eligible: np.ndarray
    det_matched: np.ndarray
    gt_matched: np.ndarray
    excused: np.ndarray


def _match(det_xywh_px: np.ndarray, gt_xywh_px: np.ndarray, eligible: np.ndarray, iou_threshold: float) -> _Matching:
    det = np.asarray(det_xywh_px, float).reshape(-1, 4)
    gt = np.asarray(gt_xywh_px, float).reshape(-1, 4)
    elig = np.asarray(eligible, bool).reshape(-1)
    if len(elig) != len(gt):
        raise ValueError(f"eligible: expected {len(gt)} flags (one per vehicle), got {len(elig)}")
    if not 0 < iou_threshold <= 1:
        raise ValueError(f"iou_threshold: expected a value in (0, 1], got {iou_threshold!r}")
    iou = iou_matrix(det, gt) if len(det) and len(gt) else np.zeros((len(det), len(gt)))
    e_idx = np.flatnonzero(elig)
    det_matched, gt_matched = np.zeros(len(det), bool), np.zeros(len(gt), bool)
    if len(det) and len(e_idx):
        sub = np.where(iou[:, e_idx] >= iou_threshold, iou[:, e_idx], 0.0)  # weak pairs must not steer it
        rows, cols = linear_sum_assignment(sub, maximize=True)
        ok = sub[rows, cols] >= iou_threshold
        det_matched[rows[ok]] = True
        gt_matched[e_idx[cols[ok]]] = True
    excused = np.zeros(len(det), bool)
    if len(det) and (~elig).any():
        excused = (iou[:, ~elig] >= iou_threshold).any(axis=1)
    return _Matching(iou, elig, det_matched, gt_matched, excused)


MISS_CAUSES = ("taken", "unconfirmed", "merged", "fragment", "misfit", "unclustered", "few_outliers", "inliers_only",
               "no_corners", "no_estimate")
"""Why a demanded vehicle was missed, in the order :func:`error_causes` tests them (first that holds):

* ``taken``: a confirmed detection has IoU >= the threshold with it, but was matched to another vehicle;
* ``unconfirmed``: a raw blob (this frame's cluster) has, and persistency has not confirmed it yet;
* ``merged``: a blob covers half of it and half of another vehicle in view (one box on two);
* ``fragment``: a blob lies at least half on it, too small for the threshold (a part of it);
* ``misfit``: a blob overlaps it otherwise (a box shifted or spread onto the ground);
* ``unclustered``: no blob overlaps it, though at least DBSCAN's min points outlier corners lie on it
  (left as noise, or their cluster was filtered: border, size);
* ``few_outliers``: fewer outlier corners than that lie on it (but some);
* ``inliers_only``: corners were tracked on it, none an outlier: its motion was not told from the ground's;
* ``no_corners``: no corner was tracked on it (too bland or small for FAST and the bucketing);
* ``no_estimate``: the frame has no motion estimate (the first frame, or motion compensation failed).
"""

FP_CAUSES = ("duplicate", "merged", "part", "misfit", "background")
"""Why a detection was a false positive (first that holds): ``duplicate``, IoU >= the threshold with a
demanded vehicle that another detection matched (a second box on it); ``merged``, it covers half of
two or more vehicles in view; ``part``, at least half of it lies on one vehicle; ``misfit``, it overlaps
a vehicle otherwise; ``background``, it overlaps none (parallax, a shadow, noise)."""


def error_causes(
    det_xywh_px: np.ndarray,
    blob_xywh_px: np.ndarray,
    corners_px: np.ndarray | None,
    outlier_mask: np.ndarray | None,
    gt_xywh_px: np.ndarray,
    in_view: np.ndarray,
    eligible: np.ndarray,
    min_points: int,
    iou_threshold: float = MATCH_IOU,
) -> tuple[dict[str, int], dict[str, int]]:
    """One frame's misses by :data:`MISS_CAUSES` and false positives by :data:`FP_CAUSES`.

    Scores the same pairing as :func:`match_frame` (so the counts add up to its ``fn`` and
    ``fp``), then asks of each miss how far down the detection chain it got: the tracked
    corners (``corners_px``, None without a motion estimate) and which of them were
    outliers, the raw ``blob_xywh_px`` and the confirmed ``det_xywh_px``.
    """
    m = _match(det_xywh_px, gt_xywh_px, eligible, iou_threshold)
    gt = np.asarray(gt_xywh_px, float).reshape(-1, 4)
    view = np.asarray(in_view, bool).reshape(-1)
    blobs = np.asarray(blob_xywh_px, float).reshape(-1, 4)
    miss = dict.fromkeys(MISS_CAUSES, 0)
    fp = dict.fromkeys(FP_CAUSES, 0)
    blob_iou = iou_matrix(blobs, gt) if len(blobs) and len(gt) else np.zeros((len(blobs), len(gt)))
    # (blobs, vehicles): the share of each vehicle each blob covers, and of each blob on each vehicle.
    blob_cov, on_vehicle = overlap_ratios(gt, blobs)
    covers = blob_cov[:, view] >= 0.5
    blob_merged = covers.sum(axis=1) >= 2
    if corners_px is not None:
        pts = np.asarray(corners_px, float).reshape(-1, 2)
        out = np.asarray(outlier_mask, bool).reshape(-1)
    for v in np.flatnonzero(m.eligible & ~m.gt_matched):
        if (m.iou[:, v] >= iou_threshold).any():
            cause = "taken"
        elif (blob_iou[:, v] >= iou_threshold).any():
            cause = "unconfirmed"
        elif (blob_merged & (blob_cov[:, v] >= 0.5)).any():
            cause = "merged"
        elif (on_vehicle[:, v] >= 0.5).any():
            cause = "fragment"
        elif (blob_cov[:, v] > 0).any():
            cause = "misfit"
        elif corners_px is None:
            cause = "no_estimate"
        else:
            x, y, w, h = gt[v]
            inside = (pts[:, 0] >= x) & (pts[:, 0] <= x + w) & (pts[:, 1] >= y) & (pts[:, 1] <= y + h)
            n_out = int(np.count_nonzero(inside & out))
            cause = ("unclustered" if n_out >= min_points else "few_outliers" if n_out else
                     "inliers_only" if inside.any() else "no_corners")
        miss[cause] += 1
    det_cov, det_on = overlap_ratios(gt, det_xywh_px)
    taken = m.eligible & m.gt_matched
    for d in np.flatnonzero(~m.det_matched & ~m.excused):
        if (m.iou[d, taken] >= iou_threshold).any():
            cause = "duplicate"
        elif np.count_nonzero(det_cov[d, view] >= 0.5) >= 2:
            cause = "merged"
        elif (det_on[d] >= 0.5).any():
            cause = "part"
        elif (det_cov[d] > 0).any():
            cause = "misfit"
        else:
            cause = "background"
        fp[cause] += 1
    return miss, fp


def homography_error_px(
    h_est: np.ndarray | None, h_true: np.ndarray, image_size: tuple[int, int], grid: tuple[int, int] = (9, 7)
) -> float:
    """Mean distance (px) between where ``h_est`` and ``h_true`` send a grid over a (w, h) image.

    ``h_est`` None counts as the identity: with no estimate the pipeline leaves its boxes where
    they were, i.e. it assumes no motion, so the error is the true image motion itself.
    """
    w, h = image_size
    gx, gy = np.meshgrid(np.linspace(0.0, w, grid[0]), np.linspace(0.0, h, grid[1]))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    est = pts if h_est is None else apply_homography(h_est, pts)
    d = np.linalg.norm(est - apply_homography(h_true, pts), axis=1)
    return float(np.mean(d)) if np.all(np.isfinite(d)) else float("inf")


FAST_PAN_SHARE = 0.05
"""Share of frame pairs, those with the largest true image motion, scored as the fastest pans."""
FRAME_STEPS = (2, 4, 6)
"""Lower-frame-rate runs: every s-th frame, so each pair's pan is s times the clip's."""
REAL_SKIP_FRAMES = 5
"""Real sequences are scored from this frame on: persistency needs a few frames to confirm."""
VIVID_SIZE = (640, 480)
"""egtest01 is resized to its ground truth's grid (the paper's frame size)."""


def fast_pan_mask(true_motion_px: np.ndarray, share: float = FAST_PAN_SHARE) -> np.ndarray:
    """The ``ceil(share · n)`` pairs (at least one) with the largest true image motion."""
    m = np.asarray(true_motion_px, float).reshape(-1)
    if not 0 < share <= 1:
        raise ValueError(f"share: expected a value in (0, 1], got {share!r}")
    mask = np.zeros(len(m), bool)
    if len(m):
        mask[np.argsort(-m, kind="stable")[: max(1, math.ceil(share * len(m)))]] = True
    return mask


def target_coverage(
    det_xywh_px: Sequence[np.ndarray], gt_xywh_px: np.ndarray, skip: int = REAL_SKIP_FRAMES, iou_threshold: float = MATCH_IOU
) -> tuple[float, float, int]:
    """``(coverage, other detections per frame, frames scored)`` of one annotated target.

    Frame k (k >= ``skip``, ground truth present: finite, positive size) is covered when some
    detection has IoU >= ``iou_threshold`` with the target; the other detections are all but
    one covering detection. NaN coverage when no frame is scored.
    """
    gt = np.asarray(gt_xywh_px, float).reshape(-1, 4)
    covered, others = [], []
    for k in range(skip, min(len(det_xywh_px), len(gt))):
        g = gt[k]
        if not (np.all(np.isfinite(g)) and g[2] > 0 and g[3] > 0):
            continue
        d = np.asarray(det_xywh_px[k], float).reshape(-1, 4)
        hit = bool(len(d) and iou_matrix(d, g[None]).max() >= iou_threshold)
        covered.append(hit)
        others.append(len(d) - int(hit))
    if not covered:
        return float("nan"), float("nan"), 0
    return float(np.mean(covered)), float(np.mean(others)), len(covered)


def _median_p95(values_ms: Sequence[float]) -> tuple[float, float]:
    v = np.asarray(values_ms, float)
    return (float(np.median(v)), float(np.percentile(v, 95))) if len(v) else (float("nan"), float("nan"))


@dataclass(frozen=True, slots=True)
class _Timing:
    """Median and 95th percentile (ms/frame) of motion, detection and their sum, first frame excluded."""

    motion_ms: tuple[float, float]
    detect_ms: tuple[float, float]
    total_ms: tuple[float, float]

    @classmethod
    def of(cls, rows: Sequence[dict[str, float]]) -> _Timing:
        """From ``StepResult.timings_ms`` rows; total = motion + detect (later stages excluded)."""
        return cls(
            _median_p95([r["motion"] for r in rows]),
            _median_p95([r["detect"] for r in rows]),
            _median_p95([r["motion"] + r["detect"] for r in rows]),
        )


@dataclass(frozen=True, slots=True)
class LowerRateResult:
    """Homography error of the fastest pans of one scenario run at 1/``step`` of its frame rate."""

    step: int
    n_pairs: int
    fast_motion_px: float
    h_err_fast_px: float
    h_err_fast_prior_px: float
    fail_rate_fast: float
    fail_rate_fast_prior: float

    def as_dict(self) -> dict[str, float | int | None]:
        d = {k: getattr(self, k) for k in self.__slots__ if k != "step"}
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


@dataclass(frozen=True, slots=True)
class SimResult:
    """One simulated scenario; ``*_prior`` fields are from the run with the telemetry prior."""

    name: str
    n_frames: int
    counts: MatchCounts
    counts_prior: MatchCounts
    h_err_px: float
    h_err_prior_px: float
    h_err_fast_px: float
    h_err_fast_prior_px: float
    fast_motion_px: float
    h_fail_rate: float
    h_fail_rate_prior: float
    timing: _Timing
    steps: tuple[LowerRateResult, ...] = ()
    miss_causes: dict[str, int] = field(default_factory=dict)  # vision only, by MISS_CAUSES
    fp_causes: dict[str, int] = field(default_factory=dict)  # vision only, by FP_CAUSES
    counts_strict: MatchCounts = field(default_factory=MatchCounts)  # vision only, at STRICT_IOU

    def as_dict(self) -> dict[str, float | int | str | None]:
        d: dict[str, float | int | str | None] = {
            "kind": "simulated",
            "n_frames": self.n_frames,
            "precision": self.counts.precision,
            "recall": self.counts.recall,
            "precision_prior": self.counts_prior.precision,
            "recall_prior": self.counts_prior.recall,
            "precision_iou50": self.counts_strict.precision,
            "recall_iou50": self.counts_strict.recall,
            **{f"{k}": v for k, v in asdict(self.counts).items()},
            "h_err_px": self.h_err_px,
            "h_err_prior_px": self.h_err_prior_px,
            "h_err_fast_px": self.h_err_fast_px,
            "h_err_fast_prior_px": self.h_err_fast_prior_px,
            "fast_motion_px": self.fast_motion_px,
            "h_fail_rate": self.h_fail_rate,
            "h_fail_rate_prior": self.h_fail_rate_prior,
            "ms_per_frame": self.timing.total_ms[0],
            "ms_per_frame_p95": self.timing.total_ms[1],
            "ms_motion": self.timing.motion_ms[0],
            "ms_motion_p95": self.timing.motion_ms[1],
            "ms_detect": self.timing.detect_ms[0],
            "ms_detect_p95": self.timing.detect_ms[1],
        }
        d = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}
        d["frame_steps"] = {str(r.step): r.as_dict() for r in self.steps}
        d["miss_causes"] = dict(self.miss_causes)
        d["fp_causes"] = dict(self.fp_causes)
        return d


@dataclass(frozen=True, slots=True)
class RealResult:
    """One real annotated sequence (vision only: no telemetry)."""

    name: str
    n_frames: int
    size_px: tuple[int, int]
    coverage: float
    others_per_frame: float
    n_scored: int
    h_fail_rate: float
    timing: _Timing

    def as_dict(self) -> dict[str, float | int | str | None]:
        d: dict[str, float | int | str | None] = {
            "kind": "real",
            "n_frames": self.n_frames,
            "size_px": f"{self.size_px[0]}x{self.size_px[1]}",
            "coverage": self.coverage,
            "others_per_frame": self.others_per_frame,
            "n_scored": self.n_scored,
            "h_fail_rate": self.h_fail_rate,
            "ms_per_frame": self.timing.total_ms[0],
            "ms_per_frame_p95": self.timing.total_ms[1],
            "ms_motion": self.timing.motion_ms[0],
            "ms_detect": self.timing.detect_ms[0],
        }
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


ProgressFactory = Callable[[str, int], Callable[[int], None]]


def _no_progress(label: str, total: int) -> Callable[[int], None]:
    return lambda done: None


@dataclass(slots=True)
class _PairScores:
    """Per frame pair: the homography errors of the vision-only and the prior-helped estimates,
    the true motion, and which pairs had no estimate."""

    err: list[float] = field(default_factory=list)
    err_prior: list[float] = field(default_factory=list)
    motion: list[float] = field(default_factory=list)
    fail: list[bool] = field(default_factory=list)
    fail_prior: list[bool] = field(default_factory=list)

    def add(self, plain, helped, h_true: np.ndarray, size: tuple[int, int]) -> None:
        """``plain`` / ``helped``: the two pipelines' step results for the same pair."""
        ha = plain.motion.H if plain.motion else None
        hb = helped.motion.H if helped.motion else None
        self.err.append(homography_error_px(ha, h_true, size))
        self.err_prior.append(homography_error_px(hb, h_true, size))
        self.motion.append(homography_error_px(None, h_true, size))
        self.fail.append(ha is None)
        self.fail_prior.append(hb is None)

    def fast(self) -> np.ndarray:
        return fast_pan_mask(np.array(self.motion))

    def mean(self, key: str, mask: np.ndarray | None = None) -> float:
        a = np.asarray(getattr(self, key), float)
        a = a if mask is None else a[mask]
        return float(np.mean(a)) if len(a) else float("nan")


def run_scenario(name: str, seed: int = 0, max_frames: int | None = None, progress: ProgressFactory = _no_progress) -> SimResult:
    """Render ``name`` once and score both pipelines on it (see the module docstring)."""
    from sitl import scenarios
    from sitl.render import Simulator
    from sitl.telemetry import telemetry_at_frames
    from tracking.prior import homography_prior

    sc = scenarios.build(name, seed=seed)
    if max_frames is not None and max_frames < sc.n_frames:
        sc = scenarios.build(name, seed=seed, n_frames=max_frames)
    sim = Simulator(sc)
    tel = telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    size = (sc.width_px, sc.height_px)
    plain, helped = Pipeline(clock=time.thread_time), Pipeline(clock=time.thread_time)
    counts, counts_prior, counts_strict = MatchCounts(), MatchCounts(), MatchCounts()
    pairs = _PairScores()
    timings: list[dict[str, float]] = []
    miss_causes, fp_causes = dict.fromkeys(MISS_CAUSES, 0), dict.fromkeys(FP_CAUSES, 0)
    min_points = plain.config.detect.min_points
    images: list[np.ndarray] = []  # grey (what the pipeline uses), for the lower-frame-rate runs
    t_ns: list[int] = []
    tick = progress(f"bench.detect: {name}", sc.n_frames)
    for k in range(sc.n_frames):
        f = sim.render(k)
        images.append(cv2.cvtColor(f.image_bgr, cv2.COLOR_BGR2GRAY))
        t_ns.append(f.t_ns)
        frame = Frame(k, f.t_ns, f.image_bgr)
        prior = HomographyPrior(homography_prior(sim.k, r_bc, tel[k - 1], tel[k]), confident=True) if k else None
        a, b = plain.step(frame), helped.step(frame, prior)
        t = f.truth
        elig = eligible_mask(t.xywh_px, t.in_view, t.moving, t.visibility)
        counts = counts + match_frame(a.detections.xywh_px, t.xywh_px, elig)
        counts_strict = counts_strict + match_frame(a.detections.xywh_px, t.xywh_px, elig, STRICT_IOU)
        seen = a.motion is not None and a.motion.H is not None
        miss, fp = error_causes(a.detections.xywh_px, a.blobs.xywh_px, a.motion.points_cur_px if seen else None,
                                a.motion.outlier_mask if seen else None, t.xywh_px, t.in_view, elig, min_points)
        for cause, n in miss.items():
            miss_causes[cause] += n
        for cause, n in fp.items():
            fp_causes[cause] += n
        counts_prior = counts_prior + match_frame(b.detections.xywh_px, t.xywh_px, elig)
        if k:
            pairs.add(a, b, sim.true_frame_homography(k - 1, k), size)
            timings.append(a.timings_ms)
        tick(k + 1)
    fast = pairs.fast()
    steps = tuple(_lower_rate(sim, images, t_ns, tel, r_bc, s) for s in FRAME_STEPS if s < sc.n_frames)
    return SimResult(
        name, sc.n_frames, counts, counts_prior, pairs.mean("err"), pairs.mean("err_prior"),
        pairs.mean("err", fast), pairs.mean("err_prior", fast), pairs.mean("motion", fast), pairs.mean("fail"),
        pairs.mean("fail_prior"), _Timing.of(timings), steps, miss_causes, fp_causes, counts_strict,
    )


def _lower_rate(sim, images: Sequence[np.ndarray], t_ns: Sequence[int], tel, r_bc: np.ndarray, step: int) -> LowerRateResult:
    """Every ``step``-th frame through two fresh pipelines (vision only, with the telemetry prior
    between the frames kept); the homography error over the fastest-pan pairs. Learning is off:
    it does not touch the motion estimate."""
    from tracking.pipeline import PipelineConfig
    from tracking.prior import homography_prior

    cfg = PipelineConfig(learning=None)
    plain, helped = Pipeline(cfg), Pipeline(cfg)
    size = (images[0].shape[1], images[0].shape[0])
    pairs = _PairScores()
    for i, k in enumerate(range(0, len(images), step)):
        frame = Frame(i, t_ns[k], images[k])
        prior = HomographyPrior(homography_prior(sim.k, r_bc, tel[k - step], tel[k]), confident=True) if i else None
        a, b = plain.step(frame), helped.step(frame, prior)
        if i:
            pairs.add(a, b, sim.true_frame_homography(k - step, k), size)
    fast = pairs.fast()
    return LowerRateResult(step, len(pairs.motion), *(pairs.mean(key, fast) for key in (
        "motion", "err", "err_prior", "fail", "fail_prior")))


def _vivid_frames(path: Path) -> tuple[Iterator[np.ndarray], float]:
    """Decoded frames resized to :data:`VIVID_SIZE`, streamed (the whole video is ~1.7 GB), and the fps."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DatasetError(f"{path}: cannot open the video (is OpenCV built with its codec?)")
    fps = cap.get(cv2.CAP_PROP_FPS) or 25.0

    def frames() -> Iterator[np.ndarray]:
        try:
            while True:
                ok, img = cap.read()
                if not ok:
                    return
                yield cv2.resize(img, VIVID_SIZE, interpolation=cv2.INTER_LINEAR)
        finally:
            cap.release()

    return frames(), float(fps)


def _uav123_frames(frames_dir: Path) -> Iterator[np.ndarray]:
    files = sorted(frames_dir.glob("*.jpg"))
    if not files:
        raise DatasetError(f"{frames_dir}: no .jpg frames")

    def frames() -> Iterator[np.ndarray]:
        for p in files:
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                raise DatasetError(f"{p}: cannot read image")
            yield img

    return frames()


def run_real(
    spec: str, root: Path | None = None, max_frames: int | None = None, progress: ProgressFactory = _no_progress
) -> RealResult:
    """``"vivid/egtest01"`` (resized to 640x480) or ``"uav123/truck4"`` (native 1280x720).

    Raises :class:`bench.datasets.DataNotFoundError` when the data is absent.
    """
    kind, _, name = spec.partition("/")
    if kind == "vivid":
        seq = require_vivid(name, root)
        gt = read_vivid_groundtruth(seq.groundtruth_path)
        frames, fps = _vivid_frames(seq.video_path)
    elif kind == "uav123":
        seq_u = require_uav123(name, root)
        gt = read_uav123_groundtruth(seq_u.groundtruth_path)
        frames, fps = _uav123_frames(seq_u.frames_dir), 10.0  # UAV123@10fps
    else:
        raise DatasetError(f"{spec!r}: expected 'vivid/<name>' or 'uav123/<name>'")
    n = len(gt) if max_frames is None else min(len(gt), max_frames)
    pipe = Pipeline(clock=time.thread_time)
    boxes: list[np.ndarray] = []
    timings: list[dict[str, float]] = []
    fail: list[bool] = []
    size = (0, 0)
    tick = progress(f"bench.detect: {name}", n)
    for k, img in zip(range(n), frames):
        size = (img.shape[1], img.shape[0])
        r = pipe.step(Frame(k, int(round(k * 1e9 / fps)), img))
        boxes.append(r.detections.xywh_px)
        if r.motion is not None:
            timings.append(r.timings_ms)
            fail.append(r.motion.H is None)
        tick(k + 1)
    if not boxes:
        raise DatasetError(f"{spec}: no frames")
    coverage, others, n_scored = target_coverage(boxes, gt[:n])
    return RealResult(name, len(boxes), size, coverage, others, n_scored,
                      float(np.mean(fail)) if fail else float("nan"), _Timing.of(timings))


REAL_SEQUENCES = ("vivid/egtest01", "uav123/truck4")

TARGETS_PR = 0.9
TARGET_PRIOR_GAIN = 2.0
TARGET_COVERAGE = 0.8
TARGET_MS = 12.0


def _f(v: float, digits: int = 2) -> str:
    return "—" if not math.isfinite(v) else f"{v:.{digits}f}"


def _pct(v: float) -> str:
    return "—" if not math.isfinite(v) else f"{100 * v:.1f}%"


def _ms(t: tuple[float, float]) -> str:
    return f"{_f(t[0], 1)} / {_f(t[1], 1)}"


def _targets(sims: Sequence[SimResult], reals: Sequence[RealResult]) -> list[str]:
    """One line per target of the issue, saying met or not with the measured figure."""
    lines = []
    for r in sims:
        p, rc = r.counts.precision, r.counts.recall
        ok = p >= TARGETS_PR and rc >= TARGETS_PR
        lines.append(f"- {r.name}: precision and recall >= {TARGETS_PR}: **{'met' if ok else 'not met'}** "
                     f"({_f(p)} / {_f(rc)})")
    for r in sims:
        if r.name == "pan-convoy":
            ratio = r.h_err_fast_prior_px / r.h_err_fast_px if r.h_err_fast_px > 0 else float("nan")
            ok = ratio <= 1 / TARGET_PRIOR_GAIN
            lines.append(f"- pan-convoy: the prior at least halves the fastest-pan homography error: "
                         f"**{'met' if ok else 'not met'}** (vision {_f(r.h_err_fast_px, 3)} px, with the prior "
                         f"{_f(r.h_err_fast_prior_px, 3)} px: ×{_f(ratio)})")
            for s in r.steps:
                ratio = s.h_err_fast_prior_px / s.h_err_fast_px if s.h_err_fast_px > 0 else float("nan")
                lines.append(f"  - at 1/{s.step} of the frame rate (fastest pans {_f(s.fast_motion_px, 1)} px/pair): "
                             f"{'halved' if ratio <= 1 / TARGET_PRIOR_GAIN else 'not halved'} (vision "
                             f"{_f(s.h_err_fast_px, 3)} px, with the prior {_f(s.h_err_fast_prior_px, 3)} px: ×{_f(ratio)})")
    for r in reals:
        if r.name == "egtest01":
            ok = r.coverage >= TARGET_COVERAGE
            lines.append(f"- egtest01: target covered in >= {TARGET_COVERAGE:.0%} of frames after the first "
                         f"{REAL_SKIP_FRAMES}: **{'met' if ok else 'not met'}** ({_pct(r.coverage)})")
    if sims:
        worst = max(r.timing.total_ms[0] for r in sims)
        ok = worst <= TARGET_MS
        lines.append(f"- motion + detection <= {TARGET_MS:.0f} ms/frame at 640x480 on one thread (median, every "
                     f"scenario): **{'met' if ok else 'not met'}** (worst {_f(worst, 1)} ms)")
    return lines


_MISS_HEADS = {
    "taken": "box matched to another", "unconfirmed": "blob not yet confirmed", "merged": "merged with another",
    "fragment": "fragment", "misfit": "misfit box", "unclustered": "outliers not clustered",
    "few_outliers": "< min points outliers", "inliers_only": "inliers only", "no_corners": "no corners",
    "no_estimate": "no estimate",
}
_FP_HEADS = {"duplicate": "second box", "merged": "on two vehicles", "part": "part of one",
             "misfit": "misfit", "background": "background"}


def _share_rows(sims: Sequence[SimResult], of: str, heads: dict[str, str], total: str, label: str) -> list[str]:
    """A table of ``SimResult.<of>`` (counts by cause) as shares of each scenario's ``total``
    (``MatchCounts`` fields summed, e.g. ``"tp+fn"``, in a column headed ``label``)."""
    out = [f"| scenario | {label} | " + " | ".join(heads.values()) + " |",
           "|---|---|" + "---|" * len(heads)]
    for r in sims:
        n = sum(getattr(r.counts, k) for k in total.split("+"))
        causes = getattr(r, of)
        out.append(f"| {r.name} | {n} | "
                   + " | ".join(_pct(causes.get(c, 0) / n if n else float("nan")) for c in heads) + " |")
    return out


def _cause_tables(sims: Sequence[SimResult]) -> list[str]:
    """Where recall and precision are lost (vision only): the misses and false positives of
    the table above by cause, as shares of the demanded vehicle-frames and of the detections."""
    return [
        "**Where recall is lost** (vision only): each miss above by the first cause that holds, going",
        "back down the detection chain (`bench.detect.MISS_CAUSES`): a confirmed box with IoU >= 0.3",
        "matched to another vehicle; a raw blob with IoU >= 0.3 not yet confirmed by persistency; a",
        "blob covering half of it and half of another vehicle (merged); a blob lying half on it, too",
        "small (fragment); a blob overlapping it otherwise (misfit); no blob though DBSCAN's min points",
        "outlier corners lie on it; fewer outlier corners than that; tracked corners on it, none an",
        "outlier (its motion not told from the ground's); no tracked corner on it; no motion estimate",
        "(the first frame). Shares of the demanded vehicle-frames (recall = 1 - their sum).",
        "",
        *_share_rows(sims, "miss_causes", {c: _MISS_HEADS[c] for c in MISS_CAUSES}, "tp+fn", "demanded"),
        "",
        "**Where precision is lost** (vision only): each false positive by the first that holds",
        "(`bench.detect.FP_CAUSES`): IoU >= 0.3 with a vehicle another detection matched (a second",
        "box); covering half of two or more vehicles; lying half on one vehicle (a part, or a box",
        "too small for it); overlapping a vehicle otherwise; overlapping none. Shares of the",
        "detections scored (true and false positives; precision = 1 - their sum).",
        "",
        *_share_rows(sims, "fp_causes", {c: _FP_HEADS[c] for c in FP_CAUSES}, "tp+fp", "detections"),
        "",
    ]


def render_markdown(sims: Sequence[SimResult], reals: Sequence[RealResult], skipped: Sequence[str], command: str,
                    reference: Sequence[float] = ()) -> str:
    """The ``bench.detect`` section of docs/benchmarks.md; ``reference`` is
    :func:`bench.report.reference_ms` measured before and after the runs."""
    out = [
        "## Moving-target detection (`bench.detect`)",
        "",
        provenance(command),
        "",
        "Default settings (`tracking.config`), every frame fed to a vision-only pipeline and, for the",
        "simulated scenarios, to a second one given the telemetry homography prior (`confident=True`).",
        "",
        "- **Precision / recall** (vision only): per frame, confirmed detections are matched one-to-one",
        f"  (Hungarian, IoU >= {MATCH_IOU}) to the vehicles that are demanded: moving (> 0.1 m/s), at least",
        f"  {MIN_VISIBILITY:.0%} visible and at least {MIN_SIDE_PX:.0f} px on each side of their clipped box. The",
        "  unmatched demanded vehicles are misses; a left-over detection overlapping (IoU >= 0.3) a",
        "  vehicle that is not demanded (parked, hidden, tiny) is ignored, any other one is a false",
        "  positive (a second box on one vehicle included). Ground truth boxes are whole silhouettes.",
        f"- **P / R at IoU {STRICT_IOU}**: the same matching at the tracking benchmarks' (CLEAR-MOT's) IoU: how",
        "  well the boxes fit. A box with IoU 0.3-0.5 (a corner hull on part of a car, a box over two)",
        "  counts there as a false positive and a miss.",
        "- **H error**: mean distance (px) between where the estimated and the renderer's exact",
        "  ground-plane homography send a 9x7 grid over the image, per frame pair. A pair without an",
        "  estimate counts as the identity (the pipeline then leaves its boxes in place), i.e. its",
        "  error is the true motion; *no estimate* gives how often that happened.",
        f"- **Fastest pans**: the {FAST_PAN_SHARE:.0%} of frame pairs (at least one) with the largest true image",
        "  motion (the same grid's mean displacement under the true homography).",
        "- **ms/frame**: median / 95th percentile of the pipeline thread's CPU time",
        "  (`time.thread_time`, `cv2.setNumThreads(1)`) in motion compensation, detection (clustering,",
        "  box refinement, persistency) and their sum (vision-only run); rendering, decoding and any",
        "  later stage (tracking) excluded. CPU time keeps other load on the machine out of the figure,",
        "  not the host's state. " + reference_note(reference, "the runs"),
        f"- **Coverage** (real sequences): share of frames from frame {REAL_SKIP_FRAMES} on where a detection has",
        "  IoU >= 0.3 with the annotated target. *Other detections* are the rest per frame: both",
        "  sequences have unannotated moving vehicles, so these are not all false positives.",
        "",
    ]
    if sims:
        out += [
            f"| scenario | frames | precision | recall | P / R at IoU {STRICT_IOU} | P / R with prior | H err px: vision / prior | "
            "fastest pans: motion px/frame | fastest pans: H err px, vision / prior | no estimate: vision / prior | "
            "motion ms | detect ms | total ms |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in sims:
            out.append(
                f"| {r.name} | {r.n_frames} | {_f(r.counts.precision)} | {_f(r.counts.recall)} | "
                f"{_f(r.counts_strict.precision)} / {_f(r.counts_strict.recall)} | "
                f"{_f(r.counts_prior.precision)} / {_f(r.counts_prior.recall)} | "
                f"{_f(r.h_err_px, 3)} / {_f(r.h_err_prior_px, 3)} | {_f(r.fast_motion_px, 1)} | "
                f"{_f(r.h_err_fast_px, 3)} / {_f(r.h_err_fast_prior_px, 3)} | "
                f"{_pct(r.h_fail_rate)} / {_pct(r.h_fail_rate_prior)} | {_ms(r.timing.motion_ms)} | "
                f"{_ms(r.timing.detect_ms)} | {_ms(r.timing.total_ms)} |"
            )
        out.append("")
        counts = ", ".join(f"{r.name} {r.counts.tp}/{r.counts.fp}/{r.counts.fn}/{r.counts.ignored}" for r in sims)
        out += [f"True positives / false positives / misses / ignored (vision only): {counts}.", ""]
        if any(r.miss_causes for r in sims):
            out += _cause_tables(sims)
        if any(r.steps for r in sims):
            m = MotionConfig()
            out += [
                "**Lower frame rates**: each clip again at 1/s of its frame rate (every s-th frame, through",
                "fresh pipelines with the same two inputs: vision only, and the telemetry prior between the",
                f"frames kept), so each pair's pan is s times the clip's; the {FAST_PAN_SHARE:.0%} fastest-pan pairs scored",
                f"as above. Vision alone seeds LK ({m.lk_win_px} px window, {m.lk_max_level + 1} pyramid levels) with the last",
                "pair's homography, the prior run with where telemetry says the ground went: past LK's reach",
                "only a seed close to the truth converges.",
                "",
                "| scenario | frame step | pairs | fastest pans: motion px/pair | fastest pans: H err px, vision / prior | "
                "fastest pans: no estimate, vision / prior |",
                "|---|---|---|---|---|---|",
            ]
            for r in sims:
                for s in r.steps:
                    out.append(f"| {r.name} | {s.step} | {s.n_pairs} | {_f(s.fast_motion_px, 1)} | "
                               f"{_f(s.h_err_fast_px, 3)} / {_f(s.h_err_fast_prior_px, 3)} | "
                               f"{_pct(s.fail_rate_fast)} / {_pct(s.fail_rate_fast_prior)} |")
            out.append("")
    if reals:
        out += [
            "| sequence | frames | size | target coverage | other detections / frame | no estimate | motion ms | "
            "detect ms | total ms |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in reals:
            out.append(
                f"| {r.name} | {r.n_frames} | {r.size_px[0]}x{r.size_px[1]} | {_pct(r.coverage)} | "
                f"{_f(r.others_per_frame)} | {_pct(r.h_fail_rate)} | {_ms(r.timing.motion_ms)} | "
                f"{_ms(r.timing.detect_ms)} | {_ms(r.timing.total_ms)} |"
            )
        out.append("")
        out += [
            "egtest01 is resized from the mp4's 480x360 to 640x480, its ground truth's grid and the paper's",
            "frame size. truck4 runs at its native 1280x720: its target starts at 9x7 px, which halving",
            "would shrink below the smallest box kept (5 px) and below the corner spacing (10 px cells).",
            "",
        ]
    for s in skipped:
        out.append(f"Skipped: {s}")
    if skipped:
        out.append("")
    out += ["Targets of the issue:", "", *_targets(sims, reals)]
    return "\n".join(out) + "\n"


def _progress_factory(stream) -> ProgressFactory:
    from sitl.export import Progress

    def make(label: str, total: int) -> Callable[[int], None]:
        return Progress(label, total, stream).update

    return make


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench.detect", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print one JSON object keyed by sequence instead of tables")
    p.add_argument("--scenarios", help="comma-separated simulated scenarios (default: all)")
    p.add_argument("--frames", type=int, help="at most this many frames per sequence (docs are then not updated)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    p.add_argument("--no-real", action="store_true", help="skip the real sequences")
    p.add_argument("--data", type=Path, help="folder holding vivid/ and uav123/ (default: $UAV_COMPANION_DATA or ../shared/data)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    from sitl import scenarios

    names = scenarios.names() if not args.scenarios else [n.strip() for n in args.scenarios.split(",") if n.strip()]
    unknown = [n for n in names if n not in scenarios.names()]
    if unknown or not names:
        print(f"bench.detect: unknown scenario(s) {', '.join(unknown) or '(none given)'}; "
              f"choose from {', '.join(scenarios.names())}", file=sys.stderr)
        return 2
    if args.frames is not None and args.frames < 2:
        print(f"bench.detect: --frames must be >= 2, got {args.frames}", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)
    progress = _progress_factory(sys.stderr)
    reference = [reference_ms()]
    sims = [run_scenario(n, args.seed, args.frames, progress) for n in names]
    reals: list[RealResult] = []
    skipped: list[str] = []
    if not args.no_real:
        root = args.data if args.data is not None else data_root()
        for spec in REAL_SEQUENCES:
            try:
                reals.append(run_real(spec, root, args.frames, progress))
            except DataNotFoundError as e:
                skipped.append(f"{spec}: {e}")
                print(f"bench.detect: skipping {spec}: {e}", file=sys.stderr)
            except DatasetError as e:
                print(f"bench.detect: {e}", file=sys.stderr)
                return 2
    reference.append(reference_ms())
    command = "python -m bench.detect" + ("" if not argv else " " + shlex.join(argv))
    if args.json:
        obj = {r.name: r.as_dict() for r in [*sims, *reals]}
        print(json.dumps(obj, indent=2, allow_nan=False))
    md = render_markdown(sims, reals, skipped, command, reference)
    if not args.json:
        print(md)
    if args.frames is None:
        write_section(BENCHMARKS_MD, "bench.detect", md)
        print(f"bench.detect: wrote the tables to {BENCHMARKS_MD}", file=sys.stderr)
    else:
        print("bench.detect: --frames shortens the runs, so docs/benchmarks.md is not updated", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
