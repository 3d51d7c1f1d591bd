"""Overlap-rate data association (paper §4.1, Algorithm 1), pure and vectorised.

For every (track, detection) pair ``R_D = |D∩T|/|D|`` and ``R_T = |D∩T|/|T|`` give a flag:
both high → Object; R_D high only → Split (the detection is a fragment inside the track);
R_T high only → Merge (the track lies inside the detection); both low but touching → Weak;
no overlap → NA. "High" is ``>= TH``: Algorithm 1 leaves equality open.

Flags are per pair; :func:`associate` turns them into one action per track and one status per
detection, in this order (each step sees only what the earlier ones left free):

1. Object: one-to-one, highest IoU first (ties: lower track, then lower detection index). A
   detection that is some track's Object but lost the conflict is suppressed, not born: it
   duplicates a matched track.
2. Resize (``lone_as_resize``): a Split or Merge pair whose track and detection claim nothing
   else, and whose areas differ by at most ``resize_max_area_ratio``, is one target whose blob
   grew or shrank; the track corrects from it. A lone Split has its own, looser bound
   (``split_resize_max_area_ratio``): a track left oversized by a merge shrinks back to its car.
   A track may bring a ``known_area_px2`` larger than its box (the tracker's: a lost target
   restored from a fragment of its car): the area bound is then judged against that.
3. Merge: a free track inside a detection does not correct from it (with several tracks inside
   one blob, its centroid belongs to none); it coasts and, later, the P-N cascade searches. A
   detection around any track is suppressed.
4. Split: a free track (with ``merge_takes_own``, one left in a Merge too) keeps its best
   fragment, the one covering most of the track (largest ``|D∩T| = R_D·|D|``, which also
   carries the most corners); a fragment serves one track, largest intersection first. All
   other fragments are suppressed: no tracks are born inside a track.
5. Near (``near_gate`` > 0; not in the paper): a track still free takes the closest detection
   still new whose centre lies within ``near_gate`` track sizes of its prediction. Small boxes
   fall below TH overlap after a few pixels of prediction error; without this step the drifted
   track coasts while the same car is born again beside it, which is what ruins the MTD
   baseline's identities. It counts as a hit for confirmation, but it is not an Object: the
   P-expert does not learn from it. ``near_gate = 0`` is Algorithm 1. With ``merge_takes_own``
   a track left in a Merge competes here too: its car was also detected on its own beside the
   blob it lies in, and that detection is its (the blob is another car's, or a merged blob
   the persistency rule carried over from an earlier frame); left new, it would be born again
   beside its own track, or claimed by a lost look-alike. With ``merge_near_ahead`` such a
   track takes a detection clear of the blob it lies in only ahead of it along its
   ``heading``: behind it, in a convoy, is the next car; inside the blob too, once more than
   ``merge_near_behind_max_boxes`` track sizes behind (the blob's rear end is the car behind,
   detected on its own); ``near_course`` (the tracker's: where
   the car's course since its last detection can have taken it) narrows that to where it can
   be: ahead by more than a car can drive is the car in front. ``associate``'s ``near_ok``
   leaves some tracks out of this step (the tracker's scan restorations on probation).
6. Weak: NA for the track; for the detection, NA too unless ``weak_blocks_birth``.
7. What is left is NA: a new candidate.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from tracking.geometry import intersection_area, iou_matrix, overlap_ratios
from tracking.track_config import AssociationConfig

__all__ = ["Flag", "TrackAction", "DetStatus", "Association", "overlap_flags", "associate"]


class Flag(IntEnum):
    """Algorithm 1's relation of one (track, detection) pair; WEAK is our name for touching-but-NA."""

    NA = 0
    OBJECT = 1
    SPLIT = 2
    MERGE = 3
    WEAK = 4


class TrackAction(IntEnum):
    """What a track does with this frame's detections."""

    COAST = 0  # nothing usable: predict (and search)
    CORRECT = 1  # Object: correct position and size from ``track_det``
    RESIZE = 2  # lone Split/Merge: correct from ``track_det``, but it is not an Object hit
    SPLIT = 3  # fragments: ``track_det`` is the best one (its centroid, not its size)
    MERGE = 4  # inside ``track_det`` with no right to it: predict (and search)
    NEAR = 5  # no overlap, but ``track_det`` is the closest new detection within the near gate


