"""A real RTSP server on 127.0.0.1 for the live-source tests (aio-rtsp-toolkit, PyAV's libx264).

It serves the H.264 MP4 files of a directory, each session once to the end of the file, over
RTSP/TCP; ``stop`` closes the listening socket (sessions already playing run to the end of
their file) and ``start`` opens it again on the same port, so tests can take the server away
and bring it back.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
from pathlib import Path

import numpy as np

av = None
try:
    import av  # type: ignore[no-redef]
    import aio_rtsp_toolkit.server as rtsp_server
except ImportError:  # the tests skip, saying why
    rtsp_server = None

AVAILABLE = rtsp_server is not None and av is not None


def write_h264(path: Path, frames: list[np.ndarray], fps: int = 25) -> None:
    """An MP4 of BGR frames, H.264 with a key frame every second (a camera's stream)."""
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.options = {"preset": "ultrafast", "tune": "zerolatency", "g": str(fps)}
        for img in frames:
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="bgr24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RtspTestServer:
    def __init__(self, directory: Path, port: int | None = None) -> None:
        self.directory, self.port = directory, port or free_port()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server = None
        rtsp_server.logger = logging.getLogger("tests.rtsp_server")  # its own logger prints every request

    def url(self, name: str) -> str:
        return f"rtsp://127.0.0.1:{self.port}/{name}"

    def start(self) -> "RtspTestServer":
        ready = threading.Event()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()

        async def go() -> None:
            self._server = rtsp_server.RtspServer(str(self.directory), "127.0.0.1", self.port)
            await self._server.start()
            ready.set()

        asyncio.run_coroutine_threadsafe(go(), self._loop).result(5.0)
        return self

    def stop(self) -> None:
        if self._loop is None:
            return
        asyncio.run_coroutine_threadsafe(self._server.close(), self._loop).result(5.0)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)
        self._loop.close()
        self._loop = self._thread = self._server = None
