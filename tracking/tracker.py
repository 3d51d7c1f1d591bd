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
from dataclasses import dataclass
from enum import Enum
from typing import Callable, Iterator

import numpy as np

from tracking.association import TrackAction, associate
from tracking.kalman import BoxFilter
from tracking.track_config import TrackerConfig
from tracking.types import Detections

__all__ = ["TrackState", "Track", "SearchFn", "next_state", "Tracker", "PUBLISH_COAST_FRAMES", "published"]


class TrackState(str, Enum):
    TENTATIVE = "tentative"  # born, not yet confirmed: not published
    CONFIRMED = "confirmed"  # corrected this frame
    COASTING = "coasting"  # confirmed earlier, no measurement this frame: Kalman prediction
    REMOVED = "removed"  # timed out or left the view; its ID is never handed out again


@dataclass(frozen=True, slots=True)
class Track:
    """One target as the rest of the system sees it, in the current image's pixels.

    ``hits`` counts Object corrections (birth included), ``misses`` consecutive frames without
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


# Given a predicted track the association did not correct, return a measured xywh_px box or None.
SearchFn = Callable[[Track], np.ndarray | tuple[float, float, float, float] | None]


def next_state(state: TrackState, measured: bool, hits: int, age_frames: int, misses: int,
               coast_s: float, outside: bool, config: TrackerConfig) -> TrackState:
    """The lifecycle rule, after this frame's counters were updated."""
    if state is TrackState.REMOVED or outside:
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

    def view(self, window: int) -> Track:
        return Track(self.id, self.state, tuple(float(v) for v in self.filt.xywh_px),
                     tuple(float(v) for v in self.filt.velocity_px_s), sum(self.recent) / window,
                     self.age, self.hits, self.misses, self.coast_s, self.action, self.searched)


def _outside(xywh_px: np.ndarray, image_size: tuple[int, int], margin_px: float) -> bool:
    cx, cy = xywh_px[0] + xywh_px[2] / 2, xywh_px[1] + xywh_px[3] / 2
    w, h = image_size
    return not (-margin_px <= cx <= w + margin_px and -margin_px <= cy <= h + margin_px)


class Tracker:
    """The stateful shell around association, the Kalman model and :func:`next_state`."""

    def __init__(self, config: TrackerConfig | None = None, ids: Iterator[int] | None = None) -> None:
        self.config = config or TrackerConfig()
        self._ids = ids if ids is not None else itertools.count(1)
        self._entries: list[_Entry] = []
        self.removed: tuple[Track, ...] = ()  # tracks removed by the last update, final state REMOVED

    def update(self, detections: Detections, h_prev_to_cur: np.ndarray | None, dt_s: float,
               image_size: tuple[int, int], search: SearchFn | None = None) -> tuple[Track, ...]:
        """Advance by one frame; return all live tracks (the caller publishes confirmed ones).

        ``h_prev_to_cur`` maps the previous image to this one (None: no estimate, states stay
        put); ``dt_s`` is the capture-time difference; ``image_size`` is (width, height).
        """
        if not (isinstance(dt_s, numbers.Real) and math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"Tracker.update: dt_s must be a finite number >= 0, got {dt_s!r}")
        cfg, win = self.config, self.config.window_frames
        for e in self._entries:
            e.filt.carry(h_prev_to_cur)
            e.filt.predict(dt_s)
        det = np.asarray(detections.xywh_px, float).reshape(-1, 4)
        boxes = np.array([e.filt.xywh_px for e in self._entries]).reshape(-1, 4)
        assoc = associate(det, boxes, cfg.association)

        live, removed = [], []
        for e, act, j in zip(self._entries, assoc.track_action, assoc.track_det):
            e.action, e.searched = TrackAction(act), False
            box = det[j] if e.action in (TrackAction.CORRECT, TrackAction.RESIZE, TrackAction.SPLIT) else None
            if box is None and search is not None and e.state is not TrackState.TENTATIVE:
                found = search(e.view(win))
                if found is not None:
                    box, e.searched = np.asarray(found, float).reshape(4), True
            if box is not None:
                e.filt.correct(box, update_size=e.action is not TrackAction.SPLIT)
            measured = box is not None
            e.age += 1
            e.hits += int(e.action is TrackAction.CORRECT)
            e.misses = 0 if measured else e.misses + 1
            e.coast_s = 0.0 if measured else e.coast_s + float(dt_s)
            e.recent = (e.recent + (measured,))[-win:]
            outside = _outside(e.filt.xywh_px, image_size, cfg.exit_margin_px)
            e.state = next_state(e.state, measured, e.hits, e.age, e.misses, e.coast_s, outside, cfg)
            (removed if e.state is TrackState.REMOVED else live).append(e)

        first = TrackState.CONFIRMED if cfg.confirm_hits <= 1 else TrackState.TENTATIVE
        for j in assoc.new_dets:
            live.append(_Entry(next(self._ids), BoxFilter(det[j], cfg.kalman), first))
        self._entries = live
        self.removed = tuple(e.view(win) for e in removed)
        return tuple(e.view(win) for e in live)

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
    """The tracks shown to the outside (``--tracks-out``, MAVLink): confirmed ones, and coasting
    ones for at most ``max_coast_frames`` frames."""
    return [
        t for t in tracks
        if t.state is TrackState.CONFIRMED or (t.state is TrackState.COASTING and t.misses <= max_coast_frames)
    ]
