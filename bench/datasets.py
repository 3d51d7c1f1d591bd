"""Readers and writers for the annotated sequences (VIVID, UAV123, MOTChallenge text files).

All file I/O of the benchmarks lives here, so ``tracking`` stays pure. Every failure is a
:class:`DatasetError` that names the file (and line), so the shell can print one line and exit
instead of showing a traceback from ``float()``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from logs.mot import format_track_line

__all__ = [
    "DATA_ENV_VAR",
    "VIVID_MP4_SCALE",
    "DatasetError",
    "MalformedLineError",
    "DataNotFoundError",
    "MotRows",
    "read_vivid_groundtruth",
    "read_uav123_groundtruth",
    "read_mot",
    "write_mot_tracks",
    "detect_format",
    "data_root",
    "VividSequence",
    "Uav123Sequence",
    "require_vivid",
    "require_uav123",
    "require_sequence",
]

DATA_ENV_VAR = "UAV_COMPANION_DATA"
VIVID_MP4_SCALE = 0.75
"""VIVID ground truth is in the original 640x480 grid; the mp4 copy is 480x360."""

_SEP = re.compile(r"[,\s]+")


class DatasetError(Exception):
    """Root of every dataset problem (the CLI catches this and exits 2)."""


class MalformedLineError(DatasetError):
    """A line that does not parse; carries the file and 1-based line number."""

    def __init__(self, path: Path, line_no: int, reason: str) -> None:
        self.path, self.line_no, self.reason = Path(path), line_no, reason
        super().__init__(f"{path}:{line_no}: {reason}")


class DataNotFoundError(DatasetError):
    """A file or sequence that is not there; the message says how to point at a copy."""


# --------------------------------------------------------------------------- parsing


def _lines(path: Path) -> list[tuple[int, list[str]]]:
    """Non-blank lines as ``(line_no, fields)``; commas, tabs and spaces all separate."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataNotFoundError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: cannot read: {e}") from None
    out = []
    for no, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if stripped:
            out.append((no, _SEP.split(stripped)))
    return out


def _floats(path: Path, no: int, fields: list[str]) -> list[float]:
    try:
        return [float(s) for s in fields]
    except ValueError:
        raise MalformedLineError(path, no, f"expected numbers, got {' '.join(fields)!r}") from None


def _read_xywh(path: Path) -> np.ndarray:
    rows = []
    for no, fields in _lines(path):
        if len(fields) != 4:
            raise MalformedLineError(path, no, f"expected 4 fields x,y,w,h, got {len(fields)}")
        v = _floats(path, no, fields)
        if np.isinf(v).any() or (v[2] < 0 or v[3] < 0):
            raise MalformedLineError(path, no, f"expected finite x,y and w,h >= 0 (or NaN), got {v}")
        rows.append(v)
    if not rows:
        raise MalformedLineError(path, 1, "no boxes in file")
    return np.array(rows, dtype=float)


def read_vivid_groundtruth(path: Path, scale: float = 1.0) -> np.ndarray:
    """VIVID ``x,y,w,h`` per line -> ``(n, 4)`` xywh_px; row i = line i+1 = video frame i.

    Boxes are in the 640x480 grid; pass ``scale=VIVID_MP4_SCALE`` for the 480x360 mp4. Blank
    lines are skipped (they do not count as frames); NaN rows mean the target is absent.
    """
    if not scale > 0:
        raise ValueError(f"scale: expected a value > 0, got {scale!r}")
    return _read_xywh(path) * scale


def read_uav123_groundtruth(path: Path) -> np.ndarray:
    """UAV123 ``groundtruth.txt`` -> ``(n, 4)`` xywh_px; row i = line i+1 = image ``{i+1:06d}.jpg``.

    ``NaN,NaN,NaN,NaN`` rows mean the target is absent in that frame.
    """
    return _read_xywh(path)


