"""Track lifecycle: tentative → confirmed → coasting → removed (paper §4).

Per frame: every track is carried into the new image by the frame-to-frame homography and
predicted by the real dt; association (Algorithm 1) decides who corrects from which detection;
a track the association left without a measurement may be handed to an optional ``search``
callable (the seam for the P-N cascade, which later returns a box or None); then the pure
:func:`next_state` moves each track on, and unclaimed detections are born as tentative tracks.

IDs come from an injected iterator and are never reused. Output is deterministic for a given
input: tracks are processed and returned in ID order, births in detection order.
"""

from __future__ import annotations

import itertools
import math
import numbers
from collections import OrderedDict
from dataclasses import dataclass
from enum import Enum
from typing import Callable, Iterator

import numpy as np

from tracking.association import TrackAction, associate
from tracking.geometry import apply_homography, inside_image, intersection_area, iou_matrix, moves_against, shift_to_contain
from tracking.kalman import BoxFilter
from tracking.track_config import TrackerConfig
from tracking.types import Detections

__all__ = ["TrackState", "Track", "SearchFn", "MISSING", "Missing", "ClaimFn", "next_state", "Tracker", "PUBLISH_COAST_FRAMES", "published",
           "shown"]


class TrackState(str, Enum):
    TENTATIVE = "tentative"  # born, not yet confirmed: not published
    CONFIRMED = "confirmed"  # corrected this frame
    COASTING = "coasting"  # confirmed earlier, no measurement this frame: Kalman prediction
    REMOVED = "removed"  # timed out or left the view; its ID is never handed out again


@dataclass(frozen=True, slots=True)
class Track:
    """One target as the rest of the system sees it, in the current image's pixels.

    ``hits`` counts Object and near-gate corrections (birth included), ``misses`` consecutive frames without
    any measurement, ``coast_s`` the time since the last one; ``confidence`` is the share of
    the last ``window_frames`` frames with a measurement. ``action`` is this frame's association
    outcome and ``searched`` says the measurement came from the search seam instead.
    """

    id: int
    state: TrackState
    xywh_px: tuple[float, float, float, float]
    velocity_px_s: tuple[float, float]
    confidence: float
    age_frames: int
    hits: int
    misses: int
    coast_s: float
    action: TrackAction = TrackAction.CORRECT
    searched: bool = False
    # This frame's measurement (the associated detection, or the search result), None if none:
    # the P-expert learns from it when ``action`` is CORRECT and ``searched`` is False.
    measured_xywh_px: tuple[float, float, float, float] | None = None
    # Velocity averaged over the frames a detection measured the whole box (from the one after
    # confirmation on: the filter's velocity starts from 0), None before any: what a lost target
    # is carried on. The filter's own jumps with every box, and slows as the box is clipped
    # at the border where the target leaves the view.
    travel_velocity_px_s: tuple[float, float] | None = None
    # Restored under a lost target's ID by a full-frame scan, and not measured by a motion
    # detection since (TrackerConfig.restore_probation_s): a candidate, not yet shown.
    probation: bool = False
    # Not measured this frame, and the search looked for it with the target's appearance model
    # and did not find it (or found another track's vehicle) in more than
    # ``TrackerConfig.unseen_grace_frames`` frames in a row: the prediction is a guess the model
    # rejects, so it is not shown (``published``).
    unseen: bool = False


class Missing:
    """A search's answer: looked for the target (with its appearance model) and not found."""

    def __repr__(self) -> str:
        return "MISSING"


MISSING = Missing()
# Given a predicted track the association did not correct, return a measured xywh_px box, None
# (nothing to look with: no model of the target) or MISSING (looked, not found).
SearchFn = Callable[[Track], "np.ndarray | tuple[float, float, float, float] | Missing | None"]
# Given an unclaimed detection about to be born (its xywh_px box, and its own motion over the
# ground in px/frame, ``Detections.flow_px``, None or NaN where unknown), return the ID of a
# lost target it is (to be restored under that ID, confirmed) or None for a new ID. The third
# argument holds the IDs it must not return: every live one, except those of tracks on
# probation (a scan's restoration no detection has measured) when the detection may take one
# over (that track then ends).
ClaimFn = Callable[[np.ndarray, np.ndarray | None, frozenset[int]], int | None]


