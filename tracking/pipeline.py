"""The per-frame orchestrator: the only stateful part of ``tracking``.

``Pipeline.step(frame, prior)`` runs the stages in data-flow order (motion compensation →
outlier clustering → persistency) and returns a :class:`StepResult`. The tracker stages
(association, Kalman, P-N learning) join here in later issues. Timings are measured with an
injected clock so replays and tests stay deterministic.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from tracking.config import DetectConfig, MotionConfig
from tracking.detect import CandidateSet, detect_moving, update_persistence
from tracking.motion import HomographyPrior, estimate_motion, to_grey
from tracking.types import Detections, Frame, MotionEstimate

__all__ = ["PipelineConfig", "StepResult", "Pipeline"]


@dataclass(frozen=True, slots=True)
class PipelineConfig:
    motion: MotionConfig = field(default_factory=MotionConfig)
    detect: DetectConfig = field(default_factory=DetectConfig)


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
    timings_ms: dict[str, float]


def _empty() -> Detections:
    return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=int))


class Pipeline:
    """Frame in, detections (later: tracks) out; deterministic for a given input sequence."""

    def __init__(self, config: PipelineConfig | None = None, clock: Callable[[], float] = time.perf_counter) -> None:
        self.config = config or PipelineConfig()
        self._clock = clock
        self._prev_grey: np.ndarray | None = None
        self._candidates = CandidateSet()

    def step(self, frame: Frame, prior: HomographyPrior | None = None) -> StepResult:
        """Process one frame; ``prior`` is the previous→this frame homography from telemetry."""
        t0 = self._clock()
        grey = to_grey(frame.image_bgr)
        size = (grey.shape[1], grey.shape[0])
        motion = None
        blobs = _empty()
        t1 = t0
        if self._prev_grey is not None:
            motion = estimate_motion(self._prev_grey, grey, self.config.motion, prior)
            t1 = self._clock()
            blobs = detect_moving(motion, self.config.detect, size)
        h = motion.H if motion is not None else None
        self._candidates, detections = update_persistence(self._candidates, blobs, h, self.config.detect)
        t2 = self._clock()
        self._prev_grey = grey
        timings = {"motion": (t1 - t0) * 1e3, "detect": (t2 - t1) * 1e3, "total": (t2 - t0) * 1e3}
        return StepResult(frame.index, frame.t_ns, motion, blobs, detections, timings)
