"""Moving-target detection: cluster the motion outliers into boxes, then demand persistence.

Paper §3: the outliers of the background homography are clustered with DBSCAN and the clusters
are the candidate targets; a candidate becomes a detection only after it persists for a few
frames (authors' code: tracked in more than 3 frames, dropped after 3 missed), which rejects
flukes of false matches and motion-estimation errors.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from sklearn.cluster import DBSCAN

from tracking.config import DetectConfig
from tracking.geometry import apply_homography
from tracking.types import Detections, MotionEstimate

__all__ = [
    "cluster_outliers",
    "detect_moving",
    "Candidate",
    "CandidateSet",
    "carry_boxes",
    "update_persistence",
]


def _empty() -> Detections:
    return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=int))


def cluster_outliers(
    points_px: np.ndarray, flow_px: np.ndarray, config: DetectConfig, image_size: tuple[int, int]
) -> Detections:
    """DBSCAN on outlier corners → filtered boxes.

    Features are the positions plus ``flow_weight`` × the residual flow (px/frame), so with a
    weight two adjacent cars moving apart separate. Box = members' bounding box padded by
    ``pad_px``, clipped to the (w, h) image; kept when it is at least ``border_margin_px`` inside
    the border and its (padded) sides are within [min_size_px, max_size_px]. ``score`` is the members'
    mean residual flow magnitude (px/frame): how clearly the blob moves against the background.
    """
    pts = np.asarray(points_px, float).reshape(-1, 2)
    flow = np.asarray(flow_px, float).reshape(-1, 2)
    finite = np.isfinite(pts).all(axis=1) & np.isfinite(flow).all(axis=1)
    pts, flow = pts[finite], flow[finite]
    if len(pts) < config.min_points:
        return _empty()
    feats = pts if config.flow_weight == 0 else np.hstack([pts, config.flow_weight * flow])
    labels = DBSCAN(eps=config.eps_px, min_samples=config.min_points).fit_predict(feats)
    w, h = image_size
    m = config.border_margin_px
    speed = np.linalg.norm(flow, axis=1)
    boxes, scores, counts = [], [], []
    for lab in range(labels.max() + 1):
        member = labels == lab
        p = pts[member]
        x0, y0 = np.maximum(p.min(axis=0) - config.pad_px, 0.0)
        x1, y1 = np.minimum(p.max(axis=0) + config.pad_px, (w, h))
        bw, bh = x1 - x0, y1 - y0
        if x0 < m or y0 < m or x1 > w - m or y1 > h - m:
            continue
        if min(bw, bh) < config.min_size_px or max(bw, bh) > config.max_size_px:
            continue
        boxes.append((x0, y0, bw, bh))
        scores.append(speed[member].mean())
        counts.append(int(member.sum()))
    if not boxes:
        return _empty()
    return Detections(np.array(boxes, float), np.array(scores, float), np.array(counts, dtype=int))


def detect_moving(motion: MotionEstimate, config: DetectConfig, image_size: tuple[int, int]) -> Detections:
    """Cluster a motion estimate's outliers at their current positions (none without ``H``)."""
    if motion.H is None or not motion.outlier_mask.any():
        return _empty()
    p0 = motion.points_prev_px[motion.outlier_mask]
    p1 = motion.points_cur_px[motion.outlier_mask]
    return cluster_outliers(p1, p1 - apply_homography(motion.H, p0), config, image_size)


@dataclass(frozen=True, slots=True)
class Candidate:
    """A blob seen recently; ``hits`` holds the last ``window_frames`` frames, newest last."""

    id: int
    xywh_px: tuple[float, float, float, float]
    hits: tuple[bool, ...]
    misses: int = 0
    confirmed: bool = False


@dataclass(frozen=True, slots=True)
class CandidateSet:
    """Immutable persistency state; ``next_id`` is the injected counter for new candidates."""

    candidates: tuple[Candidate, ...] = ()
    next_id: int = 0


