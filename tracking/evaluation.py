"""Accuracy metrics: the paper's single-target recall and overlap, OTB-style scores, CLEAR-MOT.

Pure functions on arrays (no file I/O; readers live in ``bench.datasets``). Conventions:

* Ground truth of one target is an ``(n_frames, 4)`` array of ``xywh_px``; a row with a NaN or
  a non-positive width or height means the target is absent there (a zero-area box cannot be
  overlapped, so it could only ever count as a loss). Such frames are skipped: neither tracked
  nor lost, and any box reported there is ignored.
* Multi-target output is rows ``frame, id, x, y, w, h`` (``(m, 6)``, extra columns ignored).
  For the single-target functions ``frame`` is the 0-based row of the ground-truth array;
  for :func:`mot_metrics` any integer numbering shared by both inputs.
* Undefined metrics (e.g. the mean overlap when no frame was tracked) are NaN in the
  dataclasses and ``None`` in ``as_dict()``, so ``json.dumps(..., allow_nan=False)`` works.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import motmetrics as mm
import numpy as np

from tracking.geometry import box_area, intersection_area, iou_matrix

__all__ = [
    "Recapture",
    "recapture_events",
    "DEFAULT_INIT_IOU",
    "DEFAULT_MOT_IOU",
    "SUCCESS_THRESHOLDS",
    "SingleTargetScore",
    "MotScore",
    "select_target",
    "target_track",
    "score_single_target",
    "score_auto_initialised",
    "mot_metrics",
]

DEFAULT_INIT_IOU = 0.3
"""IoU a track must reach with the ground truth to be taken as the target (auto-initialised)."""
DEFAULT_MOT_IOU = 0.5
"""CLEAR-MOT match threshold (MOTChallenge's)."""
SUCCESS_THRESHOLDS = np.linspace(0.0, 1.0, 21)
"""OTB success-plot IoU thresholds 0, 0.05, ..., 1."""
PRECISION_RADIUS_PX = 20.0


# --------------------------------------------------------------------------- result types


def _check(cls: str, name: str, value: float, lo: float, hi: float, nan_ok: bool) -> None:
    if isinstance(value, float) and math.isnan(value):
        if not nan_ok:
            raise ValueError(f"{cls}.{name}: must not be NaN")
        return
    if not lo <= value <= hi:
        raise ValueError(f"{cls}.{name}: expected a value in [{lo}, {hi}], got {value!r}")


def _json_safe(d: dict) -> dict:
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in d.items()}


@dataclass(frozen=True, slots=True)
class SingleTargetScore:
    """Scores of one tracker on one annotated target; see :func:`score_single_target`."""

    recall: float
    recall_all: float
    overlap_pct: float
    mean_iou: float
    init_frames: int | None
    target_id: int | None
    tracked_frames: int
    n_frames: int
    success_auc: float
    centre_error_px: float
    precision_20px: float

    def __post_init__(self) -> None:
        c = "SingleTargetScore"
        for name in ("recall", "recall_all", "success_auc", "precision_20px"):
            _check(c, name, getattr(self, name), 0.0, 1.0, nan_ok=False)
        _check(c, "overlap_pct", self.overlap_pct, 0.0, 100.0, nan_ok=True)
        _check(c, "mean_iou", self.mean_iou, 0.0, 1.0, nan_ok=True)
        _check(c, "centre_error_px", self.centre_error_px, 0.0, math.inf, nan_ok=True)
        _check(c, "n_frames", self.n_frames, 0, math.inf, nan_ok=False)
        _check(c, "tracked_frames", self.tracked_frames, 0, self.n_frames, nan_ok=False)
        if self.init_frames is not None:
            _check(c, "init_frames", self.init_frames, 0, self.n_frames, nan_ok=False)

    def as_dict(self) -> dict[str, float | int | None]:
        """Plain values; NaN (undefined) becomes None so the dict is strict-JSON safe."""
        return _json_safe(asdict(self))


