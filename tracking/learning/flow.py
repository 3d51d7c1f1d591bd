"""Median-flow fallback: move the last box by LK when nothing passes the cascade (paper §5.1).

A ``grid_n`` x ``grid_n`` grid of points in the previous box is tracked forward and back with
pyramidal LK; points whose forward-backward error exceeds the bound or the median are
dropped (they slid or left the target); the box moves by the median displacement and scales
by the median ratio of pairwise point distances. LK runs on crops around the box only, so
the cost does not grow with the frame.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from tracking.geometry import apply_homography
from tracking.learning.config import FlowConfig

__all__ = ["median_flow", "moves_with_ground"]


def median_flow(prev_grey: np.ndarray, cur_grey: np.ndarray, box_xywh_px: np.ndarray,
                config: FlowConfig = FlowConfig()) -> np.ndarray | None:
    """The box moved from ``prev_grey`` to ``cur_grey`` (xywh, float), or None if unreliable."""
    x, y, w, h = (float(v) for v in np.asarray(box_xywh_px, float).reshape(4))
    ih, iw = prev_grey.shape[:2]
    if w < 2 or h < 2 or cur_grey.shape[:2] != (ih, iw):
        return None
    m = config.margin_px + config.win_px
    x0, y0 = max(0, int(math.floor(x)) - m), max(0, int(math.floor(y)) - m)
    x1, y1 = min(iw, int(math.ceil(x + w)) + m), min(ih, int(math.ceil(y + h)) + m)
    if x1 - x0 < config.win_px or y1 - y0 < config.win_px:
        return None
    a = np.ascontiguousarray(prev_grey[y0:y1, x0:x1])
    b = np.ascontiguousarray(cur_grey[y0:y1, x0:x1])
    n = config.grid_n
    gx = x + (np.arange(n) + 0.5) * w / n - x0
    gy = y + (np.arange(n) + 0.5) * h / n - y0
    p0 = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 1, 2).astype(np.float32)
    inside = (p0[:, 0, 0] >= 0) & (p0[:, 0, 0] < x1 - x0) & (p0[:, 0, 1] >= 0) & (p0[:, 0, 1] < y1 - y0)
    p0 = p0[inside]
    if len(p0) < config.min_points:
        return None
    lk = dict(winSize=(config.win_px, config.win_px), maxLevel=config.max_level,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **lk)
    pb, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **lk)
    fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
    ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1) & np.isfinite(fb) & (fb <= config.fb_max_px)
    if ok.sum() < config.min_points:
        return None
    keep = ok & (fb <= np.median(fb[ok]))
    q0, q1 = p0.reshape(-1, 2)[keep].astype(np.float64), p1.reshape(-1, 2)[keep].astype(np.float64)
    d = np.median(q1 - q0, axis=0)
    i, j = np.triu_indices(len(q0), 1)
    d0 = np.linalg.norm(q0[i] - q0[j], axis=1)
    d1 = np.linalg.norm(q1[i] - q1[j], axis=1)
    good = d0 > 1e-6
    s = float(np.median(d1[good] / d0[good])) if good.any() else 1.0
    if not 0.5 <= s <= 2.0:
        return None
    cx, cy = x + w / 2 + d[0], y + h / 2 + d[1]
    return np.array([cx - s * w / 2, cy - s * h / 2, s * w, s * h])


def moves_with_ground(last_xywh_px: np.ndarray, moved_xywh_px: np.ndarray, h_prev_to_cur: np.ndarray | None,
                      travel_px_s: np.ndarray | tuple[float, float] | None, dt_s: float,
                      config: FlowConfig = FlowConfig()) -> bool:
    """Did the flow move the box with the ground while its car was travelling?

    True when the car's travel speed is at least ``config.ground_min_travel_px_s`` and the
    box's motion relative to the ground (its centre's flow less where ``h_prev_to_cur`` sends
    the centre) is below ``config.ground_speed_ratio`` of it: the flow followed what lies on
    the ground where the car was (the occluder it went under), not the car. False where that
    cannot be told (no homography, no travel velocity, ``dt_s`` <= 0, or the test off).
    """
    ratio = config.ground_speed_ratio
    if ratio is None or h_prev_to_cur is None or travel_px_s is None or dt_s <= 0:
        return False
    travel = float(np.linalg.norm(np.asarray(travel_px_s, float).reshape(2)))
    if travel < config.ground_min_travel_px_s:
        return False
    last, moved = np.asarray(last_xywh_px, float).reshape(4), np.asarray(moved_xywh_px, float).reshape(4)
    ground = apply_homography(np.asarray(h_prev_to_cur, float), (last[:2] + last[2:] / 2).reshape(1, 2))[0]
    relative_px_s = float(np.linalg.norm(moved[:2] + moved[2:] / 2 - ground)) / dt_s
    return relative_px_s < ratio * travel