def next_state(state: TrackState, measured: bool, hits: int, age_frames: int, misses: int,
               coast_s: float, outside: bool, config: TrackerConfig, undetected_s: float = 0.0,
               detected_share: float = 1.0) -> TrackState:
    """The lifecycle rule, after this frame's counters were updated; ``undetected_s`` is the
    time since a detection (not a search) last measured the track, ``detected_share`` the
    share of its last ``share_window_frames`` frames with one (1 while it is younger)."""
    if state is TrackState.REMOVED or outside or undetected_s > config.max_undetected_s + 1e-9 \
            or detected_share < config.min_detected_share:
        return TrackState.REMOVED
    if state is TrackState.TENTATIVE:
        if hits >= config.confirm_hits:
            return TrackState.CONFIRMED
        return TrackState.REMOVED if age_frames >= config.window_frames else TrackState.TENTATIVE
    if measured:
        return TrackState.CONFIRMED
    if misses > config.max_coast_frames or coast_s > config.max_coast_s + 1e-9:
        return TrackState.REMOVED
    return TrackState.COASTING


@dataclass(slots=True)
class _Entry:
    """Mutable per-track bookkeeping; only :class:`Tracker` touches it."""

    id: int
    filt: BoxFilter
    state: TrackState
    age: int = 1
    hits: int = 1
    misses: int = 0
    coast_s: float = 0.0
    recent: tuple[bool, ...] = (True,)
    action: TrackAction = TrackAction.CORRECT
    searched: bool = False
    measured: tuple[float, float, float, float] | None = None
    undetected_s: float = 0.0
    detected: tuple[bool, ...] = ()
    n_detected: int = 1  # frames a motion detection measured it, birth included
    probation: bool = False  # restored by a scan, no detection since
    restored: bool = False  # a lost target's ID: its share waits for the whole window
    travel_v: np.ndarray | None = None  # px/s, this image's coordinates
    travel_n: int = 0  # samples in travel_v
    unseen: bool = False  # searched and not found for more than unseen_grace_frames frames in a row
    missed_looks: int = 0  # frames in a row its search looked and did not find it
    reckon_xy_px: np.ndarray | None = None  # its centre at the last detection, moved on at travel_v since
    hiding_s: float = 0.0  # time its lone blobs have come in under hide_shrink_ratio of its length, in a row

    def view(self, window: int) -> Track:
        travel = None if self.travel_v is None else (float(self.travel_v[0]), float(self.travel_v[1]))
        return Track(self.id, self.state, tuple(float(v) for v in self.filt.xywh_px),
                     tuple(float(v) for v in self.filt.velocity_px_s), sum(self.recent) / window,
                     self.age, self.hits, self.misses, self.coast_s, self.action, self.searched, self.measured,
                     travel, self.probation, self.unseen)


def _outside(xywh_px: np.ndarray, image_size: tuple[int, int], margin_px: float) -> bool:
    cx, cy = xywh_px[0] + xywh_px[2] / 2, xywh_px[1] + xywh_px[3] / 2
    w, h = image_size
    return not (-margin_px <= cx <= w + margin_px and -margin_px <= cy <= h + margin_px)


_MEASURING = (TrackAction.CORRECT, TrackAction.RESIZE, TrackAction.SPLIT, TrackAction.NEAR)
# Removed IDs whose last area the tracker keeps (newest): a restoration needs it only for the
# lost targets the model pool still holds, far fewer (ReacquireConfig.max_lost); bounded so
# memory stays flat over hours.
_LOST_AREAS_KEPT = 256


