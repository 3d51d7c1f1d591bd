"""The per-frame orchestrator: the only stateful part of ``tracking``.

``Pipeline.step(frame, prior)`` runs the stages in data-flow order (motion compensation →
outlier clustering → persistency → association and Kalman, with the P-N cascade searching for
tracks the association left without a detection → P-N learning → re-capture of lost
targets) and returns a :class:`StepResult`. ``PipelineConfig(learning=None)`` is the paper's
MTD baseline (no appearance models). Timings are measured with an injected clock, which
never changes results, so replays and tests stay deterministic.

``step`` is ``track`` then ``learn``. A real-time caller publishes what ``track`` returns and
calls ``learn`` afterwards: nothing in this frame's tracks depends on learning, so the
appearance models (and the full-frame scans for lost targets) stay off the capture → report
path. A lost target that ``learn`` re-captures is restored in the tracker and shows in the
next frame's tracks, on either path, so both give the same results.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from tracking.config import DetectConfig, MotionConfig
from tracking.learning.cascade import LearnReport
from tracking.learning.config import LearningConfig
from tracking.learning.pool import ModelPool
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
    # P-N learning, cascade search and re-capture (paper §5); None: the MTD baseline of §4.
    learning: LearningConfig | None = field(default_factory=LearningConfig)
    # Without a telemetry prior, seed LK with the last frame pair's homography (constant image
    # motion): pans are smooth, so the seed is close and LK needs fewer pyramid levels. Used only
    # when the frame interval is within 25% of the last one; a wrong seed falls back unseeded.
    seed_with_last_motion: bool = True


@dataclass(frozen=True, slots=True)
class StepResult:
    """What one frame produced.

    ``blobs`` are this frame's raw clusters; ``detections`` those that passed persistency.
    ``motion`` is None on the first frame (nothing to compare with). ``lessons`` are this
    frame's P-N updates by track ID; ``recaptured`` the IDs of lost targets restored this
    frame: claimed by a detection (in ``tracks`` already) or found by the full-frame scan
    (tracked from the next frame on, see the module docstring). Until :meth:`Pipeline.learn`
    has run, ``lessons`` is empty, ``recaptured`` holds only the claims and the learn time is 0.
    """

    frame_index: int
    t_ns: int
    motion: MotionEstimate | None
    blobs: Detections
    detections: Detections
    tracks: tuple[Track, ...]
    timings_ms: dict[str, float]
    lessons: dict[int, LearnReport] = field(default_factory=dict)
    recaptured: tuple[int, ...] = ()


def _empty() -> Detections:
    return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=int), np.zeros((0, 2)))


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
        # Frames before the previous one, each with its homography to the previous frame:
        # what slow blobs' boxes are fitted against (DetectConfig.refine_max_baseline).
        self._older: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
        self._pool = ModelPool(self.config.learning) if self.config.learning is not None else None
        self._pending: tuple[StepResult, np.ndarray, tuple[Track, ...], tuple[Track, ...]] | None = None  # owed a learn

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
        The same as :meth:`track` followed by :meth:`learn`.
        """
        return self.learn(self.track(frame, prior))

    def track(self, frame: Frame, prior: HomographyPrior | None = None) -> StepResult:
        """Motion, detection and tracking of one frame: its tracks, final once this returns.

        Learning from it is left for :meth:`learn` (run first, if still owed, by the next call).
        """
        if self._pending is not None:
            self.learn(self._pending[0])
        t0 = self._clock()
        grey = to_grey(frame.image_bgr)
        size = (grey.shape[1], grey.shape[0])
        motion = None
        blobs = _empty()
        history: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
        t1 = t0
        if self._prev_grey is not None:
            seed = prior if prior is not None else self._motion_seed(frame.t_ns)
            motion = estimate_motion(self._prev_grey, grey, self.config.motion, seed)
            t1 = self._clock()
            history = () if motion.H is None else tuple((g, motion.H @ h_g) for g, h_g in self._older)
            blobs = detect_moving(motion, self.config.detect, size, self._prev_grey, grey, history,
                                  None if prior is None else prior.ground_from_image)
        h = motion.H if motion is not None else None
        keep = self.config.detect.refine_max_baseline - 1
        self._older = () if h is None or keep == 0 else ((self._prev_grey, h), *history)[:keep]
        self._candidates, detections = update_persistence(self._candidates, blobs, h, self.config.detect)
        t2 = self._clock()
        dt_s = 0.0 if self._prev_t_ns is None else max(frame.t_ns - self._prev_t_ns, 0) * 1e-9
        if self._pool is not None and self._prev_grey is not None and self._prev_grey.shape != grey.shape:
            self._pool = ModelPool(self.config.learning)  # models are bound to the image size
        pool = self._pool
        if pool is None:
            tracks = self._tracker.update(detections, h, dt_s, size)
        else:
            pool.begin_frame(h, dt_s, None if prior is None else prior.ground_from_image)
            tracks = self._tracker.update(detections, h, dt_s, size, search=pool.search(grey, self._prev_grey),
                                          claim=pool.claim(grey))
        t3 = self._clock()
        same_size = self._prev_grey is not None and self._prev_grey.shape == grey.shape
        self._last_h = h if same_size else None
        self._last_dt_ns = None if self._prev_t_ns is None else frame.t_ns - self._prev_t_ns
        self._prev_grey, self._prev_t_ns = grey, frame.t_ns
        timings = {"motion": (t1 - t0) * 1e3, "detect": (t2 - t1) * 1e3, "track": (t3 - t2) * 1e3,
                   "learn": 0.0, "total": (t3 - t0) * 1e3}
        claimed = tuple(pool.revived) if pool is not None else ()
        result = StepResult(frame.index, frame.t_ns, motion, blobs, detections, tracks, timings, {}, claimed)
        if pool is not None:
            self._pending = (result, grey, self._tracker.removed, self._tracker.dropped)
        return result

    def learn(self, result: StepResult) -> StepResult:
        """P-N learning from the frame :meth:`track` just returned, and one chunk of re-capture
        scan; ``result`` completed with the lessons, the re-captured IDs and the learn time.

        Idempotent: a result already learnt from (or with learning off) comes back unchanged.
        """
        if self._pending is None or self._pending[0] is not result:
            return result
        _, grey, removed, dropped = self._pending
        self._pending = None
        pool = self._pool
        assert pool is not None
        t3 = self._clock()
        lessons = pool.update(grey, result.tracks, removed, result.t_ns, dropped)
        for tid, box in pool.recapture(grey, result.tracks):
            self._tracker.restore(tid, box)  # tracked from the next frame on
        t4 = self._clock()
        timings = dict(result.timings_ms)
        timings["learn"] = (t4 - t3) * 1e3
        timings["total"] += timings["learn"]
        return dataclasses.replace(result, timings_ms=timings, lessons=lessons, recaptured=tuple(pool.revived))
