"""Live sources: one-line errors, the reconnect loop on a real capture, and a real RTSP stream."""

from __future__ import annotations

import io
import re
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.app import App, AppConfig
from companion.cli import main
from companion.sources import LiveConfig, SourceError, open_source
from companion.sources.live import LiveCapture, backoff_s
import rtsp_server

FAST = LiveConfig(open_timeout_s=2.0, read_timeout_s=1.0, reconnect_initial_s=0.05, reconnect_max_s=0.2)


def _frames(n: int, w: int = 320, h: int = 240) -> list[np.ndarray]:
    """Frames whose mean grey level encodes their number, so order survives compression."""
    return [np.full((h, w, 3), 20 + 7 * k, np.uint8) for k in range(n)]


def _level(img: np.ndarray) -> int:
    return int(round((float(img.mean()) - 20) / 7))


def _mp4(path: Path, n: int) -> Path:
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25, (320, 240))
    for img in _frames(n):
        wr.write(img)
    wr.release()
    return path


def test_backoff_doubles_to_its_ceiling() -> None:
    assert [backoff_s(i, 0.25, 2.0) for i in range(6)] == [0.25, 0.5, 1.0, 2.0, 2.0, 2.0]
    assert backoff_s(10_000, 0.1, 5.0) == 5.0


@pytest.mark.parametrize("field, value", [("open_timeout_s", 0.0), ("read_timeout_s", float("nan")), ("reconnect_initial_s", -1.0),
                                          ("max_reconnects", -1), ("max_reconnects", 1.5)])
def test_live_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"LiveConfig.{field}"):
        LiveConfig(**{field: value})


@pytest.mark.parametrize("uri, needle", [
    ("/dev/video97", "no such device"),
    ("v4l2:/dev/video97?size=640x480&fps=30", "no such device"),
    ("v4l2:/dev/video0?size=640", "size must be WxH"),
    ("v4l2:/dev/video0?fps=0", "fps must be in"),
    ("v4l2:/dev/video0?fourcc=MJPEG", "fourcc must be 4"),
    ("v4l2:/dev/video0?exposure=3", "unknown option(s) exposure"),
    ("v4l2:/dev/null", "cannot be opened by V4L2"),  # a character device, but no camera: the real V4L2 backend says no
    ("v4l2:" + __file__, "not a video device"),
    ("rtsp://", "expected rtsp://HOST"),
])
def test_bad_live_sources_are_one_clear_error(uri: str, needle: str) -> None:
    with pytest.raises(SourceError) as e:
        open_source(uri, live=FAST)
    assert needle in str(e.value) and "\n" not in str(e.value) and uri in str(e.value)


def test_unreachable_rtsp_fails_within_the_open_timeout() -> None:
    port = rtsp_server.free_port()  # nothing listens there
    t0 = time.monotonic()
    with pytest.raises(SourceError, match="cannot open the stream"):
        open_source(f"rtsp://127.0.0.1:{port}/cam", live=FAST)
    assert time.monotonic() - t0 < FAST.open_timeout_s + 2.0