def carry_boxes(xywh_px: np.ndarray, h_prev_to_cur: np.ndarray | None) -> np.ndarray:
    """Boxes carried into the current image: bounding boxes of their mapped corners."""
    b = np.asarray(xywh_px, float).reshape(-1, 4)
    if h_prev_to_cur is None or len(b) == 0:
        return b.copy()
    x0, y0, x1, y1 = b[:, 0], b[:, 1], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    corners = np.stack([np.c_[x0, y0], np.c_[x1, y0], np.c_[x1, y1], np.c_[x0, y1]], axis=1)
    q = apply_homography(h_prev_to_cur, corners.reshape(-1, 2)).reshape(-1, 4, 2)
    lo, hi = q.min(axis=1), q.max(axis=1)
    return np.column_stack([lo, hi - lo])


def _greedy_match(a_xywh: np.ndarray, b_xywh: np.ndarray, max_dist_px: float) -> list[tuple[int, int]]:
    """Closest-centre-first one-to-one pairs within ``max_dist_px``."""
    if len(a_xywh) == 0 or len(b_xywh) == 0:
        return []
    ca = a_xywh[:, :2] + a_xywh[:, 2:] / 2
    cb = b_xywh[:, :2] + b_xywh[:, 2:] / 2
    d = np.linalg.norm(ca[:, None] - cb[None], axis=2)
    pairs, used_a, used_b = [], set(), set()
    for flat in np.argsort(d, axis=None, kind="stable"):
        i, j = divmod(int(flat), d.shape[1])
        if d[i, j] > max_dist_px:
            break
        if i not in used_a and j not in used_b:
            pairs.append((i, j))
            used_a.add(i)
            used_b.add(j)
    return pairs


def update_persistence(
    state: CandidateSet, detections: Detections, h_prev_to_cur: np.ndarray | None, config: DetectConfig
) -> tuple[CandidateSet, Detections]:
    """Advance the candidates by one frame; return the new state and the confirmed detections.

    Earlier boxes are carried through ``h_prev_to_cur`` (None: no motion estimate, they stay
    put) and matched to this frame's blobs by centre distance (<= ``match_dist_px``, closest
    first): centres still match a small fast car whose boxes no longer overlap. A candidate is
    confirmed once it has ``confirm_hits`` hits in its last ``window_frames`` frames and stays
    confirmed until ``max_misses`` consecutive misses drop it. Unmatched blobs start new
    candidates. Only blobs of confirmed candidates are returned.
    """
    carried = carry_boxes(np.array([c.xywh_px for c in state.candidates]).reshape(-1, 4), h_prev_to_cur)
    det_xywh = np.asarray(detections.xywh_px, float).reshape(-1, 4)
    match = dict(_greedy_match(carried, det_xywh, config.match_dist_px))
    win = config.window_frames
    out: list[Candidate] = []
    emit: list[int] = []
    for i, cand in enumerate(state.candidates):
        j = match.get(i)
        if j is None:
            if cand.misses + 1 < config.max_misses:
                box = tuple(float(v) for v in carried[i])
                hits = (cand.hits + (False,))[-win:]
                out.append(replace(cand, xywh_px=box, hits=hits, misses=cand.misses + 1))
            continue
        hits = (cand.hits + (True,))[-win:]
        confirmed = cand.confirmed or sum(hits) >= config.confirm_hits
        out.append(Candidate(cand.id, tuple(float(v) for v in det_xywh[j]), hits, 0, confirmed))
        if confirmed:
            emit.append(j)
    next_id = state.next_id
    for j in sorted(set(range(len(det_xywh))) - set(match.values())):
        confirmed = config.confirm_hits <= 1
        out.append(Candidate(next_id, tuple(float(v) for v in det_xywh[j]), (True,), 0, confirmed))
        next_id += 1
        if confirmed:
            emit.append(j)
    emit.sort()
    score, n_points = np.asarray(detections.score), np.asarray(detections.n_points)
    picked = Detections(det_xywh[emit], score[emit], n_points[emit])
    return CandidateSet(tuple(out), next_id), picked