def _drop_duplicates(entries: list[_Entry], containment: float,
                     whole_max_area_ratio: float) -> tuple[list[_Entry], list[_Entry]]:
    """Split confirmed/coasting tracks into kept ones and duplicates: of two whose overlap
    covers ``containment`` of the smaller box, the larger stays where it is at most
    ``whole_max_area_ratio`` times the smaller (a search can lock onto part of a car another
    track follows, and a vehicle passing another is briefly inside its box: the sliver, or the
    one seen through, goes); a larger box than that holds several vehicles (a merge), so there,
    and between equal sizes, the one measured by a detection this frame wins, then the older
    (lower ID). A ratio of 1: detected, then older, at any size."""
    if containment > 1 or len(entries) < 2:
        return entries, []
    idx = [i for i, e in enumerate(entries) if e.state is not TrackState.TENTATIVE]
    if len(idx) < 2:
        return entries, []
    boxes = np.array([entries[i].filt.xywh_px for i in idx]).reshape(-1, 4)
    inter = intersection_area(boxes, boxes)
    area = np.maximum(boxes[:, 2] * boxes[:, 3], 1e-9)
    cover = inter / np.minimum(area[:, None], area[None, :])
    rank = sorted(range(len(idx)), key=lambda k: (not _detected(entries[idx[k]]), entries[idx[k]].id))

    def loser(a: int, b: int) -> int:  # a ranks before b
        small, big = (a, b) if area[a] < area[b] else (b, a)
        return small if area[small] < area[big] <= whole_max_area_ratio * area[small] else b

    dropped: set[int] = set()
    for a_pos, a in enumerate(rank):
        for b in rank[a_pos + 1:]:
            if a in dropped:
                break
            if b not in dropped and cover[a, b] >= containment:
                dropped.add(loser(a, b))
    gone = {idx[k] for k in dropped}
    return [e for i, e in enumerate(entries) if i not in gone], [e for i, e in enumerate(entries) if i in gone]


def _unlike(a_xywh_px: np.ndarray, b_xywh_px: np.ndarray, max_area_ratio: float) -> bool:
    """Areas differ by more than ``max_area_ratio`` (either way)."""
    a, b = float(a_xywh_px[2] * a_xywh_px[3]), float(b_xywh_px[2] * b_xywh_px[3])
    return max(a, b) > max_area_ratio * max(min(a, b), 1e-9)


def _established(e: _Entry, cfg: TrackerConfig) -> bool:
    """Motion detections measured the track in ``established_share`` of its frames or more."""
    return cfg.established_share is not None and e.n_detected >= cfg.established_share * e.age


def _extent_along(xywh_px: np.ndarray, u: np.ndarray) -> tuple[float, float]:
    """(rear, length) of a box along the unit direction ``u``: the least of its corners'
    projections on ``u``, and the box's extent along it."""
    x, y, w, h = (float(v) for v in np.asarray(xywh_px, float).reshape(4))
    rear = min(x * u[0], (x + w) * u[0]) + min(y * u[1], (y + h) * u[1])
    return rear, abs(u[0]) * w + abs(u[1]) * h


def _hiding_time_s(e: _Entry, dt_s: float, cfg: TrackerConfig) -> float:
    """How long the car takes to go behind something: its box's length along its travel at its
    travel speed; 0 when it has none, or moves under ``heading_min_speed_px`` a frame."""
    if e.travel_v is None:
        return 0.0
    speed_px_s = float(np.linalg.norm(e.travel_v))
    if speed_px_s * dt_s < max(cfg.heading_min_speed_px, 1e-9):
        return 0.0
    return _extent_along(e.filt.xywh_px, e.travel_v / speed_px_s)[1] / speed_px_s


def _going_behind(track_xywh_px: np.ndarray, blob_xywh_px: np.ndarray, travel_px_s: np.ndarray | None,
                  cfg: TrackerConfig) -> bool:
    """The blob is what a car going behind something, nose first, leaves in view: shorter along
    its travel than ``hide_shrink_ratio`` of the track's length, and its rear within
    ``hide_rear_tolerance_boxes`` of that length from the track's rear. A blob only narrower
    than the track across its travel is not (occlusion seed 0: 31x9 px blobs in 35x17 px
    tracks of cars in full view). False without a travel direction."""
    if cfg.hide_shrink_ratio is None or travel_px_s is None or not np.any(travel_px_s):
        return False
    u = np.asarray(travel_px_s, float) / float(np.linalg.norm(travel_px_s))
    rear_t, length_t = _extent_along(track_xywh_px, u)
    rear_b, length_b = _extent_along(blob_xywh_px, u)
    return (length_b < cfg.hide_shrink_ratio * length_t
            and abs(rear_b - rear_t) <= cfg.hide_rear_tolerance_boxes * length_t)


