"""MOTChallenge track lines, written as the flight goes (``--tracks-out``).

The companion writes ``frame,id,x,y,w,h,conf,-1,-1,-1`` (frame 1-based in source order, boxes
in the delivered frame's pixels); ``bench.datasets.read_mot`` reads them back. Lines are
flushed per frame, so a run that is stopped or killed leaves every finished frame on disk.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, TextIO

__all__ = ["format_number", "format_track_line", "MotTrackWriter", "TracksWriteError"]


def format_number(v: float) -> str:
    """Shortest text that parses back to the same float ("12" rather than "12.0")."""
    s = repr(float(v))
    return s[:-2] if s.endswith(".0") else s


def format_track_line(frame_1based: int, track_id: int, xywh_px: Iterable[float], conf: float = 1.0,
                      class_id: int = -1, visibility: float = -1.0) -> str:
    return ",".join([str(int(frame_1based)), str(int(track_id)), *map(format_number, xywh_px),
                     format_number(conf), str(int(class_id)), format_number(visibility), "-1"])


class TracksWriteError(OSError):
    """The tracks file could not be written (a full disk, a removed drive): one line saying
    which file, at which frame, and how much of it is on disk."""


class MotTrackWriter:
    """Appends one frame's tracks at a time; use as a context manager.

    The first failed write raises :class:`TracksWriteError` and sets ``error``; later frames
    are dropped without raising, so a live flight can carry on without the file (what reached
    the disk before stays readable)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._f: TextIO = open(self.path, "w", encoding="utf-8")
        self.rows = 0
        self.error: str | None = None

    def write_frame(self, frame_1based: int, tracks: Iterable[tuple[int, Iterable[float], float]]) -> None:
        if self.error is not None:
            return
        lines = [format_track_line(frame_1based, tid, box, conf) for tid, box, conf in tracks]
        try:
            if lines:
                self._f.write("\n".join(lines) + "\n")
            self._f.flush()
        except OSError as e:
            self._fail(frame_1based, e)
        self.rows += len(lines)

    def _fail(self, frame_1based: int | None, e: OSError) -> None:
        at = f" at frame {frame_1based}" if frame_1based is not None else ""
        self.error = (f"cannot write tracks to {self.path}{at} ({self.rows} rows of earlier frames are on disk): "
                      f"{e.strerror or e}")
        raise TracksWriteError(self.error) from None

    def close(self) -> None:
        try:
            self._f.close()
        except OSError as e:
            if self.error is None:  # the last flush failed on close: say so once
                self._fail(None, e)

    def __enter__(self) -> "MotTrackWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