class DetStatus(IntEnum):
    NEW = 0  # no relation to any track: a new candidate
    USED = 1  # some track corrects from it (Object, Resize or best fragment)
    SUPPRESSED = 2  # belongs to a track but is not used: extra fragment, merged blob, lost conflict


@dataclass(frozen=True, slots=True)
class Association:
    """One frame's decisions. ``track_det[i]`` is the detection behind track i's action (-1: none)."""

    flags: np.ndarray  # (n_tracks, n_dets) Flag values
    track_action: np.ndarray  # (n_tracks,) TrackAction values
    track_det: np.ndarray  # (n_tracks,) int, -1 for none
    det_status: np.ndarray  # (n_dets,) DetStatus values

    @property
    def new_dets(self) -> np.ndarray:
        return np.flatnonzero(self.det_status == DetStatus.NEW)

    @property
    def suppressed_dets(self) -> np.ndarray:
        return np.flatnonzero(self.det_status == DetStatus.SUPPRESSED)


def overlap_flags(r_d: np.ndarray, r_t: np.ndarray, th: float) -> np.ndarray:
    """Algorithm 1 for all pairs at once; ``>= th`` counts as high."""
    hd, ht = np.asarray(r_d) >= th, np.asarray(r_t) >= th
    touch = (np.asarray(r_d) > 0) | (np.asarray(r_t) > 0)
    return np.select([hd & ht, hd & ~ht, ~hd & ht, touch],
                     [Flag.OBJECT, Flag.SPLIT, Flag.MERGE, Flag.WEAK], Flag.NA).astype(np.int8)


def _greedy(score: np.ndarray, valid: np.ndarray) -> list[tuple[int, int]]:
    """One-to-one pairs among ``valid``, highest score first; ties by row-major index."""
    rows, cols = np.nonzero(valid)
    order = np.lexsort((cols, rows, -score[rows, cols]))
    pairs, used_r, used_c = [], set(), set()
    for i, j in zip(rows[order].tolist(), cols[order].tolist()):
        if i not in used_r and j not in used_c:
            pairs.append((i, j))
            used_r.add(i)
            used_c.add(j)
    return pairs


