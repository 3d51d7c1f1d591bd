"""ModelPool's per-frame work caps: bounded births and lessons, shared fairly among targets."""

from __future__ import annotations

import numpy as np

from tracking.learning.config import LearningConfig
from tracking.learning.pool import ModelPool
from tracking.tracker import Track, TrackAction, TrackState

from .scenes import box, car, ground, paste


def _track(tid: int, xywh_px: np.ndarray) -> Track:
    b = tuple(float(v) for v in xywh_px)
    return Track(tid, TrackState.CONFIRMED, b, (0.0, 0.0), 1.0, 10, 10, 0, 0.0, TrackAction.CORRECT, False, b)


def test_births_and_lessons_per_frame_are_capped_and_every_target_gets_its_turn() -> None:
    rng = np.random.default_rng(0)
    bg = ground(rng)
    cars = [car(rng) for _ in range(3)]
    pool = ModelPool(LearningConfig(max_lessons_per_frame=1, max_births_per_frame=1))
    taught: list[list[int]] = []
    for k in range(8):
        xy = [(40 + 2 * k, 40), (140 + 2 * k, 120), (240 - 2 * k, 180)]
        grey = paste(bg, *zip(cars, xy))
        tracks = tuple(_track(i + 1, box(c, p)) for i, (c, p) in enumerate(zip(cars, xy)))
        born = set(pool.models)
        lessons = pool.update(grey, tracks, (), k * 40_000_000)
        assert len(set(pool.models) - born) <= 1  # one birth per frame, the oldest ID first
        taught.append(sorted(lessons))
        for t in tracks:  # taught or not, each model knows where its target was seen
            if t.id in pool.models and t.id not in set(pool.models) - born:
                assert np.allclose(pool.models[t.id].last_xywh_px, t.measured_xywh_px)
    assert [sorted(pool.models)] == [[1, 2, 3]]
    assert taught[:3] == [[], [1], [1]]  # births of 1, 2, 3 on frames 0-2; only born models learn
    assert all(len(x) == 1 for x in taught[1:])
    # Once all are born, the one taught (or born) longest ago goes next: any 3 consecutive
    # frames teach each target once.
    for k in range(3, len(taught) - 2):
        assert sorted(sum(taught[k:k + 3], [])) == [1, 2, 3], taught


def test_no_cap_teaches_every_object_target_every_frame() -> None:
    rng = np.random.default_rng(1)
    bg = ground(rng)
    cars = [car(rng) for _ in range(3)]
    pool = ModelPool(LearningConfig(max_lessons_per_frame=0, max_births_per_frame=0))
    for k in range(3):
        xy = [(40 + 2 * k, 40), (140 + 2 * k, 120), (240 - 2 * k, 180)]
        tracks = tuple(_track(i + 1, box(c, p)) for i, (c, p) in enumerate(zip(cars, xy)))
        lessons = pool.update(paste(bg, *zip(cars, xy)), tracks, (), k * 40_000_000)
        assert sorted(lessons) == ([] if k == 0 else [1, 2, 3])
    assert sorted(pool.models) == [1, 2, 3]
