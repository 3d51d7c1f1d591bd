"""Frame sources opened by URI: ``file:PATH``, ``images:DIR`` or ``images:DIR/%06d.jpg``, ``sim:SCENARIO``,
``mcap:FLIGHT.mcap`` (a recorded flight's frames, as its pipeline saw them), and the live
``v4l2:/dev/videoN[?size=WxH&fps=N&fourcc=MJPG]`` (or a bare ``/dev/videoN``) and ``rtsp://...``.

Every source yields :class:`tracking.types.Frame` values in source order with a capture time
(``t_ns``, the source's own monotonic clock: container timestamps for video, index / fps for
image sequences and the simulation). Offline sources deliver every frame they can decode; the
end of the input ends the iteration cleanly, and what was wrong with the input on the way (a
video that ran out early, an image skipped or resized) is in :meth:`Source.notes` and logged.
Live sources (:mod:`companion.sources.live`) are timed on ``time.monotonic_ns``, never end by
themselves and reconnect when lost. An unknown or unopenable source raises
:class:`SourceError` with the URI and the reason: never a silent fallback.
"""

from __future__ import annotations

import glob
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator
from urllib.parse import parse_qs

import cv2
import numpy as np

from tracking.types import Frame

from companion.sources.live import LiveCapture, LiveConfig, LiveStatus, open_rtsp, open_v4l2, parse_v4l2

__all__ = ["SourceError", "SourceInfo", "Source", "LiveConfig", "LiveStatus", "open_source", "parse_resize", "truncation_note"]

log = logging.getLogger(__name__)

_IMAGE_EXT = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


class SourceError(Exception):
    """A source that cannot be opened or read; ``str()`` is one line naming the URI and why."""

    def __init__(self, uri: str, reason: str) -> None:
        super().__init__(f"source {uri!r}: {reason}")
        self.uri, self.reason = uri, reason


@dataclass(frozen=True, slots=True)
class SourceInfo:
    uri: str
    kind: str
    fps: float
    n_frames: int | None  # None when unknown (live sources)
    size_px: tuple[int, int]  # (width, height) delivered, after any resize


