"""Shared writer of ``docs/benchmarks.md``: each bench script owns one marked section.

A section is the text between ``<!-- {key}:start -->`` and ``<!-- {key}:end -->``; rewriting
one leaves the others (and anything written by hand outside the markers) untouched, so several
benchmarks can share the file and each can be re-run on its own.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
from pathlib import Path

__all__ = ["BENCHMARKS_MD", "HEADER", "write_section", "provenance", "reference_ms", "reference_note"]

BENCHMARKS_MD = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
"""The project's benchmark page (docs/benchmarks.md)."""

HEADER = (
    "# Benchmarks\n\n"
    "Measured results of the `bench.*` scripts. Each section is rewritten by the script named in it\n"
    "(between its `<!-- key:start/end -->` markers); edit outside the markers only.\n"
)


def _markers(key: str) -> tuple[str, str]:
    if not key or any(c in key for c in "<>\n") or "-->" in key:
        raise ValueError(f"section key: expected a short name without '<', '>' or newlines, got {key!r}")
    return f"<!-- {key}:start -->", f"<!-- {key}:end -->"


def write_section(path: Path, key: str, markdown: str) -> None:
    """Replace the ``key`` section of ``path`` with ``markdown`` (append it if absent).

    Creates the file with :data:`HEADER` when missing. Raises ``ValueError`` when the file has
    a start marker without its end marker (or the reverse), rather than guess what to replace.
    """
    path = Path(path)
    start, end = _markers(key)
    block = f"{start}\n{markdown.strip()}\n{end}"
    text = path.read_text(encoding="utf-8") if path.exists() else HEADER
    i, j = text.find(start), text.find(end)
    if (i < 0) != (j < 0) or (i >= 0 and j < i):
        raise ValueError(f"{path}: section {key!r} has unbalanced markers; fix the file by hand")
    if i >= 0:
        text = text[:i] + block + text[j + len(end):]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")


def _git_commit(cwd: Path) -> str:
    """HEAD's short hash, marked when tracked files outside docs/ differ from it. docs/ is left
    out: the benches write docs/benchmarks.md themselves, so every bench after the first of a
    chain saw its own predecessors' tables as "uncommitted changes" to the code it measured."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if out.returncode != 0:
        return "unknown"
    commit = out.stdout.strip()
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)docs"], cwd=cwd,
        capture_output=True, text=True, timeout=5, check=False,
    )
    return commit + (" (with uncommitted changes)" if dirty.returncode == 0 and dirty.stdout.strip() else "")


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance(command: str, now: _dt.datetime | None = None) -> str:
    """A markdown line saying where, when, at which commit and with which ``command`` a result was made."""
    now = now or _dt.datetime.now().astimezone()
    root = Path(__file__).resolve().parent.parent
    machine = (
        f"{_cpu_name()}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}"
    )
    return (
        f"*Machine:* {machine}. *Date:* {now:%Y-%m-%d %H:%M %Z}. *Commit:* `{_git_commit(root)}`. "
        f"*Command:* `{command}`."
    )


def sequence_arguments(parser, *, peers: bool = False) -> None:
    """The options every sequence benchmark shares: ``--json``, ``--scenarios``, ``--frames``,
    ``--seed``, ``--no-real``, ``--data`` (and ``--no-peers`` where OpenCV's trackers run)."""
    from pathlib import Path as _Path

    from sitl.scenarios import names

    parser.add_argument("--json", action="store_true", help="print one JSON object keyed by sequence")
    parser.add_argument("--scenarios", default=",".join(names()), help="comma-separated simulated scenarios")
    parser.add_argument("--frames", type=int, default=None, help="shorten every run (docs are then not written)")
    parser.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    parser.add_argument("--no-real", action="store_true", help="skip the real sequences")
    if peers:
        parser.add_argument("--no-peers", action="store_true", help="skip OpenCV's trackers")
    parser.add_argument("--data", type=_Path, default=None, help="data root (default: $UAV_COMPANION_DATA or ../shared/data)")


def reference_ms(repeats: int = 15, seed: int = 0) -> float:
    """CPU ms of a fixed workload shaped like the motion stage (FAST corners, pyramidal LK,
    an LMedS homography on a seeded 640x480 texture and its shifted copy), one OpenCV thread,
    median over ``repeats``.

    Why: the same code on the same named machine measured 74 fps one morning and 42 fps three
    hours later (a shared host: its frequency and neighbours change, and thread CPU time does
    not keep them out). Printed beside a speed table, it tells a slower commit from a slower
    machine: compare speed figures of two runs only in proportion to their reference."""
    import time

    import cv2
    import numpy as np

    if repeats < 1:
        raise ValueError(f"reference_ms: repeats must be >= 1, got {repeats}")
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 256, (520, 680), dtype=np.uint8), (0, 0), 2.0)
    a, b = base[20:500, 20:660].copy(), base[23:503, 18:658].copy()
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        times = []
        for k in range(repeats + 1):  # the first run warms caches and is dropped
            t0 = time.thread_time()
            pts = cv2.KeyPoint_convert(cv2.FastFeatureDetector_create(10, True).detect(a))[:1000]
            p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts.reshape(-1, 1, 2), None, winSize=(9, 9), maxLevel=3)
            ok = st.ravel() == 1
            cv2.findHomography(pts[ok], p1.reshape(-1, 2)[ok], cv2.LMEDS)
            if k:
                times.append((time.thread_time() - t0) * 1e3)
    finally:
        cv2.setNumThreads(threads)
    return float(np.median(times))


def reference_note(values_ms, around: str) -> str:
    """The sentence printed under a speed table: :func:`reference_ms` as measured before and
    after ``around`` (e.g. "the clips"), and how to read it."""
    measured = ", then ".join(f"{v:.1f} ms" for v in values_ms) or "not measured"
    return ("*Machine reference* (`bench.report.reference_ms`, a fixed FAST + LK + LMedS workload at 640x480, "
            f"one thread): {measured} before and after {around}; compare speed figures across runs only in "
            "proportion to it.")

