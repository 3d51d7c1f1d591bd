"""bench.latency's matching of ground-station IMAGE_STATUS arrivals to the frames they describe."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.latency import _FrameRow, _latencies


def _row(k: int, rect) -> _FrameRow:
    cap = 10.0 + 0.04 * k
    return _FrameRow(k, cap, cap + 0.001, cap + 0.021, 18.0, rect, None, None, 3, (15.0, 2.0, 1.0))


def test_first_arrival_of_each_frame_by_its_rectangle() -> None:
    f32 = lambda *v: tuple(float(np.float32(x)) for x in v)  # noqa: E731  (the wire carries float32)
    rows = [_row(0, f32(0.1, 0.1, 0.2, 0.2)), _row(1, f32(0.11, 0.1, 0.21, 0.2)), _row(2, None)]
    images = [
        ("image", 10.0215, 1, (0.1, 0.1, 0.2, 0.2)),  # frame 0, 1.5 ms after its status was handed over
        ("image", 10.0415, 1, (0.1, 0.1, 0.2, 0.2)),  # a repeat of frame 0: not a new arrival
        ("image", 10.0620, 1, (0.11, 0.1, 0.21, 0.2)),  # frame 1
        ("image", 10.0700, 0, (math.nan,) * 4),  # IDLE: nothing to match
        ("image", 10.0010, 1, (0.11, 0.1, 0.21, 0.2)),  # before frame 1 was processed: cannot be it
    ]
    (total, camera, loop, pipeline, send), matched, active = _latencies(rows, images)
    assert matched == 2 and active == 4
    assert total == pytest.approx([21.5, 22.0], abs=1e-6)
    assert camera == pytest.approx([1.0, 1.0]) and loop == pytest.approx([20.0, 20.0])
    assert send == pytest.approx([0.5, 1.0], abs=1e-6) and list(pipeline) == [18.0, 18.0]


def _flight(p99_ms: float | None, dropped: int = 0, mode: str = "replay"):
    from bench.latency import Result
    lat = np.zeros(0) if p99_ms is None else np.full(100, float(p99_ms))
    z = np.zeros(0)
    return Result("pan-convoy", mode, 100.0, 100, 100 - dropped, dropped, 4.0, 3.0, 8, 3.0, lat, z, z, z, z, z,
                  np.zeros((0, 4)), 1, len(lat), len(lat))


def test_the_median_flight_is_shown_and_every_flight_listed() -> None:
    from bench.latency import median_flight, spread_table
    fast, mid, slow, silent = _flight(20.0), _flight(30.0, dropped=2), _flight(70.0, dropped=5), _flight(None)
    assert median_flight([slow, fast, mid]) is mid
    assert median_flight([fast, silent, slow]) is slow  # no matched status: the slowest of all
    assert median_flight([slow, fast]) is fast and median_flight([mid]) is mid
    with pytest.raises(ValueError):
        median_flight([])
    lines = spread_table([[slow, fast, mid]], [mid]).splitlines()
    assert lines[2] == "| `sim:pan-convoy` | 25 fps replay | 70.0, 20.0, **30.0** | 5.0, 0.0, **2.0** |"


def test_runs_must_be_positive(capsys) -> None:
    from bench.latency import main
    assert main(["--runs", "0", "--no-write"]) == 2
    assert "--runs must be >= 1" in capsys.readouterr().err