def parse_resize(text: str | None) -> tuple[int, int] | None:
    """``"640x480"`` -> (640, 480); ValueError with the reason otherwise."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise ValueError(f"--resize expects WxH such as 640x480, got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise ValueError(f"--resize: width and height must be in [16, 8192], got {w}x{h}")
    return w, h


def truncation_note(n_read: int, n_declared: int | None) -> str | None:
    """The warning for a video file that ran out well before the frame count its header
    declares: the decoder ends a truncated or corrupt file as if it were complete, so without
    it a half-copied flight video reads as a clean run. A few frames short is not flagged
    (some containers' counts are estimates from duration x rate)."""
    if not n_declared or n_declared - n_read <= max(2, 0.01 * n_declared):
        return None
    return (f"WARNING: the video ended after {n_read} of the {n_declared} frames its header declares "
            "(truncated or corrupt file?)")


def _listed(names: list[str], most: int = 3) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


class Source:
    """An iterable of Frames with :attr:`info`; use as a context manager to release it.

    ``status`` (live sources) reports connection health; ``close`` may be called from another
    thread than the one iterating (it then stops the iteration). ``truth(index)`` (simulated
    sources) gives a delivered frame's ground truth; ``prior(index)`` (recorded flights) the
    telemetry homography prior it was tracked with. ``notes()`` lists what was wrong with the
    input so far and was got round, for the run's summary: a video that ran out early, images
    that could not be decoded (skipped) or came at another size (resized).
    """

    def __init__(self, info: SourceInfo, frames: Iterator[Frame], close=lambda: None,
                 status: Callable[[], LiveStatus] | None = None, truth=None, prior=None,
                 notes: Callable[[], list[str]] = list) -> None:
        self.info = info
        self._frames = frames
        self._close = close
        self.status = status
        self.truth = truth
        self.prior = prior
        self.notes = notes

    def __iter__(self) -> Iterator[Frame]:
        return self._frames

    def close(self) -> None:
        self._close()

    def __enter__(self) -> "Source":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _resized(img: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    if size is None or (img.shape[1], img.shape[0]) == size:
        return img
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA if img.shape[1] > size[0] else cv2.INTER_LINEAR)


def _query(uri: str, body: str, allowed: set[str]) -> tuple[str, dict[str, str]]:
    path, _, q = body.partition("?")
    params = {k: v[-1] for k, v in parse_qs(q, keep_blank_values=True).items()} if q else {}
    unknown = set(params) - allowed
    if unknown:
        raise SourceError(uri, f"unknown option(s) {', '.join(sorted(unknown))}; allowed: {', '.join(sorted(allowed)) or 'none'}")
    return path, params


def _float_param(uri: str, params: dict[str, str], name: str, default: float, lo: float, hi: float) -> float:
    if name not in params:
        return default
    try:
        v = float(params[name])
    except ValueError:
        raise SourceError(uri, f"{name} must be a number, got {params[name]!r}") from None
    if not lo <= v <= hi:
        raise SourceError(uri, f"{name} must be in [{lo:g}, {hi:g}], got {v:g}")
    return v


def _open_file(uri: str, body: str, size: tuple[int, int] | None) -> Source:
    path = Path(body)
    if path.is_dir():
        raise SourceError(uri, f"is a directory; for the images in it use images:{body}")
    if not path.is_file():
        raise SourceError(uri, "no such file")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise SourceError(uri, "cannot be opened as a video (unknown format or corrupt)")
    ok, first = cap.read()
    if not ok or first is None:
        cap.release()
        raise SourceError(uri, "contains no decodable frame (corrupt or empty video)")
    fps = cap.get(cv2.CAP_PROP_FPS)
    fps = fps if np.isfinite(fps) and 0 < fps < 1000 else 25.0
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    out_size = size or (first.shape[1], first.shape[0])
    ended: list[int] = []  # frames read, once the file has run out (not when the reader stopped early)

    def frames() -> Iterator[Frame]:
        img, k = first, 0
        while img is not None:
            t_ns = int(round(k * 1e9 / fps))  # container times are unreliable in some files
            yield Frame(k, t_ns, _resized(img, size))
            k += 1
            ok, img = cap.read()
            if not ok:
                img = None
        ended.append(k)

    def notes() -> list[str]:
        note = truncation_note(ended[0], n) if ended else None
        return [] if note is None else [note]

    return Source(SourceInfo(uri, "file", fps, n, out_size), frames(), cap.release, notes=notes)


def _image_paths(uri: str, spec: str) -> list[Path]:
    """A directory's images in name order, or a printf pattern's files in number order."""
    if "%" in spec:
        m = re.search(r"%0?\d*d", spec)
        if m is None or "%" in spec[: m.start()] + spec[m.end():]:
            raise SourceError(uri, f"bad printf pattern {spec!r}; use one %d or %0Nd, e.g. DIR/%06d.jpg")
        rx = re.compile(re.escape(spec[: m.start()]) + r"(\d+)" + re.escape(spec[m.end():]))
        found = []
        for p in glob.glob(glob.escape(spec[: m.start()]) + "*" + glob.escape(spec[m.end():])):
            hit = rx.fullmatch(p)
            if hit:
                found.append((int(hit.group(1)), Path(p)))
        return [p for _, p in sorted(found)]
    d = Path(spec)
    if not d.is_dir():
        raise SourceError(uri, "no such directory")
    return sorted(p for p in d.iterdir() if p.suffix.lower() in _IMAGE_EXT)


def _open_images(uri: str, body: str, size: tuple[int, int] | None) -> Source:
    spec, params = _query(uri, body, {"fps"})
    fps = _float_param(uri, params, "fps", 25.0, 0.1, 1000.0)
    paths = _image_paths(uri, spec)
    if not paths:
        raise SourceError(uri, "no images found")
    first = cv2.imread(str(paths[0]), cv2.IMREAD_COLOR)
    if first is None:
        raise SourceError(uri, f"cannot decode {paths[0].name}")
    native = (first.shape[1], first.shape[0])
    out_size = size or native
    skipped: list[str] = []
    resized: list[str] = []

    def frames() -> Iterator[Frame]:
        # A bad image in a long sequence costs its frame, not the run: it is skipped (the
        # frames after it keep their numbers and times), and one of another size than the first
        # is resized like the rest (to the delivered size), so every frame shares one pixel grid.
        for k, p in enumerate(paths):
            img = first if k == 0 else cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                skipped.append(p.name)
                log.warning("%s: cannot decode %s (frame %d): skipped", uri, p.name, k + 1)
                continue
            if (img.shape[1], img.shape[0]) != native:
                resized.append(p.name)
                log.warning("%s: %s is %dx%d, not %dx%d like the first: resized", uri, p.name, img.shape[1],
                            img.shape[0], *native)
            yield Frame(k, int(round(k * 1e9 / fps)), _resized(img, out_size))

    def notes() -> list[str]:
        out = []
        if skipped:
            out.append(f"{len(skipped)} image(s) could not be decoded and were skipped ({_listed(skipped)})")
        if resized:
            out.append(f"{len(resized)} image(s) not {native[0]}x{native[1]} like the first were resized to "
                       f"{out_size[0]}x{out_size[1]} ({_listed(resized)})")
        return out

    return Source(SourceInfo(uri, "images", fps, len(paths), out_size), frames(), notes=notes)


def _open_sim(uri: str, body: str, size: tuple[int, int] | None) -> Source:
    from sitl.render import Simulator
    from sitl.scenarios import build, names

    name, params = _query(uri, body, {"seed", "frames"})
    if name not in names():
        raise SourceError(uri, f"unknown scenario {name!r}; choose one of {', '.join(names())}")
    seed = int(_float_param(uri, params, "seed", 0, 0, 2**31 - 1))
    n = int(_float_param(uri, params, "frames", 0, 1, 10**6)) or None
    sim = Simulator(build(name, seed=seed, n_frames=n))
    sc = sim.scenario
    out_size = size or (sc.width_px, sc.height_px)
    truths: dict[int, object] = {}

    def frames() -> Iterator[Frame]:
        for k in range(sc.n_frames):
            f = sim.render(k)
            truths.pop(k - 64, None)  # the recent frames only (a consumer may read a few ahead)
            truths[k] = f.truth if size is None or size == (sc.width_px, sc.height_px) else None  # scenario pixels
            yield Frame(k, f.t_ns, _resized(f.image_bgr, size))

    return Source(SourceInfo(uri, "sim", sc.fps, sc.n_frames, out_size), frames(), truth=truths.get)


def _open_mcap(uri: str, body: str, size: tuple[int, int] | None) -> Source:
    from logs.reader import FlightError
    from logs.replay import open_recorded

    if size is not None:
        raise SourceError(uri, "a recorded flight replays at its recorded size; drop --resize")
    try:
        rec = open_recorded(Path(body))
    except FlightError as e:
        raise SourceError(uri, e.reason) from None
    return Source(SourceInfo(uri, "mcap", rec.fps, rec.n_frames, rec.size_px), rec.frames(), prior=rec.prior)


def _open_live(uri: str, kind: str, opener, live: LiveConfig, size: tuple[int, int] | None, fps_hint: float | None) -> Source:
    try:
        cap = opener()
    except ValueError as e:
        raise SourceError(uri, str(e)) from None
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    fps = cap.get(cv2.CAP_PROP_FPS)
    fps = fps if np.isfinite(fps) and 0 < fps < 1000 else (fps_hint or 25.0)
    capture = LiveCapture(opener, live, first=cap, postprocess=lambda im: _resized(im, size))
    return Source(SourceInfo(uri, kind, float(fps), None, size or (w, h)), iter(capture), capture.close, capture.status)


def _open_v4l2(uri: str, body: str, size: tuple[int, int] | None, live: LiveConfig) -> Source:
    dev, params = _query(uri, body, {"size", "fps", "fourcc"})
    try:
        spec = parse_v4l2(uri, dev, params)
    except ValueError as e:
        raise SourceError(uri, str(e)) from None
    return _open_live(uri, "v4l2", lambda: open_v4l2(spec), live, size, spec.fps)


def _open_rtsp(uri: str, size: tuple[int, int] | None, live: LiveConfig) -> Source:
    if not re.fullmatch(r"rtsps?://[^/\s?#]+(/\S*)?", uri):
        raise SourceError(uri, "expected rtsp://HOST[:PORT]/PATH")
    return _open_live(uri, "rtsp", lambda: open_rtsp(uri, live), live, size, None)


def open_source(uri: str, resize: tuple[int, int] | None = None, live: LiveConfig = LiveConfig()) -> Source:
    """Open a source by URI; raises SourceError naming the URI and the reason."""
    if uri.startswith("/dev/"):
        return _open_v4l2(uri, uri, resize, live)
    if uri.startswith(("rtsp://", "rtsps://")):
        return _open_rtsp(uri, resize, live)
    scheme, sep, body = uri.partition(":")
    if not sep or not body:
        raise SourceError(uri, "expected SCHEME:WHAT, e.g. file:video.mp4, images:DIR, sim:pan-convoy, mcap:FLIGHT.mcap, "
                               "v4l2:/dev/video0, rtsp://HOST/PATH")
    if scheme == "v4l2":
        return _open_v4l2(uri, body, resize, live)
    openers = {"file": _open_file, "images": _open_images, "sim": _open_sim, "mcap": _open_mcap}
    if scheme not in openers:
        raise SourceError(uri, f"unknown scheme {scheme!r}; supported: {', '.join(openers)}, v4l2, rtsp")
    return openers[scheme](uri, os.path.expanduser(body) if scheme != "sim" else body, resize)