def test_cli_missing_device_is_one_line_and_exit_2(capsys) -> None:
    assert main(["--source", "/dev/video97", "--max-frames", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no such device" in err


class _FileCamera:
    """A real file-backed capture that the test can take away (rename) and give back."""

    def __init__(self, path: Path) -> None:
        self.path, self.opens = path, 0

    def __call__(self) -> cv2.VideoCapture:
        if not self.path.exists():
            raise ValueError("no such device")
        self.opens += 1
        return cv2.VideoCapture(str(self.path))


def test_a_lost_capture_reconnects_with_backoff_and_counts(tmp_path: Path) -> None:
    path = _mp4(tmp_path / "cam.mp4", 8)
    cam = _FileCamera(path)
    live = LiveCapture(cam, FAST)
    it = iter(live)
    got = [next(it) for _ in range(8)]  # the whole "stream"
    assert [_level(f.image_bgr) for f in got] == list(range(8))
    assert live.status().connected and live.status().losses == 0
    path.rename(tmp_path / "away.mp4")  # the camera goes away at the end of this stream
    box: list = []
    reader = threading.Thread(target=lambda: box.append(next(it)), daemon=True)
    reader.start()
    time.sleep(0.6)  # several failed attempts at 0.05, 0.1, 0.2, 0.2 ... s
    st = live.status()
    assert reader.is_alive() and not st.connected and st.losses == 1 and st.reconnects == 0 and st.last_error == "no such device"
    (tmp_path / "away.mp4").rename(path)
    reader.join(2.0)
    assert box, "no frame after the camera came back"
    after = box[0]
    assert _level(after.image_bgr) == 0 and after.index == 8 and after.t_ns > got[-1].t_ns  # indices and times go on
    st = live.status()
    assert st.connected and (st.losses, st.reconnects) == (1, 1) and cam.opens == 2
    assert st.describe() == "live (lost 1, reconnected 1)"
    live.close()


def test_give_up_after_max_reconnects_and_close_interrupts_a_backoff(tmp_path: Path) -> None:
    path = _mp4(tmp_path / "cam.mp4", 2)
    cam = _FileCamera(path)
    live = LiveCapture(cam, LiveConfig(reconnect_initial_s=0.01, reconnect_max_s=0.02, max_reconnects=3))
    path.unlink()
    with pytest.raises(ConnectionError, match="gave up after 3 reconnect attempts: no such device"):
        list(live)
    # close() from another thread ends an iteration that waits in a long backoff
    path = _mp4(tmp_path / "cam2.mp4", 1)
    slow = LiveCapture(_FileCamera(path), LiveConfig(reconnect_initial_s=30.0, reconnect_max_s=30.0))
    path.unlink()
    done: list = []
    t = threading.Thread(target=lambda: done.append(list(slow)), daemon=True)
    t.start()
    time.sleep(0.2)
    t0 = time.monotonic()
    slow.close()
    t.join(2.0)
    assert not t.is_alive() and len(done[0]) == 1 and time.monotonic() - t0 < 1.0


needs_rtsp = pytest.mark.skipif(not rtsp_server.AVAILABLE, reason="the RTSP test server needs aio-rtsp-toolkit[server] (pip install -e '.[test]')")


@pytest.fixture()
def rtsp(tmp_path: Path):
    rtsp_server.write_h264(tmp_path / "clip.mp4", _frames(30, 320, 240))
    srv = rtsp_server.RtspTestServer(tmp_path).start()
    yield srv
    srv.stop()


@needs_rtsp
def test_rtsp_stream_is_read_and_reconnected_when_it_ends_and_when_the_server_goes(rtsp) -> None:
    with open_source(rtsp.url("clip.mp4"), resize=(160, 120), live=FAST) as src:
        assert src.info.kind == "rtsp" and src.info.size_px == (160, 120) and src.info.n_frames is None
        it = iter(src)
        first = [next(it) for _ in range(30)]
        levels = [_level(f.image_bgr) for f in first]
        assert levels == list(range(30)), levels  # every frame, in order, through RTSP and H.264
        assert first[0].image_bgr.shape == (120, 160, 3)
        assert all(b.t_ns > a.t_ns for a, b in zip(first, first[1:]))
        assert abs(first[0].t_ns / 1e9 - time.monotonic()) < 10  # on our monotonic clock
        # the server plays each session once: the stream ends, the source reconnects and goes on
        again = next(it)
        assert _level(again.image_bgr) == 0 and again.index == 30
        assert src.status().losses == 1 and src.status().reconnects == 1
        # the server goes away and comes back on the same port
        for _ in range(29):
            next(it)
        rtsp.stop()
        box: list = []
        reader = threading.Thread(target=lambda: box.append(next(it)), daemon=True)
        reader.start()
        time.sleep(1.5)
        assert not box and not src.status().connected and src.status().losses == 2
        rtsp.start()
        reader.join(FAST.open_timeout_s + 3.0)
        assert box and _level(box[0].image_bgr) == 0
        assert src.status().connected and src.status().reconnects == 2


@needs_rtsp
def test_app_drops_frames_it_cannot_process_in_time_and_reports_the_source(rtsp) -> None:
    out = io.StringIO()

    def slow(_report) -> None:  # a loop 4x slower than the 25 fps camera
        time.sleep(0.16)

    cfg = AppConfig(source=rtsp.url("clip.mp4"), max_frames=6, live=FAST, progress_interval_s=1.0)
    app = App(cfg, out=out, observer=slow)
    assert app.run() == 0
    s = app.stats()
    assert s.frames_processed == 6 and s.frames_dropped >= 6, (s.frames_processed, s.frames_dropped)
    assert s.frames_in >= s.frames_processed + s.frames_dropped - 1
    text = out.getvalue()
    assert re.search(r"dropped \d+ \| source (live|LOST)", text), text  # the progress line reports the source
    assert f"{s.frames_dropped} dropped" in text