def _centres(xywh_px) -> np.ndarray:
    b = np.asarray(xywh_px, float).reshape(-1, 4)
    return b[:, :2] + b[:, 2:] / 2


def _course_bound_px(e: _Entry, dt_s: float, cfg: TrackerConfig) -> float:
    """How far from its dead-reckoned centre the car can be by now (``search_reckon_slack_boxes``
    plus ``search_reckon_accel_boxes_s2`` · t² / 2 box lengths); inf where that is not known
    (no travel velocity yet, or the gate off)."""
    if cfg.search_reckon_accel_boxes_s2 is None or e.travel_v is None or e.reckon_xy_px is None:
        return math.inf
    t_s = e.undetected_s + dt_s
    length_px = max(float(np.max(e.filt.wh_px)), 1.0)
    return length_px * (cfg.search_reckon_slack_boxes + 0.5 * cfg.search_reckon_accel_boxes_s2 * t_s * t_s)


def _on_course(entries: list[_Entry], centres_xy_px: np.ndarray, dt_s: float, cfg: TrackerConfig) -> np.ndarray:
    """(entries, centres): could each entry's car be at each centre, given its course since its
    last detection (:func:`_course_bound_px`)?"""
    c = np.asarray(centres_xy_px, float).reshape(-1, 2)
    bound = np.array([_course_bound_px(e, dt_s, cfg) for e in entries], float)
    reckon = np.array([e.reckon_xy_px if e.reckon_xy_px is not None else (0.0, 0.0) for e in entries],
                      float).reshape(-1, 2)
    return np.isinf(bound)[:, None] | (np.linalg.norm(c[None, :, :] - reckon[:, None, :], axis=2) <= bound[:, None])


def _detected(e: _Entry) -> bool:
    return e.measured is not None and not e.searched


def _taken_over(entries: list[_Entry]) -> list[_Entry]:
    """Entries with a track on probation left out where another entry now has its ID (a claim
    gave a detection the ID of a scan's unconfirmed restoration)."""
    ids = [e.id for e in entries]
    return [e for e in entries if not (e.probation and ids.count(e.id) > 1)]


