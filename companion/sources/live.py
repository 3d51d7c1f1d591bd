"""Live sources: V4L2 cameras (``v4l2:/dev/videoN``, or a bare ``/dev/videoN``) and RTSP streams.

A live source is opened once on the caller's thread, so a missing device or an unreachable
URI is one clear :class:`SourceError` at start-up. After that it never ends by itself: a read
that fails (cable pulled, stream ended, server restarted) releases the capture and reopens it
after a backoff that doubles up to a ceiling, counting each loss and each reconnect in
:class:`LiveStatus` for the progress line. Frames carry the capture time on
``time.monotonic_ns`` (taken when the driver hands the frame over), the clock the app buffers
telemetry on. The app iterates a live source on its own thread and keeps only the newest
frame (:class:`companion.app.LatestFrame`), so slow processing drops frames instead of
building latency; here ``CAP_PROP_BUFFERSIZE`` 1 asks the driver to do the same.
"""

from __future__ import annotations

import math
import os
import re
import stat
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterator, Protocol

import cv2
import numpy as np

from tracking.types import Frame

__all__ = ["LiveConfig", "LiveStatus", "LiveCapture", "backoff_s", "parse_v4l2", "V4l2Spec", "open_v4l2", "open_rtsp"]


class _Capture(Protocol):  # what we use of cv2.VideoCapture
    def read(self) -> tuple[bool, np.ndarray | None]: ...
    def release(self) -> None: ...