@dataclass(frozen=True, slots=True)
class MotScore:
    """CLEAR-MOT and identity scores; see :func:`mot_metrics`."""

    mota: float
    motp: float
    idf1: float
    id_switches: int
    fragmentations: int
    precision: float
    recall: float
    num_frames: int
    num_gt_ids: int
    mostly_tracked: int
    mostly_lost: int

    def __post_init__(self) -> None:
        c = "MotScore"
        _check(c, "mota", self.mota, -math.inf, 1.0, nan_ok=True)
        for name in ("motp", "idf1", "precision", "recall"):
            _check(c, name, getattr(self, name), 0.0, 1.0, nan_ok=True)
        for name in ("id_switches", "fragmentations", "num_frames", "num_gt_ids"):
            _check(c, name, getattr(self, name), 0, math.inf, nan_ok=False)
        for name in ("mostly_tracked", "mostly_lost"):
            _check(c, name, getattr(self, name), 0, self.num_gt_ids, nan_ok=False)

    def as_dict(self) -> dict[str, float | int | None]:
        """Plain values; NaN (undefined) becomes None so the dict is strict-JSON safe."""
        return _json_safe(asdict(self))


# --------------------------------------------------------------------------- input checks


def _as_boxes(x: np.ndarray, name: str) -> np.ndarray:
    b = np.asarray(x, dtype=float)
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"{name}: expected shape (n_frames, 4), got {b.shape}")
    return b