class Tracker:
    """The stateful shell around association, the Kalman model and :func:`next_state`."""

    def __init__(self, config: TrackerConfig | None = None, ids: Iterator[int] | None = None) -> None:
        self.config = config or TrackerConfig()
        self._ids = ids if ids is not None else itertools.count(1)
        self._entries: list[_Entry] = []
        self._lost_area: OrderedDict[int, float] = OrderedDict()  # px², of removed IDs, newest last
        self.removed: tuple[Track, ...] = ()  # tracks removed by the last update, final state REMOVED
        # Tracks the last update removed as another's duplicate or as rarely detected: unlike
        # ``removed`` ones they are not worth re-capturing (their models are discarded).
        self.dropped: tuple[Track, ...] = ()

    def update(self, detections: Detections, h_prev_to_cur: np.ndarray | None, dt_s: float,
               image_size: tuple[int, int], search: SearchFn | None = None,
               claim: ClaimFn | None = None) -> tuple[Track, ...]:
        """Advance by one frame; return all live tracks (the caller publishes confirmed ones).

        ``h_prev_to_cur`` maps the previous image to this one (None: no estimate, states stay
        put); ``dt_s`` is the capture-time difference; ``image_size`` is (width, height).
        ``search`` measures confirmed tracks the association left without a detection;
        ``claim`` may give an unclaimed detection the ID of a lost target instead of a new one,
        and a tentative track the same, before it is ever published.
        """
        if not (isinstance(dt_s, numbers.Real) and math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"Tracker.update: dt_s must be a finite number >= 0, got {dt_s!r}")
        cfg, win = self.config, self.config.window_frames
        for e in self._entries:
            j = e.filt.carry(h_prev_to_cur)
            if e.travel_v is not None and j is not None:
                e.travel_v = j @ e.travel_v
            if e.reckon_xy_px is not None:
                if h_prev_to_cur is not None:
                    e.reckon_xy_px = apply_homography(h_prev_to_cur, e.reckon_xy_px.reshape(1, 2)).reshape(2)
                if e.travel_v is not None:
                    e.reckon_xy_px = e.reckon_xy_px + e.travel_v * float(dt_s)
            e.filt.predict(dt_s)
        det = np.asarray(detections.xywh_px, float).reshape(-1, 4)
        det_flow = (np.full((len(det), 2), np.nan) if detections.flow_px is None
                    else np.asarray(detections.flow_px, float).reshape(-1, 2))
        boxes = np.array([e.filt.xywh_px for e in self._entries]).reshape(-1, 4)
        tentative = np.array([e.state is TrackState.TENTATIVE for e in self._entries], bool)
        # A scan's restoration is shown by a detection on it, not by one up to the near gate
        # away: the whole frame offered it a look-alike, and the neighbour it returned with is
        # what the gate would hand it (out-of-view seed 0, frame 265: car 2 restored, the
        # first detection on car 1 two box lengths off, which took car 2's ID and left car 2
        # a new one).
        near_ok = np.array([not e.probation for e in self._entries], bool)
        # Where each vehicle is heading: its travel velocity, steadier than the filter's, which
        # a position-only search or a fragment can turn round (pan-convoy seed 2, frame 196).
        heading = np.array([e.filt.velocity_px_s if e.travel_v is None else e.travel_v for e in self._entries],
                           float).reshape(-1, 2)
        # A track left in a Merge takes a near detection only where its car can have got: ahead
        # of it by more than that is the car in front (pan-convoy seed 4, frame 384).
        near_course = _on_course(self._entries, _centres(det), float(dt_s), cfg) if cfg.merge_near_on_course else None
        assoc = associate(det, boxes, cfg.association, near_ok, heading, near_course, self._known_areas())

        live, removed, dropped = [], [], []
        for i, (e, act, j) in enumerate(zip(self._entries, assoc.track_action, assoc.track_det)):
            e.action, e.searched, e.unseen = TrackAction(act), False, False
            box = det[j] if e.action in _MEASURING else None
            if box is not None and e.travel_v is not None and moves_against(
                    det_flow[j], e.travel_v * float(dt_s), cfg.max_heading_deg, cfg.heading_min_speed_px):
                box = None  # a look-alike driving the other way through the track: not its car
            # A fragment (Split, or a near detection far smaller or larger than the track) may
            # be a part of the target or a neighbour: the search (the cascade knows the target's
            # look) goes first and the detection is the fallback. An Object, a lone resized blob
            # or a near detection of the track's size is taken as the target's own.
            part = box is not None and (e.action is TrackAction.SPLIT or (e.action is TrackAction.NEAR and _unlike(
                box, e.filt.xywh_px, cfg.association.resize_max_area_ratio)))
            if (box is None or part) and search is not None and e.state is not TrackState.TENTATIVE:
                found = search(e.view(win))
                looked = found is MISSING
                found = None if looked else found
                if found is not None and cfg.search_exclusive_iou is not None and len(boxes) > 1:
                    # Where another confirmed track is predicted, the find is that track's
                    # vehicle (a look-alike passing close); taken, the two would be duplicates
                    # and one of them dropped.
                    others = boxes[(np.arange(len(boxes)) != i) & ~tentative]
                    if len(others) and iou_matrix(np.asarray(found, float).reshape(1, 4), others).max() >= (
                            cfg.search_exclusive_iou):
                        found, looked = None, True
                if found is not None and not _on_course([e], _centres(found), float(dt_s), cfg)[0, 0]:
                    found, looked = None, True  # the occluder or the ground the car went behind
                if found is not None:
                    box, e.searched = np.asarray(found, float).reshape(4), True
                if looked and box is None:
                    e.missed_looks += 1
                    e.unseen = e.missed_looks > cfg.unseen_grace_frames
            if box is not None:
                e.missed_looks = 0
            # A motion detection's corners move with the vehicle whatever part of it the blob
            # holds: their flow measures the velocity (a search's box has none).
            v_meas = det_flow[j] / dt_s if box is not None and not e.searched and dt_s > 0 else None
            shrunk = (box is not None and e.action is TrackAction.RESIZE and not e.searched
                      and _going_behind(e.filt.xywh_px, box, e.travel_v, cfg))
            e.hiding_s = e.hiding_s + float(dt_s) if shrunk else 0.0
            hiding = shrunk and e.hiding_s <= _hiding_time_s(e, float(dt_s), cfg) + 1e-9
            if (part and not e.searched and cfg.contain_fragments) or hiding:
                # No search confirmed it: only part of the target (or a blob around it) was seen,
                # or the part of a car going behind something (hide_shrink_ratio).
                e.filt.correct(shift_to_contain(e.filt.xywh_px, box), update_size=False, velocity_px_s=v_meas)
            elif box is not None and e.action is TrackAction.RESIZE and not e.searched and cfg.contain_resize:
                e.filt.correct_resized(box, velocity_px_s=v_meas)  # moved only as far as its new size must
            elif box is not None:
                e.filt.correct(box, update_size=e.searched or e.action is not TrackAction.SPLIT, velocity_px_s=v_meas)
            e.measured = None if box is None else tuple(float(v) for v in box)
            measured = box is not None
            e.age += 1
            e.hits += int(e.action in (TrackAction.CORRECT, TrackAction.NEAR))
            e.misses = 0 if measured else e.misses + 1
            e.coast_s = 0.0 if measured else e.coast_s + float(dt_s)
            e.recent = (e.recent + (measured,))[-win:]
            outside = _outside(e.filt.xywh_px, image_size, cfg.exit_margin_px)
            detected = measured and not e.searched  # a motion detection, not a cascade search
            if detected and e.hits > cfg.confirm_hits and inside_image(box, image_size, 0.5):
                # The plain mean of the first samples, then exponential: no one sample dominates.
                e.travel_n += 1
                v = e.filt.velocity_px_s
                weight = max(cfg.travel_alpha, 1.0 / e.travel_n)
                e.travel_v = v if e.travel_v is None else e.travel_v + weight * (v - e.travel_v)
            e.n_detected += int(detected)
            if detected:
                e.reckon_xy_px = np.asarray(e.filt.kf.x[:2], float).reshape(2).copy()
            e.undetected_s = 0.0 if detected else e.undetected_s + float(dt_s)
            e.probation = e.probation and not detected
            e.detected = (e.detected + (detected,))[-cfg.share_window_frames:]
            judged = cfg.share_window_frames if e.restored or cfg.share_min_frames is None else cfg.share_min_frames
            # A track detected in established_share of its life is no phantom: the share rule
            # does not judge it (max_undetected_s still ends it), and when it ends it is lost.
            share = (1.0 if _established(e, cfg) or len(e.detected) < judged
                     else sum(e.detected) / len(e.detected))
            unshown = e.state is TrackState.TENTATIVE
            e.state = next_state(e.state, measured, e.hits, e.age, e.misses, e.coast_s, outside, cfg, e.undetected_s,
                                 share)
            confirming = unshown and e.state is TrackState.CONFIRMED and cfg.claim_when_confirmed
            if (e.state is TrackState.TENTATIVE or confirming) and box is not None and claim is not None:
                # Not yet published: a lost target may still claim it (its first detection
                # may have been a fragment the lost model did not recognise).
                old = claim(box, det_flow[j], frozenset(x.id for x in self._entries))
                if old is not None:
                    e.id, e.state, e.hits = int(old), TrackState.CONFIRMED, max(e.hits, cfg.confirm_hits)
                    e.restored = True
                    lost = self._lost_area.get(e.id, 0.0)
                    if lost > 0 and e.filt.wh_px[0] * e.filt.wh_px[1] > cfg.association.resize_max_area_ratio * lost:
                        # Born of a blob that held the target and a neighbour (pan-convoy seed 3,
                        # frame 381: two cars back in view, 56x23): the detection the claim was
                        # judged on is the target's size, not the pair's the track was smoothing.
                        e.filt.wh_px = np.asarray(box[2:], float).copy()
            if e.probation and cfg.restore_probation_s and e.undetected_s > cfg.restore_probation_s + 1e-9:
                e.state = TrackState.REMOVED
            if e.state is TrackState.REMOVED:
                # Rarely detected: most likely never a vehicle (parallax), so not worth re-capturing;
                # but a restoration no detection confirmed goes back among the lost, and so does
                # a car the detector merged with a neighbour (its track lies inside their blob),
                # and an established one (its share is not judged).
                rare = share < cfg.min_detected_share and not e.probation and not (
                    cfg.share_lost_in_merge and e.action is TrackAction.MERGE)
                (dropped if rare else removed).append(e)
                if not rare:  # the size a restoration from a fragment is judged by
                    self._lost_area[e.id] = float(e.filt.wh_px[0] * e.filt.wh_px[1])
                    self._lost_area.move_to_end(e.id)
                    while len(self._lost_area) > _LOST_AREAS_KEPT:
                        self._lost_area.popitem(last=False)
            else:
                live.append(e)
        live, dup = _drop_duplicates(live, cfg.duplicate_containment,
                                     cfg.association.resize_max_area_ratio if cfg.duplicate_keeps_whole else 1.0)
        for e in dup:
            e.state = TrackState.REMOVED
        dropped += dup

        first = TrackState.CONFIRMED if cfg.confirm_hits <= 1 else TrackState.TENTATIVE
        for j in assoc.new_dets:
            taken = frozenset([e.id for e in live if not e.probation] + [e.id for e in removed + dropped])
            old = claim(det[j], det_flow[j], taken) if claim is not None else None
            if old is not None:
                live = _taken_over(live + [self._restored(int(old), det[j], searched=False, live=live)])
            else:
                entry = _Entry(next(self._ids), BoxFilter(det[j], cfg.kalman), first)
                entry.measured = tuple(float(v) for v in det[j])
                live.append(entry)
        self._entries = sorted(live, key=lambda e: e.id)
        self.removed = tuple(e.view(win) for e in removed)
        self.dropped = tuple(e.view(win) for e in dropped)
        return self.tracks

    def _known_areas(self) -> np.ndarray:
        """Per entry, the area a fresh restoration from a fragment is judged by (0: its box's);
        see ``TrackerConfig.restored_resize_frames``. The window counts the entry's age: from
        the restoration for a detection or scan restored as a new entry, from its birth for a
        tentative track a lost target claimed (it has what is left of the window)."""
        cfg = self.config
        out = np.zeros(len(self._entries))
        for i, e in enumerate(self._entries):
            lost = self._lost_area.get(e.id, 0.0)
            if e.restored and e.age <= cfg.restored_resize_frames and (
                    e.filt.wh_px[0] * e.filt.wh_px[1] * cfg.restored_fragment_ratio <= lost):
                out[i] = lost
        return out

    def _restored(self, track_id: int, xywh_px: np.ndarray, searched: bool,
                  live: list[_Entry] | None = None) -> _Entry:
        """A confirmed entry for a restored ID. Given this frame's ``live`` entries, a track on
        probation there may hold the ID (a claim takes it over); otherwise none may."""
        holders = self._entries if live is None else [e for e in live if not e.probation]
        if any(e.id == track_id for e in holders):
            raise ValueError(f"Tracker: ID {track_id} is live; a lost target cannot be restored over it")
        cfg = self.config
        e = _Entry(track_id, BoxFilter(np.asarray(xywh_px, float), cfg.kalman), TrackState.CONFIRMED,
                   hits=cfg.confirm_hits, searched=searched, probation=searched, restored=True)
        e.measured = tuple(float(v) for v in np.asarray(xywh_px, float).reshape(4))
        return e

    def restore(self, track_id: int, xywh_px: np.ndarray) -> Track:
        """Re-insert a lost target found by a full-frame scan, under its old ID and confirmed
        (it was confirmed before it was lost); velocity starts at zero. It is on probation
        (``TrackerConfig.restore_probation_s``) until a detection measures it."""
        e = self._restored(int(track_id), xywh_px, searched=True)
        self._entries = sorted(self._entries + [e], key=lambda x: x.id)
        return e.view(self.config.window_frames)

    @property
    def tracks(self) -> tuple[Track, ...]:
        """All live tracks as of the last update."""
        return tuple(e.view(self.config.window_frames) for e in self._entries)


