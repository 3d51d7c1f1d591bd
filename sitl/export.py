"""Export a scenario as files a user or another tracker can consume.

``DIR/video.mp4`` (MPEG-4 part 2, every rendered frame), ``DIR/gt.csv`` (MOTChallenge ground
truth), ``DIR/telemetry.tlog`` (MAVLink 2 log) and ``DIR/scenario.json`` (intrinsics, timing,
seed, origin).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, TextIO

import cv2
import numpy as np

from sitl.render import FrameTruth, Simulator
from sitl.scenarios import Scenario
from sitl.telemetry import sample_attitude, sample_position, write_tlog

__all__ = ["ExportResult", "export_scenario", "gt_rows", "Progress"]

MOT_CLASS_VEHICLE = 3  # MOTChallenge's "car" label; every simulated vehicle uses it


@dataclass(frozen=True, slots=True)
class ExportResult:
    out_dir: Path
    n_frames: int
    n_gt_rows: int
    n_tlog_messages: int


class Progress:
    """A progress line on a terminal, or a line each 10% when the output is a file or pipe."""

    def __init__(self, label: str, total: int, stream: TextIO | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.label, self.total = label, max(total, 1)
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        self.t0 = clock()
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last_decile = -1

    def update(self, done: int) -> None:
        rate = done / max(self.clock() - self.t0, 1e-9)
        line = f"{self.label}: {done}/{self.total} frames ({rate:.0f} fps)"
        if self._tty:
            self.stream.write("\r" + line + ("\n" if done >= self.total else ""))
            self.stream.flush()
        else:
            decile = 10 * done // self.total
            if decile > self._last_decile:
                self._last_decile = decile
                self.stream.write(line + "\n")


def gt_rows(frame_1based: int, truth: FrameTruth) -> list[str]:
    """MOTChallenge ground-truth lines for one frame: vehicles whose box is in the image."""
    rows = []
    for vid, box, vis, inview in zip(truth.ids, truth.xywh_px, truth.visibility, truth.in_view):
        if not inview:
            continue
        conf = 1 if vis > 0 else 0
        x, y, w, h = box
        rows.append(f"{frame_1based},{vid},{x:.2f},{y:.2f},{w:.2f},{h:.2f},{conf},{MOT_CLASS_VEHICLE},{vis:.3f}")
    return rows


def export_scenario(scenario: Scenario, out_dir: Path, progress: Progress | None = None) -> ExportResult:
    """Render every frame and write the four files; raises OSError when DIR is unwritable."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sim = Simulator(scenario)
    video_path = out_dir / "video.mp4"
    writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*"mp4v"), scenario.fps, (scenario.width_px, scenario.height_px))
    if not writer.isOpened():
        raise OSError(f"cannot open a video writer for {video_path}")
    n_rows = 0
    try:
        with open(out_dir / "gt.csv", "w") as gt:
            for k in range(scenario.n_frames):
                f = sim.render(k)
                writer.write(f.image_bgr)
                rows = gt_rows(k + 1, f.truth)
                n_rows += len(rows)
                if rows:
                    gt.write("\n".join(rows) + "\n")
                if progress is not None:
                    progress.update(k + 1)
    finally:
        writer.release()
    rng = np.random.default_rng([scenario.seed, 404])
    tcfg = scenario.telemetry
    att = sample_attitude(scenario.flight, tcfg, scenario.duration_s, rng)
    pos = sample_position(scenario.flight, tcfg, scenario.duration_s, rng)
    n_msgs = write_tlog(
        out_dir / "telemetry.tlog", att, pos,
        latency_s=tcfg.latency_s, start_unix_s=scenario.start_unix_s, boot_ms_at_start=scenario.boot_ms_at_start,
        lat0_deg=scenario.lat0_deg, lon0_deg=scenario.lon0_deg, ground_amsl_m=scenario.ground_amsl_m,
    )
    (out_dir / "scenario.json").write_text(json.dumps(scenario.describe(), indent=2) + "\n")
    return ExportResult(out_dir, scenario.n_frames, n_rows, n_msgs)