def _behind_merge(action: np.ndarray, track_det: np.ndarray, d: np.ndarray, ct: np.ndarray, cd: np.ndarray,
                  heading: np.ndarray | None, size_px: np.ndarray, behind_max_boxes: float | None) -> np.ndarray:
    """(tracks, dets): the detections a track left in a Merge may not take as near ones: those
    clear of the blob it lies in and not ahead of it along its ``heading`` (all clear of the
    blob where the heading is unknown), and those more than ``behind_max_boxes`` of its
    ``size_px`` behind it along its heading (None: none inside the blob refused)."""
    out = np.zeros((len(ct), len(cd)), bool)
    rows = np.flatnonzero(action == TrackAction.MERGE)
    if len(rows) == 0:
        return out
    clear = intersection_area(d[track_det[rows]], d) <= 0  # (merge rows, dets)
    if heading is None:
        out[rows] = clear
        return out
    v = np.asarray(heading, float).reshape(-1, 2)[rows]
    speed = np.linalg.norm(v, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        along = np.einsum("tdk,tk->td", cd[None, :, :] - ct[rows, None, :], v / speed[:, None])  # NaN: unknown
    out[rows] = clear & ~(along > 0)
    if behind_max_boxes is not None:
        out[rows] |= along < -behind_max_boxes * np.asarray(size_px, float)[rows, None]
    return out


def associate(det_xywh_px: np.ndarray, trk_xywh_px: np.ndarray, config: AssociationConfig,
              near_ok: np.ndarray | None = None, heading: np.ndarray | None = None,
              near_course: np.ndarray | None = None, known_area_px2: np.ndarray | None = None) -> Association:
    """Flags and their resolution between this frame's detections and the predicted track boxes.

    ``near_ok`` (per track, default all): the tracks that may take a near detection (step 5).
    ``heading`` (tracks, 2; NaN rows for unknown, default all unknown): the direction each
    track's vehicle travels in the image, which decides what lies ahead of a track left in a
    Merge (``merge_near_ahead``). ``near_course`` (tracks, dets; default all True): the
    detections a track left in a Merge may take as near ones. ``known_area_px2`` (per track,
    default none): an area the track's target is known to have; where larger than its box's,
    the resize bound (step 2) is judged against it."""
    d = np.asarray(det_xywh_px, float).reshape(-1, 4)
    t = np.asarray(trk_xywh_px, float).reshape(-1, 4)
    r_d, r_t = overlap_ratios(d, t)
    flags = overlap_flags(r_d, r_t, config.overlap_th)
    action = np.full(len(t), TrackAction.COAST, np.int8)
    track_det = np.full(len(t), -1, np.intp)
    status = np.full(len(d), DetStatus.NEW, np.int8)

    def assign(pairs: list[tuple[int, int]], act: TrackAction) -> None:
        for i, j in pairs:
            action[i], track_det[i], status[j] = act, j, DetStatus.USED

    obj = flags == Flag.OBJECT
    assign(_greedy(iou_matrix(t, d), obj), TrackAction.CORRECT)
    status[obj.any(axis=0) & (status == DetStatus.NEW)] = DetStatus.SUPPRESSED

    claims = obj | (flags == Flag.SPLIT) | (flags == Flag.MERGE)
    free_t = action == TrackAction.COAST
    if config.lone_as_resize:
        lone = claims & ~obj & (claims.sum(axis=1) == 1)[:, None] & (claims.sum(axis=0) == 1)[None, :]
        area_t, area_d = t[:, 2] * t[:, 3], d[:, 2] * d[:, 3]
        if known_area_px2 is not None:
            area_t = np.maximum(area_t, np.asarray(known_area_px2, float).reshape(len(t)))
        ratio = np.maximum(area_t[:, None], area_d[None, :]) / np.maximum(np.minimum(area_t[:, None], area_d[None, :]), 1e-9)
        limit = np.where(flags == Flag.SPLIT, config.split_resize_max_area_ratio, config.resize_max_area_ratio)
        lone &= ratio <= limit
        assign([(int(i), int(j)) for i, j in zip(*np.nonzero(lone & free_t[:, None]))], TrackAction.RESIZE)
        free_t = action == TrackAction.COAST

    merge = (flags == Flag.MERGE) & free_t[:, None]
    for i in np.flatnonzero(merge.any(axis=1)):
        action[i], track_det[i] = TrackAction.MERGE, int(np.argmax(np.where(merge[i], r_t[i], -1.0)))
    status[(flags == Flag.MERGE).any(axis=0) & (status == DetStatus.NEW)] = DetStatus.SUPPRESSED
    takers = [TrackAction.COAST, TrackAction.MERGE] if config.merge_takes_own else [TrackAction.COAST]
    free_t = np.isin(action, takers)

    split = flags == Flag.SPLIT
    inter = r_d * (d[:, 2] * d[:, 3])[None, :]
    assign(_greedy(inter, split & free_t[:, None] & (status == DetStatus.NEW)[None, :]), TrackAction.SPLIT)
    status[split.any(axis=0) & (status == DetStatus.NEW)] = DetStatus.SUPPRESSED

    free_t = np.isin(action, takers)
    new_d = status == DetStatus.NEW
    if config.near_gate > 0 and free_t.any() and new_d.any():
        ct = t[:, :2] + t[:, 2:] / 2
        cd = d[:, :2] + d[:, 2:] / 2
        size = np.maximum(t[:, 2], t[:, 3])[:, None]
        dist = np.linalg.norm(ct[:, None, :] - cd[None, :, :], axis=2) / np.maximum(size, 1e-9)
        near = (dist <= config.near_gate) & (size > 0) & free_t[:, None] & new_d[None, :]
        if config.merge_near_ahead:
            near &= ~_behind_merge(action, track_det, d, ct, cd, heading, size[:, 0], config.merge_near_behind_max_boxes)
        if near_course is not None:
            near &= np.asarray(near_course, bool).reshape(len(t), len(d)) | (action != TrackAction.MERGE)[:, None]
        if near_ok is not None:
            near &= np.asarray(near_ok, bool).reshape(-1, 1)
        assign(_greedy(-dist, near), TrackAction.NEAR)

    if config.weak_blocks_birth:
        status[(flags == Flag.WEAK).any(axis=0) & (status == DetStatus.NEW)] = DetStatus.SUPPRESSED
    return Association(flags, action, track_det, status)