@dataclass(frozen=True, slots=True)
class MotRows:
    """MOTChallenge rows as a structure of arrays (one entry per box).

    ``frame`` is 1-based. For tracks ``class_id`` and ``visibility`` are -1 (those columns are
    world coordinates, unused in 2-D). ``conf`` 0 in ground truth means "ignore".
    """

    frame: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    id: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    xywh_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    conf: np.ndarray = field(default_factory=lambda: np.zeros(0))
    class_id: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    visibility: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        n = len(self.frame)
        if np.shape(self.xywh_px) != (n, 4):
            raise ValueError(f"MotRows.xywh_px: expected shape ({n}, 4), got {np.shape(self.xywh_px)}")
        for name in ("frame", "id", "conf", "class_id", "visibility"):
            if np.shape(getattr(self, name)) != (n,):
                raise ValueError(f"MotRows.{name}: expected shape ({n},), got {np.shape(getattr(self, name))}")
        if n and np.min(self.frame) < 1:
            raise ValueError(f"MotRows.frame: expected 1-based frames >= 1, got {np.min(self.frame)}")
        if not np.all(np.isfinite(self.xywh_px)):
            raise ValueError("MotRows.xywh_px: expected finite boxes")

    def __len__(self) -> int:
        return len(self.frame)

    @classmethod
    def tracks(cls, frame: np.ndarray, id: np.ndarray, xywh_px: np.ndarray, conf: np.ndarray | None = None) -> MotRows:
        """Tracker output (class and visibility -1, conf 1 unless given)."""
        n = len(frame)
        return cls(
            np.asarray(frame, dtype=int), np.asarray(id, dtype=int), np.asarray(xywh_px, dtype=float).reshape(n, 4),
            np.ones(n) if conf is None else np.asarray(conf, dtype=float), np.full(n, -1), np.full(n, -1.0),
        )

    def rows(self) -> np.ndarray:
        """``(n, 7)`` float rows ``frame, id, x, y, w, h, conf`` for ``tracking.evaluation``."""
        return np.column_stack([self.frame, self.id, self.xywh_px, self.conf]).astype(float).reshape(-1, 7)


def read_mot(path: Path) -> MotRows:
    """MOTChallenge ground truth (``frame,id,x,y,w,h,conf,class,visibility``) or tracks
    (``frame,id,x,y,w,h,conf,-1,-1,-1``). 6 or more columns; missing conf reads as 1 and
    missing class/visibility as -1; columns after the 9th are ignored. A repeated
    (frame, id) is an error. An empty file is an empty result (a tracker that found nothing)."""
    cols: list[list[float]] = []
    seen: dict[tuple[int, int], int] = {}
    for no, fields in _lines(path):
        if len(fields) < 6:
            raise MalformedLineError(path, no, f"expected >= 6 fields frame,id,x,y,w,h,..., got {len(fields)}")
        v = _floats(path, no, fields[:9]) + [1.0, -1.0, -1.0][max(0, len(fields) - 6):]
        for k, name in ((0, "frame"), (1, "id")):
            if not (math.isfinite(v[k]) and v[k] == int(v[k])):
                raise MalformedLineError(path, no, f"{name} must be an integer, got {fields[k]!r}")
        if v[0] < 1:
            raise MalformedLineError(path, no, f"frame must be >= 1 (MOTChallenge is 1-based), got {fields[0]!r}")
        if not np.all(np.isfinite(v[2:6])):
            raise MalformedLineError(path, no, f"box must be finite, got {fields[2:6]}")
        key = (int(v[0]), int(v[1]))
        if key in seen:
            raise MalformedLineError(path, no, f"id {key[1]} already in frame {key[0]} (line {seen[key]})")
        seen[key] = no
        cols.append(v)
    a = np.array(cols, dtype=float).reshape(-1, 9)
    return MotRows(
        a[:, 0].astype(int), a[:, 1].astype(int), a[:, 2:6].copy(), a[:, 6].copy(), a[:, 7].astype(int), a[:, 8].copy()
    )


def write_mot_tracks(path: Path, rows: MotRows) -> None:
    """Write ``frame,id,x,y,w,h,conf,class,visibility,-1``; for tracks (class and visibility
    -1) this is exactly MOTChallenge's ``frame,id,x,y,w,h,conf,-1,-1,-1``, and
    ``read_mot(write_mot_tracks(rows)) == rows`` in every field."""
    lines = [
        format_track_line(f, i, b, c, k, vis)
        for f, i, b, c, k, vis in zip(rows.frame, rows.id, rows.xywh_px, rows.conf, rows.class_id, rows.visibility)
    ]
    Path(path).write_text("".join(line + "\n" for line in lines), encoding="utf-8")