PUBLISH_COAST_FRAMES = 25
"""How long a coasting track is still published (1 s at 25 fps, the default coast limit).
Measured on egtest01: with 5 frames the target is "lost" at its first 6-frame detection gap
(paper recall 0.004); with 25, recall 0.73 and mean IoU 0.60; the simulated MOTA costs 0-0.35
(orbit most), as predictions count as false positives where they drift."""


def published(tracks: tuple[Track, ...], max_coast_frames: int = PUBLISH_COAST_FRAMES) -> list[Track]:
    """The tracks shown to the outside (``--tracks-out``, the record's published rows): confirmed
    ones, and coasting ones for at most ``max_coast_frames`` frames unless their appearance
    model has looked for them and not found them for more than a few frames in a row
    (``Track.unseen``, ``TrackerConfig.unseen_grace_frames``); not a scan's
    restoration until a motion detection has measured it (``Track.probation``).

    A scan's restoration: the full-frame scan offers chance look-alikes on static texture, which
    the probation ends after a second; shown meanwhile, each was a second of a false target
    (full system, bench.track's clips, seeds 0-3: MOTA summed over the 20 runs 8.29 -> 8.77,
    IDF1 11.45 -> 11.60, none worse; out-of-view's re-captures as before, the true ones shown
    from the detection that confirms them).

    Unseen: the prediction of a car that went under a tree or behind a truck, which the
    cascade and median flow both failed to find, is a guess the model rejects; of the coasting
    boxes shown before this rule (full system, the same 20 runs), 15% had IoU >= 0.5 with a
    vehicle and a third under 0.1 with every one. Hidden: MOTA summed 9.74 -> 10.05 (occlusion
    0.17 -> 0.22 mean of 4 seeds, busy 0.11 -> 0.13), IDF1 12.38 -> 12.44, no run worse by
    more than 0.003; egtest01 unchanged (recall 1.00). The paper's single-target recall ends at
    the first frame without the target's box, and pays (bench.pntrack, full system): busy
    vehicle 1 1.00 -> 0.37 (its first unseen coasting frame), truck4 0.15 -> 0.11 (0-based
    frame 207 instead of 217), orbit vehicle 3 0.31 -> 0.30. Without a model
    (the MTD configuration, or a target too small for one) coasting boxes are shown as before:
    the paper's recall counts the first frame without a box as drift. The grace of
    ``unseen_grace_frames`` (3) buys single-target rows back from a search that misses the car
    for a frame or two, at part of the MOT gain (see the field; bench.pntrack on 2f2a927: busy
    vehicle 1 back to 1.00, egtest01 1.00, truck4 0.25). The MAVLink camera
    (``companion.app``) still reports a coasting target, as COASTING.
    """
    return [t for t in tracks if shown(t.state, t.misses, t.probation, t.unseen, max_coast_frames)]


def shown(state: TrackState, misses: int, probation: bool = False, unseen: bool = False,
          max_coast_frames: int = PUBLISH_COAST_FRAMES) -> bool:
    """:func:`published`'s rule for one track's fields (also what a recorded track is judged by)."""
    return not probation and (state is TrackState.CONFIRMED or (
        state is TrackState.COASTING and misses <= max_coast_frames and not unseen))
