"""MOTChallenge track lines, written as the flight goes (``--tracks-out``).

The companion writes ``frame,id,x,y,w,h,conf,-1,-1,-1`` (frame 1-based in source order, boxes
in the delivered frame's pixels); ``bench.datasets.read_mot`` reads them back. Lines are
flushed per frame, so a run that is stopped or killed leaves every finished frame on disk.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, TextIO

__all__ = ["format_number", "format_track_line", "MotTrackWriter"]


def format_number(v: float) -> str:
    """Shortest text that parses back to the same float ("12" rather than "12.0")."""
    s = repr(float(v))
    return s[:-2] if s.endswith(".0") else s


def format_track_line(frame_1based: int, track_id: int, xywh_px: Iterable[float], conf: float = 1.0,
                      class_id: int = -1, visibility: float = -1.0) -> str:
    return ",".join([str(int(frame_1based)), str(int(track_id)), *map(format_number, xywh_px),
                     format_number(conf), str(int(class_id)), format_number(visibility), "-1"])


class MotTrackWriter:
    """Appends one frame's tracks at a time; use as a context manager."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._f: TextIO = open(self.path, "w", encoding="utf-8")
        self.rows = 0

    def write_frame(self, frame_1based: int, tracks: Iterable[tuple[int, Iterable[float], float]]) -> None:
        lines = [format_track_line(frame_1based, tid, box, conf) for tid, box, conf in tracks]
        if lines:
            self._f.write("\n".join(lines) + "\n")
            self.rows += len(lines)
        self._f.flush()

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "MotTrackWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
