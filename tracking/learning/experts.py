"""P- and N-experts: structural constraints that label unlabelled windows (paper §5.2).

* P (temporal): when association says "Object", the detection is where the target is, so
  windows overlapping it by IoU > ``p_iou`` are positives. Unlike TLD, the constraint comes
  from motion detection, not from the tracker's own output, which is what curbs drift.
* N (spatial): the target is in one place, so windows overlapping its box by < ``n_iou``
  that the classifier nevertheless called positive are negatives.
* Other targets are not this one: their boxes are negatives, which teaches similar vehicles
  in a convoy apart (unless they overlap this target, when the label would be unsafe).

Pure functions from boxes and classifier outputs to ``(X, y)``; ``X`` are windows (``xywh_px``
of the current frame) from which the model reads fern codes and NN patches. With no
detection (the target unseen this frame) they return nothing: no learning from guesses.
"""

from __future__ import annotations

import numpy as np

from tracking.association import TrackAction
from tracking.geometry import iou_matrix
from tracking.learning.config import ExpertConfig

__all__ = [
    "should_learn",
    "iou_with",
    "p_from_iou",
    "n_from_iou",
    "p_expert",
    "n_expert",
    "other_target_negatives",
    "near_other_windows",
    "nearest_others",
    "training_set",
]


def should_learn(action: TrackAction | int, searched: bool = False) -> bool:
    """Learn only from an association "Object" decision (``TrackAction.CORRECT``).

    Search results (``searched``) and coasting, resized, split or merged tracks teach nothing:
    the classifier must not be trained on its own guesses.
    """
    return int(action) == int(TrackAction.CORRECT) and not searched


def iou_with(windows_xywh_px: np.ndarray, box_xywh_px: np.ndarray) -> np.ndarray:
    """IoU of each window with one box, (n,): ``geometry.iou_matrix`` for one column, leaner."""
    w = np.asarray(windows_xywh_px, float).reshape(-1, 4)
    b = np.asarray(box_xywh_px, float).reshape(4)
    iw = np.minimum(w[:, 0] + w[:, 2], b[0] + b[2]) - np.maximum(w[:, 0], b[0])
    ih = np.minimum(w[:, 1] + w[:, 3], b[1] + b[3]) - np.maximum(w[:, 1], b[1])
    inter = np.maximum(iw, 0.0) * np.maximum(ih, 0.0)
    union = np.maximum(w[:, 2], 0) * np.maximum(w[:, 3], 0) + max(b[2], 0) * max(b[3], 0) - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def p_from_iou(iou: np.ndarray, iou_min: float = 0.6, max_n: int | None = None) -> np.ndarray:
    """:func:`p_expert` from precomputed IoUs with the detection."""
    idx = np.flatnonzero(iou > iou_min)
    idx = idx[np.argsort(-iou[idx], kind="stable")]
    return idx if max_n is None else idx[:max_n]


def n_from_iou(iou: np.ndarray, classified_positive: np.ndarray, iou_max: float = 0.2) -> np.ndarray:
    """:func:`n_expert` from precomputed IoUs with the target's box."""
    return np.flatnonzero(np.asarray(classified_positive, bool).reshape(-1) & (iou < iou_max))


def p_expert(windows_xywh_px: np.ndarray, detection_xywh_px: np.ndarray | None, iou_min: float = 0.6,
             max_n: int | None = None) -> np.ndarray:
    """Indices of windows with IoU > ``iou_min`` with the associated detection, closest first."""
    if detection_xywh_px is None:
        return np.zeros(0, np.intp)
    return p_from_iou(iou_with(windows_xywh_px, detection_xywh_px), iou_min, max_n)


def n_expert(windows_xywh_px: np.ndarray, target_xywh_px: np.ndarray | None, classified_positive: np.ndarray,
             iou_max: float = 0.2) -> np.ndarray:
    """Indices of windows the classifier called positive that overlap the target by < ``iou_max``."""
    if target_xywh_px is None:
        return np.zeros(0, np.intp)
    return n_from_iou(iou_with(windows_xywh_px, target_xywh_px), classified_positive, iou_max)