def detect_format(path: Path) -> str:
    """``"mot"`` when the first line has >= 7 fields starting with integer frame and id, else
    ``"vivid"`` for 4 fields. UAV123 files look the same as VIVID and are scored the same way
    (row i of either is MOTChallenge frame i+1), so 4 columns default to ``"vivid"``."""
    lines = _lines(path)
    if not lines:
        raise MalformedLineError(path, 1, "empty file; cannot detect its format")
    no, fields = lines[0]
    v = _floats(path, no, fields)
    if len(v) >= 7 and all(math.isfinite(x) and x == int(x) for x in v[:2]):
        return "mot"
    if len(v) == 4:
        return "vivid"
    raise MalformedLineError(
        path, no, f"cannot detect format from {len(v)} fields (4 = vivid/uav123, 7+ = mot); pass --format"
    )


# --------------------------------------------------------------------------- data root


def data_root(environ: Mapping[str, str] | None = None) -> Path | None:
    """Where the annotated sequences are: ``$UAV_COMPANION_DATA`` if set, else
    ``<project root>/../shared/data`` if it exists, else None (a fresh clone has no data)."""
    env = (os.environ if environ is None else environ).get(DATA_ENV_VAR)
    if env:
        return Path(env)
    default = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
    return default if default.is_dir() else None


@dataclass(frozen=True, slots=True)
class VividSequence:
    """A VIVID sequence: mp4 video (480x360) and ground truth in the 640x480 grid."""

    name: str
    video_path: Path
    groundtruth_path: Path


@dataclass(frozen=True, slots=True)
class Uav123Sequence:
    """A UAV123 sequence: a folder of ``000001.jpg ...`` and ``groundtruth.txt``."""

    name: str
    frames_dir: Path
    groundtruth_path: Path


def _missing(what: str, path: Path | None) -> DataNotFoundError:
    where = f"missing {path}" if path else "no data folder found"
    return DataNotFoundError(
        f"{what}: {where}; set {DATA_ENV_VAR} to a folder holding {what}/ "
        "(layout as in shared/data/README.md)"
    )


def _seq_dir(kind: str, name: str, root: Path | None, environ: Mapping[str, str] | None) -> Path:
    root = data_root(environ) if root is None else Path(root)
    if root is None:
        raise _missing(f"{kind}/{name}", None)
    d = root / kind / name
    if not d.is_dir():
        raise _missing(f"{kind}/{name}", d)
    return d


def require_vivid(
    name: str = "egtest01", root: Path | None = None, environ: Mapping[str, str] | None = None
) -> VividSequence:
    """``vivid/<name>/`` with ``<name>.mp4`` (any case, e.g. egTest01.mp4) and
    ``groundtruth_640x480.txt``, or :class:`DataNotFoundError` saying what is missing."""
    d = _seq_dir("vivid", name, root, environ)
    videos = sorted(p for p in d.iterdir() if p.name.lower() == f"{name.lower()}.mp4")
    if not videos:
        raise _missing(f"vivid/{name}", d / f"{name}.mp4")
    gt = d / "groundtruth_640x480.txt"
    if not gt.is_file():
        raise _missing(f"vivid/{name}", gt)
    return VividSequence(name, videos[0], gt)


def require_uav123(
    name: str = "truck4", root: Path | None = None, environ: Mapping[str, str] | None = None
) -> Uav123Sequence:
    """``uav123/<name>/`` with ``frames/`` and ``groundtruth.txt``, or :class:`DataNotFoundError`."""
    d = _seq_dir("uav123", name, root, environ)
    frames, gt = d / "frames", d / "groundtruth.txt"
    for p in (frames, gt):
        if not p.exists():
            raise _missing(f"uav123/{name}", p)
    return Uav123Sequence(name, frames, gt)


def require_sequence(
    spec: str, root: Path | None = None, environ: Mapping[str, str] | None = None
) -> VividSequence | Uav123Sequence:
    """``"vivid/egtest01"`` or ``"uav123/truck4"`` -> the sequence's paths."""
    kind, _, name = spec.partition("/")
    if kind == "vivid" and name:
        return require_vivid(name, root, environ)
    if kind == "uav123" and name:
        return require_uav123(name, root, environ)
    raise DatasetError(f"{spec!r}: expected 'vivid/<name>' or 'uav123/<name>'")
