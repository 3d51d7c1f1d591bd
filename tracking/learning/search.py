"""Adapters from per-target models to ``tracking.tracker``'s ``SearchFn`` seam, and re-capture.

``search_fn(models, grey, prev_grey)`` builds the callable the tracker hands every confirmed
track the association did not correct: the cascade near the Kalman prediction (at the size
the model last learnt, so searches cannot walk the box size away), else median
flow from the model's last box (vetted by NN similarity; from a stale box also by the
Parzen gate and :func:`~tracking.learning.flow.moves_with_ground`), else ``MISSING`` (looked, not
found: the tracker does not publish the coasting prediction then). It records the outcome
as the model's ``last_xywh_px`` (the prediction when nothing was found), which is where next
frame's median flow starts. It never learns: only association "Object" decisions do.
"""

from __future__ import annotations

from collections.abc import Set as AbstractSet
from typing import Mapping

import numpy as np

from tracking.learning.cascade import TargetModel
from tracking.learning.flow import median_flow, moves_with_ground
from tracking.learning.nn import parzen_weight
from tracking.learning.patches import PreparedFrame, prepare
from tracking.tracker import MISSING, Missing, SearchFn, Track

__all__ = ["search_fn", "locate", "recapture"]


def locate(model: TargetModel, grey: np.ndarray, prev_grey: np.ndarray | None,
           predicted_xywh_px: np.ndarray, stale: bool = False, h_prev_to_cur: np.ndarray | None = None,
           travel_px_s: tuple[float, float] | None = None, dt_s: float = 0.0) -> tuple[np.ndarray | None, str]:
    """Where the target is in ``grey``: ``(box, "cascade" | "flow")`` or ``(None, "none")``.

    ``stale``: ``model.last_xywh_px``, where the median flow starts, is not where the target
    was seen in the previous frame (detections moved the track without a lesson, or nothing
    was found); the flow's result must then pass the cascade's Parzen gate around the
    prediction too, and must not move with the ground (``h_prev_to_cur``) while the car
    travels at ``travel_px_s`` (:func:`~tracking.learning.flow.moves_with_ground`). Updates
    ``model.last_xywh_px`` (to the box found, else the prediction).
    """
    pred = np.asarray(predicted_xywh_px, float).reshape(4)
    centre = pred[:2] + pred[2:] / 2
    at = np.concatenate([centre - model.learnt_wh_px / 2, model.learnt_wh_px])  # the learnt size
    box, how = model.detect(grey, at).box_xywh_px, "cascade"
    if box is None and prev_grey is not None and model.last_xywh_px is not None:
        fc = model.config.flow
        moved = median_flow(prev_grey, grey, model.last_xywh_px, fc)
        # From a stale box (a fast pan has moved the view since) the flow may follow anything:
        # it must land where the target was predicted to be. From last frame's box it is itself
        # the evidence, and beats a prediction gone wrong (a car stopping at a junction).
        nn = model.config.nn
        if (moved is not None and (not stale or parzen_weight(moved, at, nn.parzen_sigma)[0] >= nn.parzen_min_weight)
                and not (stale and moves_with_ground(model.last_xywh_px, moved, h_prev_to_cur, travel_px_s, dt_s, fc))
                and (fc.min_similarity == 0 or model.similarity(grey, moved) >= fc.min_similarity)):
            box, how = moved, "flow"
    if box is None:
        how = "none"
    model.last_xywh_px = pred if box is None else np.asarray(box, float)
    return box, how


def search_fn(models: Mapping[int, TargetModel], grey: np.ndarray, prev_grey: np.ndarray | None = None,
              stale: AbstractSet[int] = frozenset(), h_prev_to_cur: np.ndarray | None = None,
              dt_s: float = 0.0) -> SearchFn:
    """A ``SearchFn`` for this frame: tracks without a model get None, tracks whose model finds
    nothing MISSING; ``stale``: the IDs whose model's last box is not where the target was seen
    last frame; ``h_prev_to_cur``, ``dt_s``: this frame's homography and time step (see
    :func:`locate`)."""

    def search(track: Track) -> np.ndarray | Missing | None:
        model = models.get(track.id)
        if model is None:
            return None
        box = locate(model, grey, prev_grey, np.asarray(track.xywh_px, float), track.id in stale, h_prev_to_cur,
                     track.travel_velocity_px_s, dt_s)[0]
        return MISSING if box is None else box

    return search


def recapture(models: Mapping[int, TargetModel], grey: np.ndarray | PreparedFrame,
              blur_sigma_px: float | None = None) -> dict[int, tuple[np.ndarray, float]]:
    """Full-frame scans for lost targets (one chunk each per call): ``{id: (box, confidence)}``.

    The frame is prepared once and shared. The caller decides what a hit means (e.g. restore
    the track under its old ID unless a live track already covers the box).
    """
    if not models:
        return {}
    if isinstance(grey, PreparedFrame):
        pf = grey
    else:
        first = next(iter(models.values()))
        pf = prepare(grey, blur_sigma_px if blur_sigma_px is not None else first.config.patch.fern_blur_sigma_px)
    out = {}
    for tid, model in models.items():
        res = model.detect(pf, None)
        if res.box_xywh_px is not None:
            out[tid] = (res.box_xywh_px, res.confidence)
    return out