def other_target_negatives(target_xywh_px: np.ndarray | None, others_xywh_px: np.ndarray,
                           iou_max: float = 0.2) -> np.ndarray:
    """Rows of ``others_xywh_px`` that may be negatives for this target (overlap < ``iou_max``)."""
    o = np.asarray(others_xywh_px, float).reshape(-1, 4)
    if target_xywh_px is None or len(o) == 0:
        return np.zeros(0, np.intp)
    return np.flatnonzero(iou_with(o, target_xywh_px) < iou_max)


def near_other_windows(windows_xywh_px: np.ndarray, others_xywh_px: np.ndarray, iou_min: float = 0.6,
                       max_per_other: int | None = None) -> np.ndarray:
    """Indices of windows overlapping any other target by IoU > ``iou_min`` (the closest
    ``max_per_other`` per target): the shifted looks of a neighbour a local search would meet."""
    w = np.asarray(windows_xywh_px, float).reshape(-1, 4)
    o = np.asarray(others_xywh_px, float).reshape(-1, 4)
    if len(w) == 0 or len(o) == 0:
        return np.zeros(0, np.intp)
    iou = iou_matrix(w, o)
    order = np.argsort(-iou, axis=0, kind="stable")[:max_per_other]
    ranked = np.take_along_axis(iou, order, axis=0)
    return np.unique(order[ranked > iou_min])


def nearest_others(target_xywh_px: np.ndarray, others_xywh_px: np.ndarray, max_n: int,
                   max_dist: float = float("inf")) -> np.ndarray:
    """Indices of the ``max_n`` other boxes nearest the target (centre distance), among those
    within ``max_dist`` target sizes on both axes; in input order."""
    o = np.asarray(others_xywh_px, float).reshape(-1, 4)
    t = np.asarray(target_xywh_px, float).reshape(4)
    dx = np.abs(o[:, 0] + o[:, 2] / 2 - t[0] - t[2] / 2) / max(t[2], 1e-9)
    dy = np.abs(o[:, 1] + o[:, 3] / 2 - t[1] - t[3] / 2) / max(t[3], 1e-9)
    ok = np.flatnonzero(np.maximum(dx, dy) <= max_dist)
    return np.sort(ok[np.argsort(np.hypot(dx, dy)[ok], kind="stable")[:max_n]])


def training_set(windows_xywh_px: np.ndarray, detection_xywh_px: np.ndarray | None,
                 classified_positive: np.ndarray, others_xywh_px: np.ndarray,
                 config: ExpertConfig = ExpertConfig()) -> tuple[np.ndarray, np.ndarray]:
    """One frame's ``(X_windows (m, 4), y (m,))`` from all three constraints.

    Positives: the P-expert's windows (closest ``max_positives``). Negatives: the N-expert's
    windows, the other targets' boxes and the windows around them (IoU > ``p_iou``, closest
    ``max_positives`` each). Empty when the target was not detected.
    """
    w = np.asarray(windows_xywh_px, float).reshape(-1, 4)
    if detection_xywh_px is None:
        return np.zeros((0, 4)), np.zeros(0, int)
    p = p_expert(w, detection_xywh_px, config.p_iou, config.max_positives)
    n = n_expert(w, detection_xywh_px, classified_positive, config.n_iou)
    o = np.asarray(others_xywh_px, float).reshape(-1, 4)
    o = o[other_target_negatives(detection_xywh_px, o, config.other_iou)]
    n = np.union1d(n, near_other_windows(w, o, config.p_iou, config.max_positives))
    X = np.concatenate([w[p], w[n], o])
    y = np.concatenate([np.ones(len(p), int), np.zeros(len(n) + len(o), int)])
    return X, y