@dataclass(frozen=True, slots=True)
class LiveConfig:
    """Timeouts and reconnection of live sources.

    ``open_timeout_s``/``read_timeout_s`` (RTSP; FFmpeg backend): longer tolerates a slow or
    lossy network but notices a dead stream later. ``reconnect_initial_s`` doubles after each
    failed attempt up to ``reconnect_max_s``: a short ceiling recovers sooner, a long one
    spares a camera that is rebooting. ``max_reconnects`` 0 retries for ever (on board: the
    camera may come back); N gives up after N failed attempts in a row and ends the run.
    """

    open_timeout_s: float = 5.0
    read_timeout_s: float = 2.0
    reconnect_initial_s: float = 0.25
    reconnect_max_s: float = 5.0
    max_reconnects: int = 0

    def __post_init__(self) -> None:
        for name, lo, hi in (("open_timeout_s", 0.1, 120.0), ("read_timeout_s", 0.1, 120.0),
                             ("reconnect_initial_s", 0.01, 60.0), ("reconnect_max_s", 0.01, 600.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"LiveConfig.{name} must be in [{lo:g}, {hi:g}] s, got {v!r}")
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError(f"LiveConfig.reconnect_max_s must be >= reconnect_initial_s ({self.reconnect_initial_s:g}), got {self.reconnect_max_s!r}")
        if not (isinstance(self.max_reconnects, int) and not isinstance(self.max_reconnects, bool) and self.max_reconnects >= 0):
            raise ValueError(f"LiveConfig.max_reconnects must be an int >= 0 (0: for ever), got {self.max_reconnects!r}")


def backoff_s(failures: int, initial_s: float, max_s: float) -> float:
    """Wait before reconnect attempt number ``failures + 1``: doubling, capped. Pure."""
    return min(max_s, initial_s * 2.0 ** min(failures, 30))


@dataclass(frozen=True, slots=True)
class LiveStatus:
    """A live source's health: ``connected`` now, losses and successful reconnects so far."""

    connected: bool
    losses: int
    reconnects: int
    last_error: str | None

    def describe(self) -> str:
        state = "live" if self.connected else "LOST"
        extra = f" (lost {self.losses}, reconnected {self.reconnects})" if self.losses else ""
        return f"{state}{extra}"


class LiveCapture:
    """The read/reconnect loop around an opened capture; thread-safe ``status`` and ``close``.

    ``opener`` returns a new opened capture or raises with the reason (it is called again to
    reconnect). Iterate on one thread; ``close`` from any thread stops the iteration within
    one read or one backoff wait, and the capture is released by whichever side finishes last.
    """

    def __init__(self, opener: Callable[[], _Capture], config: LiveConfig = LiveConfig(), *, first: _Capture | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns, postprocess: Callable[[np.ndarray], np.ndarray] = lambda im: im) -> None:
        self._opener, self._config, self._clock_ns, self._post = opener, config, clock_ns, postprocess
        self._cap: _Capture | None = first if first is not None else opener()
        self._lock = threading.Lock()  # guards _cap against release during a read
        self._stop = threading.Event()
        self._connected = True
        self._losses = self._reconnects = 0
        self._last_error: str | None = None
        self._iterating = False

    def status(self) -> LiveStatus:
        return LiveStatus(self._connected, self._losses, self._reconnects, self._last_error)

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            if not self._iterating:
                self._release_locked()

    def _release_locked(self) -> None:
        if self._cap is not None:
            try:
                self._cap.release()
            finally:
                self._cap = None

    def _lost(self, why: str) -> None:
        self._losses += 1
        self._connected = False
        self._last_error = why
        with self._lock:
            self._release_locked()

    def _reconnect(self) -> bool:
        """Reopen with backoff until it works (True) or we are stopped or out of attempts (False)."""
        failures = 0
        cfg = self._config
        while not self._stop.wait(backoff_s(failures, cfg.reconnect_initial_s, cfg.reconnect_max_s)):
            try:
                cap = self._opener()
            except Exception as e:
                failures += 1
                self._last_error = str(e)
                if cfg.max_reconnects and failures >= cfg.max_reconnects:
                    raise ConnectionError(f"gave up after {failures} reconnect attempts: {e}") from None
                continue
            with self._lock:
                if self._stop.is_set():
                    cap.release()
                    return False
                self._cap = cap
            self._reconnects += 1
            self._connected = True
            return True
        return False

    def __iter__(self) -> Iterator[Frame]:
        with self._lock:
            self._iterating = True
        k = 0
        try:
            while not self._stop.is_set():
                cap = self._cap
                if cap is None:
                    if not self._reconnect():
                        return
                    continue
                ok, img = cap.read()
                t_ns = self._clock_ns()
                if not ok or img is None or img.size == 0:
                    self._lost("no frame (device or stream lost)")
                    continue
                yield Frame(k, t_ns, self._post(img))
                k += 1
        finally:
            with self._lock:
                self._iterating = False
                self._release_locked()


# --------------------------------------------------------------------------- V4L2


@dataclass(frozen=True, slots=True)
class V4l2Spec:
    device: str
    size_px: tuple[int, int] | None = None
    fps: float | None = None
    fourcc: str | None = None


_V4L2_OPTIONS = {"size", "fps", "fourcc"}


def parse_v4l2(uri: str, body: str, params: dict[str, str]) -> V4l2Spec:
    """``/dev/videoN`` plus ``size=WxH``, ``fps=N``, ``fourcc=MJPG`` -> V4l2Spec; ValueError why."""
    size = None
    if "size" in params:
        m = re.fullmatch(r"(\d+)[xX](\d+)", params["size"].strip())
        if not m or not all(16 <= int(v) <= 8192 for v in m.groups()):
            raise ValueError(f"size must be WxH in [16, 8192], e.g. 640x480, got {params['size']!r}")
        size = (int(m.group(1)), int(m.group(2)))
    fps = None
    if "fps" in params:
        try:
            fps = float(params["fps"])
        except ValueError:
            raise ValueError(f"fps must be a number, got {params['fps']!r}") from None
        if not (math.isfinite(fps) and 1 <= fps <= 1000):
            raise ValueError(f"fps must be in [1, 1000], got {params['fps']!r}")
    fourcc = params.get("fourcc")
    if fourcc is not None and not re.fullmatch(r"[A-Za-z0-9 ]{4}", fourcc):
        raise ValueError(f"fourcc must be 4 characters such as MJPG or YUYV, got {fourcc!r}")
    if not body:
        raise ValueError("expected a device path such as /dev/video0")
    return V4l2Spec(body, size, fps, fourcc)


def _check_device(path: str) -> None:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ValueError("no such device (is the camera plugged in? `ls /dev/video*`)") from None
    except PermissionError:
        raise ValueError("permission denied (add the user to the video group)") from None
    if not stat.S_ISCHR(st.st_mode):
        raise ValueError("not a video device (expected a character device such as /dev/video0)")


def open_v4l2(spec: V4l2Spec) -> cv2.VideoCapture:
    """Open a V4L2 device with OpenCV's V4L2 backend and apply size/fps/fourcc; ValueError why."""
    _check_device(spec.device)
    cap = cv2.VideoCapture(spec.device, cv2.CAP_V4L2)
    if not cap.isOpened():
        cap.release()
        raise ValueError("cannot be opened by V4L2 (busy, or not a capture device)")
    if spec.fourcc:
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*spec.fourcc))
    if spec.size_px:
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, spec.size_px[0])
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, spec.size_px[1])
    if spec.fps:
        cap.set(cv2.CAP_PROP_FPS, spec.fps)
    cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the newest frame, not one queued seconds ago
    got = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    if spec.size_px and got != spec.size_px:
        cap.release()
        raise ValueError(f"the device does not offer {spec.size_px[0]}x{spec.size_px[1]} (it chose {got[0]}x{got[1]})")
    return cap


# --------------------------------------------------------------------------- RTSP


def open_rtsp(url: str, config: LiveConfig) -> cv2.VideoCapture:
    """Open an RTSP stream with OpenCV's FFmpeg backend and its open/read timeouts; ValueError why."""
    params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(config.open_timeout_s * 1000), cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(config.read_timeout_s * 1000)]
    cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG, params)
    if not cap.isOpened():
        cap.release()
        raise ValueError(f"cannot open the stream within {config.open_timeout_s:g} s (server down, wrong path, or unsupported codec)")
    return cap