def _as_rows(x: np.ndarray, name: str) -> np.ndarray:
    """Rows ``frame, id, x, y, w, h, ...`` with integral frame and id and finite boxes."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return np.zeros((0, 6))
    if a.ndim != 2 or a.shape[1] < 6:
        raise ValueError(f"{name}: expected shape (m, >=6) rows frame,id,x,y,w,h; got {a.shape}")
    if not np.all(np.isfinite(a[:, :6])) or np.any(a[:, :2] != np.round(a[:, :2])):
        raise ValueError(f"{name}: frame and id must be integers and boxes finite")
    return a


def _check_unique(frames: np.ndarray, ids: np.ndarray, name: str) -> None:
    pairs = np.stack([frames, ids], axis=1)
    uniq, counts = np.unique(pairs, axis=0, return_counts=True)
    if np.any(counts > 1):
        f, i = uniq[np.argmax(counts > 1)]
        raise ValueError(f"{name}: id {int(i)} appears more than once in frame {int(f)}")


def _gt_present(gt: np.ndarray) -> np.ndarray:
    return np.all(np.isfinite(gt), axis=1) & (gt[:, 2] > 0) & (gt[:, 3] > 0)


# --------------------------------------------------------------------------- single target


def select_target(
    gt_xywh: np.ndarray, track_rows: np.ndarray, min_iou: float = DEFAULT_INIT_IOU
) -> tuple[int, int] | None:
    """Which track an automatically initialised tracker followed, and from which frame.

    The target is the track of the earliest frame (in frame order) in which some track's box
    has IoU >= ``min_iou`` with the ground truth; among several such tracks in that frame the
    highest IoU wins (equal IoU: the lowest id). Returns ``(target_id, init_frame)`` with
    ``init_frame`` the 0-based frame, i.e. the number of frames before initialisation, or
    None when no track ever qualifies. A tracker that detects several objects is thus
    credited with the one that matches the annotation first, as the paper's MTD comparison
    needs, without letting it pick the best track in hindsight.
    """
    if not 0.0 < min_iou <= 1.0:
        raise ValueError(f"min_iou: expected a value in (0, 1], got {min_iou!r}")
    gt = _as_boxes(gt_xywh, "gt_xywh")
    rows = _as_rows(track_rows, "track_rows")
    present = _gt_present(gt)
    frames = rows[:, 0].astype(int)
    for f in np.unique(frames):
        if not 0 <= f < len(gt) or not present[f]:
            continue
        sel = rows[frames == f]
        iou = iou_matrix(gt[f], sel[:, 2:6])[0]
        best = np.lexsort((sel[:, 1], -iou))[0]
        if iou[best] >= min_iou:
            return int(sel[best, 1]), int(f)
    return None


def target_track(track_rows: np.ndarray, target_id: int, n_frames: int) -> np.ndarray:
    """``(n_frames, 4)`` boxes of one track id, NaN where it reported nothing.

    Rows of frames outside ``[0, n_frames)`` are ignored (there is no ground truth there).
    """
    rows = _as_rows(track_rows, "track_rows")
    mine = rows[(rows[:, 1] == target_id) & (rows[:, 0] >= 0) & (rows[:, 0] < n_frames)]
    frames = mine[:, 0].astype(int)
    _check_unique(frames, mine[:, 1], "track_rows")
    out = np.full((n_frames, 4), np.nan)
    out[frames] = mine[:, 2:6]
    return out


def score_single_target(
    gt_xywh: np.ndarray,
    track_xywh: np.ndarray,
    *,
    init_frame: int | None = 0,
    target_id: int | None = None,
) -> SingleTargetScore:
    """Score one tracker's ``(n_frames, 4)`` boxes (NaN row = no box = lost) against the GT.

    Let G be the frames with ground truth, ``f0 = init_frame`` (0 for a hand-initialised
    tracker; None = never initialised, every score 0 or NaN) and boxes before f0 ignored.

    * drift ``d``: the first frame ``f >= f0`` in G where the box is missing or
      ``|box ∩ gt| = 0`` (paper §6); ``tracked_frames`` = ``|{f in G : f0 <= f < d}|``.
    * ``recall`` = tracked_frames / ``|{f in G : f >= f0}|`` (from initialisation on, reported
      beside ``init_frames = f0``); ``recall_all`` = tracked_frames / ``|G|`` (the paper's
      "fraction of the sequence's frames", which charges the initialisation delay).
    * ``overlap_pct`` = 100 · mean of ``|box ∩ gt| / |gt|`` over the tracked frames (paper);
      it rewards oversized boxes, so ``mean_iou`` over the same frames is reported beside it.
    * Over all of G, drift or not (OTB conventions): ``success_auc`` = mean over
      :data:`SUCCESS_THRESHOLDS` t of the fraction of frames with IoU > t (no box: IoU 0);
      ``centre_error_px`` = mean centre distance over frames with a box;
      ``precision_20px`` = fraction of frames with a box whose centre is within 20 px.
    """
    gt = _as_boxes(gt_xywh, "gt_xywh")
    boxes = _as_boxes(track_xywh, "track_xywh")
    if boxes.shape != gt.shape:
        raise ValueError(f"track_xywh: expected shape {gt.shape} like gt_xywh, got {boxes.shape}")
    n = len(gt)
    if init_frame is not None and not 0 <= init_frame < n:
        raise ValueError(f"init_frame: expected None or a value in [0, {n}), got {init_frame!r}")
    present = _gt_present(gt)
    if not present.any():
        raise ValueError("gt_xywh: no frame has a ground-truth box; nothing to score")

    f0 = n if init_frame is None else init_frame
    idx = np.arange(n)
    scored = present & (idx >= f0)
    both = scored & np.all(np.isfinite(boxes), axis=1)
    inter = np.zeros(n)
    iou = np.zeros(n)
    for f in np.flatnonzero(both):
        inter[f] = intersection_area(boxes[f], gt[f])[0, 0]
        iou[f] = iou_matrix(boxes[f], gt[f])[0, 0]
    iou = np.clip(iou, 0.0, 1.0)  # float rounding can give 1 + 2e-16
    ratio = np.clip(inter / np.where(present, box_area(gt), 1.0), 0.0, 1.0)

    lost = np.flatnonzero(scored & ~(inter > 0))
    drift = lost[0] if len(lost) else n
    tracked = scored & (idx < drift)
    n_tracked = int(tracked.sum())
    n_scored = int(scored.sum())

    centre_err = np.full(n, np.inf)
    d = boxes[both] - gt[both]
    centre_err[both] = np.hypot(*(d[:, :2] + d[:, 2:] / 2).T)
    iou_g = iou[present]
    return SingleTargetScore(
        recall=n_tracked / n_scored if n_scored else 0.0,
        recall_all=n_tracked / int(present.sum()),
        overlap_pct=float(100 * np.mean(ratio[tracked])) if n_tracked else math.nan,
        mean_iou=float(np.mean(iou[tracked])) if n_tracked else math.nan,
        init_frames=None if init_frame is None else int(init_frame),
        target_id=None if target_id is None else int(target_id),
        tracked_frames=n_tracked,
        n_frames=n,
        success_auc=float(np.mean([np.mean(iou_g > t) for t in SUCCESS_THRESHOLDS])),
        centre_error_px=float(np.mean(centre_err[both])) if both.any() else math.nan,
        precision_20px=float(np.mean(centre_err[present] <= PRECISION_RADIUS_PX)),
    )


def score_auto_initialised(
    gt_xywh: np.ndarray, track_rows: np.ndarray, min_iou: float = DEFAULT_INIT_IOU
) -> SingleTargetScore:
    """Score a multi-target tracker on one annotated target.

    The target id and ``init_frames`` come from :func:`select_target`; from then on only that
    id counts, so an identity change is a loss (drift) in the first frame with GT where the
    id is absent. Frames are 0-based rows of ``gt_xywh``.
    """
    gt = _as_boxes(gt_xywh, "gt_xywh")
    chosen = select_target(gt, track_rows, min_iou)
    if chosen is None:
        return score_single_target(gt, np.full(gt.shape, np.nan), init_frame=None)
    target_id, f0 = chosen
    return score_single_target(
        gt, target_track(track_rows, target_id, len(gt)), init_frame=f0, target_id=target_id
    )


# --------------------------------------------------------------------------- multi target

_MM_METRICS = [
    "mota", "motp", "idf1", "num_switches", "num_fragmentations", "precision", "recall",
    "num_frames", "num_unique_objects", "mostly_tracked", "mostly_lost",
]


def mot_metrics(
    gt_rows: np.ndarray, track_rows: np.ndarray, iou_threshold: float = DEFAULT_MOT_IOU
) -> MotScore:
    """CLEAR-MOT (MOTA, MOTP), IDF1 and friends via motmetrics' ``MOTAccumulator``.

    Inputs are rows ``frame, id, x, y, w, h`` (GT may add column 7, ``conf``). A pair matches
    when IoU >= ``iou_threshold``; its distance is ``1 - IoU`` (built here with
    ``geometry.iou_matrix``: motmetrics' own ``iou_matrix`` needs ``np.asfarray``, gone in
    numpy 2). ``motp`` is reported as the mean IoU of matches (higher is better), not
    motmetrics' mean distance.

    Frames are the union of GT and track frames: a GT frame without tracks has no hypotheses
    (all misses), a track frame without GT has only false positives; ``num_frames`` counts
    that union.

    GT rows with ``conf == 0`` (MOTChallenge "ignore") are dropped, and so is, in the same
    frame, every hypothesis whose best IoU with an ignored box is >= ``iou_threshold`` and
    greater than its IoU with every counted box: a track on an ignored object is then neither
    a false positive nor a match, while a track on a counted neighbour (or tied) is kept.

    NaN when undefined: ``mota``, ``recall`` with no counted GT; ``motp`` with no match;
    ``precision`` with no hypothesis; ``idf1`` with neither GT nor hypotheses.
    """
    if not 0.0 < iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold: expected a value in (0, 1], got {iou_threshold!r}")
    gt = _as_rows(gt_rows, "gt_rows")
    trk = _as_rows(track_rows, "track_rows")
    _check_unique(gt[:, 0], gt[:, 1], "gt_rows")
    _check_unique(trk[:, 0], trk[:, 1], "track_rows")
    ignored = gt[:, 6] == 0 if gt.shape[1] > 6 else np.zeros(len(gt), dtype=bool)
    frames = np.union1d(gt[:, 0], trk[:, 0]).astype(int)
    if len(frames) == 0:
        raise ValueError("gt_rows, track_rows: both empty; nothing to score")

    acc = mm.MOTAccumulator(auto_id=False)
    for f in frames:
        in_f = gt[:, 0] == f
        g, ign = gt[in_f & ~ignored], gt[in_f & ignored]
        h = trk[trk[:, 0] == f]
        if len(ign) and len(h):
            iou_ign = iou_matrix(ign[:, 2:6], h[:, 2:6]).max(axis=0)
            iou_cnt = iou_matrix(g[:, 2:6], h[:, 2:6]).max(axis=0) if len(g) else np.zeros(len(h))
            h = h[~((iou_ign >= iou_threshold) & (iou_ign > iou_cnt))]
        iou = iou_matrix(g[:, 2:6], h[:, 2:6]).reshape(len(g), len(h))
        dist = np.where(iou >= iou_threshold, 1.0 - iou, np.nan)
        acc.update(g[:, 1].astype(int).tolist(), h[:, 1].astype(int).tolist(), dist, frameid=int(f))

    r = mm.metrics.create().compute(acc, metrics=_MM_METRICS, name="seq").iloc[0]

    def real(v: float) -> float:
        v = float(v)
        return v if math.isfinite(v) else math.nan

    motp_dist = real(r["motp"])
    return MotScore(
        mota=real(r["mota"]),
        motp=1.0 - motp_dist if not math.isnan(motp_dist) else math.nan,
        idf1=real(r["idf1"]),
        id_switches=int(r["num_switches"]),
        fragmentations=int(r["num_fragmentations"]),
        precision=real(r["precision"]),
        recall=real(r["recall"]),
        num_frames=int(r["num_frames"]),
        num_gt_ids=int(r["num_unique_objects"]),
        mostly_tracked=int(r["mostly_tracked"]),
        mostly_lost=int(r["mostly_lost"]),
    )


@dataclass(frozen=True, slots=True)
class Recapture:
    """One return of a ground-truth vehicle into view after an absence.

    ``old_id`` is the track that followed it before it left (None: it was never tracked, the
    event does not count); ``frames`` from the first frame it is ``min_visibility`` visible
    again to the first frame ``old_id`` covers it (None: never within the clip); ``new_id``
    is the first other track that covered it meanwhile, if any.
    """

    vehicle_id: int
    left_frame: int
    return_frame: int
    old_id: int | None
    frames: int | None
    new_id: int | None


def recapture_events(gt_rows: np.ndarray, track_rows: np.ndarray, *, min_visibility: float = 0.8,
                     min_gap_frames: int = 10, iou_threshold: float = DEFAULT_INIT_IOU,
                     history_frames: int = 10) -> list[Recapture]:
    """Every return of a vehicle after at least ``min_gap_frames`` frames out of view (or under
    ``min_visibility``), and how long the track it had before took to cover it again.

    ``gt_rows`` are ``frame, vehicle_id, x, y, w, h, visibility`` for vehicles in view;
    ``track_rows`` ``frame, id, x, y, w, h``. A track covers a vehicle at IoU >= ``iou_threshold``;
    ``old_id`` is the track covering it most often in its last ``history_frames`` seen frames.
    """
    gt = np.asarray(gt_rows, float).reshape(-1, 7)
    tr = _as_rows(track_rows, "track_rows")
    by_frame = {int(f): tr[tr[:, 0] == f] for f in np.unique(tr[:, 0])}

    def covering(frame: int, box: np.ndarray) -> list[int]:
        rows = by_frame.get(frame)
        if rows is None or len(rows) == 0:
            return []
        iou = iou_matrix(rows[:, 2:6], box[None, :])[:, 0]
        order = np.argsort(-iou, kind="stable")
        return [int(rows[i, 1]) for i in order if iou[i] >= iou_threshold]

    events = []
    for vid in np.unique(gt[:, 1]):
        g = gt[(gt[:, 1] == vid) & (gt[:, 6] >= min_visibility)]
        g = g[np.argsort(g[:, 0])]
        frames = g[:, 0].astype(int)
        for k in np.flatnonzero(np.diff(frames) > min_gap_frames):
            before = g[max(0, k + 1 - history_frames): k + 1]
            seen = [ids[0] for f, *box in before for ids in [covering(int(f), np.array(box[1:5]))] if ids]
            old = max(set(seen), key=lambda i: (seen.count(i), -i)) if seen else None
            back = int(frames[k + 1])
            end = next((m for m in range(k + 2, len(frames)) if frames[m] - frames[m - 1] > min_gap_frames), len(frames))
            took, new = None, None
            if old is not None:
                for f, *box in g[k + 1: end]:
                    ids = covering(int(f), np.array(box[1:5]))
                    if old in ids:
                        took = int(f) - back
                        break
                    if ids and new is None:
                        new = ids[0]
            events.append(Recapture(int(vid), int(frames[k]), back, old, took, new))
    return events
