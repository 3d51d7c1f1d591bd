"""The per-frame orchestrator: the only stateful part of ``tracking``.

``Pipeline.step(frame, prior)`` runs the stages in data-flow order (motion compensation →
outlier clustering → persistency) and returns a :class:`StepResult`. The tracker stages
(association, Kalman, P-N learning) join here in later issues. Timings are measured with an
injected clock so replays and tests stay deterministic.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from tracking.config import DetectConfig, MotionConfig
from tracking.detect import CandidateSet, detect_moving, update_persistence
from tracking.motion import HomographyPrior, estimate_motion, to_grey
from tracking.track_config import TrackerConfig
from tracking.tracker import Track, Tracker
from tracking.types import Detections, Frame, MotionEstimate

__all__ = ["PipelineConfig", "StepResult", "Pipeline"]


@dataclass(frozen=True, slots=True)
class PipelineConfig:
    motion: MotionConfig = field(default_factory=MotionConfig)
    detect: DetectConfig = field(default_factory=DetectConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    # Without a telemetry prior, seed LK with the last frame pair's homography (constant image
    # motion): pans are smooth, so the seed is close and LK needs fewer pyramid levels. Used only
    # when the frame interval is within 25% of the last one; a wrong seed falls back unseeded.
    seed_with_last_motion: bool = True


@dataclass(frozen=True, slots=True)
class StepResult:
    """What one frame produced.

    ``blobs`` are this frame's raw clusters; ``detections`` those that passed persistency.
    ``motion`` is None on the first frame (nothing to compare with).
    """

    frame_index: int
    t_ns: int
    motion: MotionEstimate | None
    blobs: Detections
    detections: Detections
    tracks: tuple[Track, ...]
    timings_ms: dict[str, float]


def _empty() -> Detections:
    return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=int))


class Pipeline:
    """Frame in, detections and tracks out; deterministic for a given input sequence."""

    def __init__(
        self,
        config: PipelineConfig | None = None,
        clock: Callable[[], float] = time.perf_counter,
        ids: Iterator[int] | None = None,
    ) -> None:
        self.config = config or PipelineConfig()
        self._clock = clock
        self._tracker = Tracker(self.config.tracker, ids=ids if ids is not None else itertools.count(1))
        self._prev_grey: np.ndarray | None = None
        self._prev_t_ns: int | None = None
        self._last_h: np.ndarray | None = None
        self._last_dt_ns: int | None = None
        self._candidates = CandidateSet()

    def _motion_seed(self, t_ns: int) -> HomographyPrior | None:
        """The last homography as a (non-confident) seed, when the frame rate held steady."""
        if not self.config.seed_with_last_motion or self._last_h is None or self._prev_t_ns is None:
            return None
        dt, last = t_ns - self._prev_t_ns, self._last_dt_ns
        if last is None or last <= 0 or not 0.75 * last <= dt <= 1.25 * last:
            return None
        return HomographyPrior(self._last_h, confident=False)

    def step(self, frame: Frame, prior: HomographyPrior | None = None) -> StepResult:
        """Process one frame; ``prior`` is the previous→this frame homography from telemetry.

        Without one, the last frame pair's homography seeds LK (see ``seed_with_last_motion``).
        """
        t0 = self._clock()
        grey = to_grey(frame.image_bgr)
        size = (grey.shape[1], grey.shape[0])
        motion = None
        blobs = _empty()
        t1 = t0
        if self._prev_grey is not None:
            seed = prior if prior is not None else self._motion_seed(frame.t_ns)
            motion = estimate_motion(self._prev_grey, grey, self.config.motion, seed)
            t1 = self._clock()
            blobs = detect_moving(motion, self.config.detect, size, self._prev_grey, grey)
        h = motion.H if motion is not None else None
        self._candidates, detections = update_persistence(self._candidates, blobs, h, self.config.detect)
        t2 = self._clock()
        dt_s = 0.0 if self._prev_t_ns is None else max(frame.t_ns - self._prev_t_ns, 0) * 1e-9
        tracks = tuple(self._tracker.update(detections, h, dt_s, size))
        t3 = self._clock()
        same_size = self._prev_grey is not None and self._prev_grey.shape == grey.shape
        self._last_h = h if same_size else None
        self._last_dt_ns = None if self._prev_t_ns is None else frame.t_ns - self._prev_t_ns
        self._prev_grey, self._prev_t_ns = grey, frame.t_ns
        timings = {"motion": (t1 - t0) * 1e3, "detect": (t2 - t1) * 1e3, "track": (t3 - t2) * 1e3, "total": (t3 - t0) * 1e3}
        return StepResult(frame.index, frame.t_ns, motion, blobs, detections, tracks, timings)
