"""The flight recorder: every topic into one MCAP file, written on its own thread.

Why this shape:

* **Never stall tracking or MAVLink.** Callers (the loop, link threads) only append to a queue
  bounded in bytes; serialising, compressing and writing happen on the writer thread. (Not at
  a lower OS priority: a niced thread preempted while it holds the GIL stalls the loop, which
  measured worse under load than an equal-priority writer.) When
  the writer falls behind and the queue is full, the *new* item is dropped and counted by
  topic (a frame's messages go or stay together), so the file stays contiguous up to a gap
  and ``/diagnostics`` says how much is missing.
* **Crash safety.** Chunks are bounded (``chunk_size_bytes``) and the writer closes the open
  chunk at least every ``flush_interval_s`` (and fsyncs), so a SIGKILL or power cut loses at
  most that much: everything before the last flush is complete chunks an MCAP reader can read
  (see :mod:`logs.reader`, which also writes a clean copy).
* **Full disk.** An ``OSError`` while writing (ENOSPC, a pulled card) stops recording with one
  error line and a status (:attr:`FlightRecorder.error`); enqueueing becomes a counted no-op.
* **Exact replay.** The pipeline must see what the record holds. :func:`encode_jpeg` makes the
  ``/camera/image`` JPEG and :func:`pipeline_image` decodes it (luma only, the pipeline works in
  grey) for the live pipeline *and* for replay, so both see identical pixels.
  :class:`CodedFrames` does that on a helper thread so the loop thread pays only a hand-over.

Libraries: Foxglove's schemas come from ``foxglove-schemas-protobuf`` (generated protobuf
classes, pure Python) written with ``mcap`` (already ours) via ``mcap-protobuf-support``'s
schema registration. Not ``foxglove-sdk``: it is a Rust extension carrying a second MCAP writer
(and a WebSocket server) whose file sink buffers and closes chunks on its own (its McapWriter
buffers in a BufWriter flushed when the writer is dropped); crash safety here needs us to
decide when a chunk is closed and fsynced, and a full disk must surface as an ``OSError`` on
our writer thread. Our own topics are JSON with JSON Schema (see :mod:`logs.schemas` for why).

Times: ``log_time`` is a session clock, Unix nanoseconds at :meth:`FlightRecorder.open` plus
the injected monotonic clock since, so telemetry, MAVLink and frames line up; every message of
one frame has that frame's (strictly increasing) ``log_time``.
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
import queue
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, TextIO

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from logs import schemas as S
from logs.configio import to_dict
from tracking.types import Frame

__all__ = ["RecorderConfig", "FrameRecord", "RecorderStats", "FlightRecorder", "CodedFrames", "encode_jpeg",
           "pipeline_image", "flight_path", "package_versions", "PROFILE"]

log = logging.getLogger(__name__)

PROFILE = "uav-companion"
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    """What and how to record. Defaults keep a 10-minute 640x480 25 fps flight near 300 MB.

    ``jpeg_quality``: higher shows finer detail in review and feeds the pipeline fewer JPEG
    artefacts (it sees the decoded JPEG, for exact replay), but grows the file (~19 KB a frame
    at 50, ~26 at 75, ~46 at 90 on pan-convoy). ``image_every``: keep every Nth image only
    (smaller files; replay then cannot be exact, review says so). ``chunk_size_bytes``: larger
    compresses the small topics better, but the open chunk is what a crash loses and a reader
    holds in memory. ``flush_interval_s``: at most this much is lost on a kill (<= 1 s).
    ``max_queue_bytes``: how far the writer may fall behind before items are dropped.
    ``exact_replay``: the pipeline tracks the luma of the recorded JPEG, so replay reproduces
    the tracks exactly; False feeds it the camera's own pixels (tracking as without ``--log``,
    which matters at low qualities, see docs/benchmarks.md) and replay only approximates.
    """

    out_dir: Path = Path("flights")
    jpeg_quality: int = 50
    image_every: int = 1
    chunk_size_bytes: int = 1 << 20
    flush_interval_s: float = 0.5
    max_queue_bytes: int = 64 << 20
    compression: str = "zstd"
    fsync: bool = True
    exact_replay: bool = True

    def __post_init__(self) -> None:
        o = "RecorderConfig"
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        checks = (
            ("jpeg_quality", isinstance(self.jpeg_quality, int) and 1 <= self.jpeg_quality <= 100, "an int in [1, 100]"),
            ("image_every", isinstance(self.image_every, int) and self.image_every >= 1, "an int >= 1"),
            ("chunk_size_bytes", isinstance(self.chunk_size_bytes, int) and (64 << 10) <= self.chunk_size_bytes <= (64 << 20), "in [64 KiB, 64 MiB]"),
            ("flush_interval_s", isinstance(self.flush_interval_s, (int, float)) and 0.01 <= self.flush_interval_s <= 1.0, "in [0.01, 1] s"),
            ("max_queue_bytes", isinstance(self.max_queue_bytes, int) and self.max_queue_bytes >= (1 << 20), ">= 1 MiB"),
            ("compression", self.compression in _COMPRESSION, f"one of {', '.join(_COMPRESSION)}"),
        )
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"{o}.{name} must be {allowed}, got {getattr(self, name)!r}")


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    """Baseline JPEG with optimised Huffman tables: ~10% smaller than the default tables for
    the same pixels (entropy coding is lossless), ~0.6 ms more per 640x480 frame."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality), cv2.IMWRITE_JPEG_OPTIMIZE, 1])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {image.shape}")
    return buf.tobytes()


def pipeline_image(jpeg: bytes) -> np.ndarray:
    """The pixels the pipeline sees for a recorded JPEG: its luma, decoded by OpenCV's libjpeg.

    Live and replay both call this, so they agree bit for bit (on one OpenCV build)."""
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError("recorded image is not a decodable JPEG")
    return img


class CodedFrames:
    """Frames → (frame as the pipeline must see it, its JPEG), encoded ahead on a helper thread.

    OpenCV releases the GIL while coding, so on two cores the loop thread only waits for a
    hand-over. ``depth`` bounds how far ahead it reads. An exception from the source is raised
    to the consumer at the point it happened; :meth:`close` stops the helper.
    """

    _END = object()

    def __init__(self, frames: Iterable[Frame], quality: int, depth: int = 3, exact: bool = True) -> None:
        self._src = iter(frames)
        self._quality = quality
        self._exact = exact
        self._q: "queue.Queue[object]" = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="jpeg-codec", daemon=True)
        self._thread.start()

    def _put(self, item: object) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self) -> None:
        try:
            for frame in self._src:
                if not self._put(code_frame(frame, self._quality, self._exact)):
                    return
        except BaseException as e:  # handed to the consumer, raised there
            self._put(("error", e))
            return
        self._put(self._END)

    def __iter__(self) -> Iterator[tuple[Frame, bytes]]:
        return self

    def __next__(self) -> tuple[Frame, bytes]:
        item = self._q.get()
        if item is self._END:
            self._q.put(self._END)
            raise StopIteration
        if isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str):
            self._q.put(self._END)
            raise item[1]
        return item  # type: ignore[return-value]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def code_frame(frame: Frame, quality: int, exact: bool = True) -> tuple[Frame, bytes | None]:
    """One frame through the recorder's codec: (the pipeline's frame, the JPEG to record).
    ``exact`` False leaves the pipeline's frame as it came (replay then approximates).

    An image JPEG cannot hold (e.g. 4 channels) passes through uncoded: the pipeline then
    judges it as it would unrecorded (a vision error), and the record keeps no image."""
    img = frame.image_bgr
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        return frame, None
    try:
        jpeg = encode_jpeg(img, quality)
    except (cv2.error, ValueError):
        return frame, None
    return (Frame(frame.index, frame.t_ns, pipeline_image(jpeg)) if exact else frame), jpeg


@dataclass(frozen=True, slots=True)
class FrameRecord:
    """Everything one processed frame contributes to the record (built on the loop thread,
    serialised on the writer thread; all fields are immutable or never touched again)."""

    index: int
    t_ns: int
    size_px: tuple[int, int]
    jpeg: bytes | None
    result: Any  # tracking.pipeline.StepResult, or None when the frame failed
    prior: Any = None  # tracking.motion.HomographyPrior given to the pipeline
    prior_why: str = ""
    latency_ms: float | None = None
    target_id: int | None = None
    target_state: str = ""
    target_fix: tuple[float, float, float, float | None] | None = None  # lat, lon, alt amsl, h_acc
    truth: Any = None  # sitl.render.FrameTruth in simulated flights
    vision_error: str | None = None


@dataclass(frozen=True, slots=True)
class RecorderStats:
    path: Path | None
    messages_written: int
    bytes_written: int
    flushes: int
    queued_bytes: int
    dropped: dict[str, int]
    error: str | None


def flight_path(out_dir: Path, start_unix_s: float) -> Path:
    """``DIR/YYYY-MM-DDTHH-MM-SSZ.mcap`` (UTC start time), with ``-N`` if that name is taken."""
    stamp = _dt.datetime.fromtimestamp(start_unix_s, _dt.timezone.utc).strftime("%Y-%m-%dT%H-%M-%SZ")
    p = Path(out_dir) / f"{stamp}.mcap"
    n = 1
    while p.exists():
        p = Path(out_dir) / f"{stamp}-{n}.mcap"
        n += 1
    return p


def package_versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": sys.version.split()[0]}
    for name in ("uav-companion", "numpy", "opencv-python-headless", "pymavlink", "filterpy", "scikit-learn", "mcap",
                 "mcap-protobuf-support", "foxglove-schemas-protobuf", "protobuf"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    out["opencv_build"] = cv2.__version__
    return out


_TELEMETRY_TOPICS = {"AttitudeTelemetry": S.ATTITUDE, "PositionTelemetry": S.POSITION,
                     "GimbalTelemetry": "/telemetry/gimbal", "SystemTimeTelemetry": "/telemetry/system_time"}


class FlightRecorder:
    """One flight → one MCAP file. :meth:`open`, then ``record_*`` from any thread, :meth:`close`.

    ``path`` overrides the start-time name in ``config.out_dir``. ``out`` gets the one error line
    when recording stops on an I/O error (default stderr).
    """

    def __init__(self, config: RecorderConfig | None = None, *, path: Path | None = None, clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time, out: TextIO | None = None) -> None:
        self.config = config or RecorderConfig()
        self._path_override = Path(path) if path is not None else None
        self.path: Path | None = None
        self._clock, self._wall = clock, wall_clock
        self.out = out  # where the one error line goes (the app points it at its own output)
        self._cond = threading.Condition()
        self._items: deque[tuple[str, str, int, Any]] = deque()
        self._queued = 0
        self._dropped: Counter[str] = Counter()
        self._closing = False
        self._error: str | None = None
        self._thread: threading.Thread | None = None
        self._writer: Writer | None = None
        self._file = None
        self._channels: dict[str, int] = {}
        self._mono0 = 0.0
        self._wall0_ns = 0
        self._last_frame_ns = 0
        self._n_frames = 0
        self._n_msgs = 0
        self._bytes = 0
        self._flushes = 0
        self._timings: dict[str, list[float]] = {}  # per-stage ms since the last /diagnostics (writer thread)
        self.opened = False

    # ------------------------------------------------------------------ lifecycle

    def open(self, metadata: dict[str, Any]) -> bool:
        """Create the file, write header, channels and ``metadata`` (name → dict of values, each
        stored as JSON text), start the writer. False (with the error
        reported) when the file cannot be created: the flight goes on unrecorded."""
        self._mono0, wall = self._clock(), self._wall()
        self._wall0_ns = int(wall * 1e9)
        try:
            path = self._path_override or flight_path(self.config.out_dir, wall)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.path = path
            self._file = open(path, "wb")
            w = Writer(self._file, chunk_size=self.config.chunk_size_bytes, compression=_COMPRESSION[self.config.compression])
            w.start(profile=PROFILE, library="uav-companion logs.recorder")
            for topic, cls in S.PROTOBUF_TOPICS.items():
                self._channels[topic] = w.register_channel(topic, "protobuf", register_schema(w, cls))
            for topic, schema in S.JSON_SCHEMAS.items():
                sid = w.register_schema(schema["title"], "jsonschema", S.json_bytes(schema))
                self._channels[topic] = w.register_channel(topic, "json", sid)
            generic = w.register_schema("uav_companion.Telemetry", "jsonschema", S.json_bytes({"type": "object"}))
            for topic in ("/telemetry/gimbal", "/telemetry/system_time"):
                self._channels[topic] = w.register_channel(topic, "json", generic)
            for name, doc in metadata.items():
                w.add_metadata(name, {str(k): S.json_bytes(to_dict(v)).decode() for k, v in doc.items()})
            w.flush()
            self._writer = w
        except OSError as e:
            self._fail(e, "cannot start recording")
            return False
        self.opened = True
        self._thread = threading.Thread(target=self._run, name="flight-recorder", daemon=True)
        self._thread.start()
        return True

    def close(self, timeout_s: float = 10.0) -> RecorderStats:
        """Write what is queued, finish the file (summary and footer), join the writer."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        return self.stats()

    @property
    def error(self) -> str | None:
        return self._error

    def stats(self) -> RecorderStats:
        with self._cond:
            return RecorderStats(self.path, self._n_msgs, self._bytes, self._flushes, self._queued, dict(self._dropped), self._error)

    def session_ns(self, t_s: float | None = None) -> int:
        """The session clock (Unix ns at open + monotonic since) at ``t_s`` (default now)."""
        t = self._clock() if t_s is None else t_s
        return self._wall0_ns + int(round((t - self._mono0) * 1e9))

    # ------------------------------------------------------------------ producers (any thread)

    def _push(self, kind: str, topic: str, t_ns: int, payload: Any, nbytes: int) -> bool:
        with self._cond:
            if not self.opened or self._error is not None or self._closing or self._queued + nbytes > self.config.max_queue_bytes:
                self._dropped[topic] += 1
                return False
            self._items.append((kind, topic, t_ns, payload))
            self._queued += nbytes
            self._cond.notify()
            return True

    def record_frame(self, rec: FrameRecord) -> bool:
        """Queue one frame's messages (all or none); False if dropped."""
        t_ns = max(self.session_ns(), self._last_frame_ns + 1)
        self._last_frame_ns = t_ns
        return self._push("frame", "frames", t_ns, rec, (len(rec.jpeg) if rec.jpeg else 0) + 4096)

    def record_telemetry(self, sample: Any) -> bool:
        topic = _TELEMETRY_TOPICS.get(type(sample).__name__)
        if topic is None:
            return False
        return self._push("telemetry", topic, self.session_ns(sample.rx_s), sample, 512)

    def record_mavlink(self, direction: str, link: int, data: bytes, t_s: float, msg: Any = None) -> bool:
        """A raw MAVLink frame in (``"in"``) or out; ``msg`` the pymavlink message when known."""
        topic = S.MAVLINK_IN if direction == "in" else S.MAVLINK_OUT
        info = {}
        if msg is not None:
            try:
                info = dict(msg_id=msg.get_msgId(), name=msg.get_type(), sysid=msg.get_srcSystem(), compid=msg.get_srcComponent())
            except Exception:  # a half-built message: the bytes still go in
                info = {}
        return self._push("json", topic, self.session_ns(t_s), S.mavlink_doc(link, t_s, bytes(data), **info), len(data) * 2 + 128)

    def record_diagnostics(self, doc: dict) -> bool:
        """Loop status; the writer adds its own queue/drop/bytes figures under ``recorder``."""
        return self._push("diagnostics", S.DIAGNOSTICS, self.session_ns(), dict(doc), 1024)

    # ------------------------------------------------------------------ writer thread

    def _fail(self, e: BaseException, what: str) -> None:
        msg = f"recording stopped: {what}: {getattr(e, 'strerror', None) or e}" + (f" ({self.path})" if self.path else "")
        with self._cond:
            if self._error is not None:
                return
            self._error = msg
            n = len(self._items)
            self._items.clear()
            self._queued = 0
            if n:
                self._dropped["after_error"] += n
        log.error(msg)
        print(f"companion: {msg}; tracking and MAVLink continue", file=self.out if self.out is not None else sys.stderr, flush=True)
        f, self._file, self._writer = self._file, None, None
        if f is not None:
            try:
                f.close()
            except OSError:
                pass

    def _add(self, topic: str, t_ns: int, data: bytes, seq: int = 0) -> None:
        assert self._writer is not None
        self._writer.add_message(self._channels[topic], t_ns, data, t_ns, seq)
        self._n_msgs += 1
        self._bytes += len(data)

    def _write_frame(self, t_ns: int, r: FrameRecord) -> None:
        self._n_frames += 1
        seq = r.index
        if r.jpeg is not None and r.index % self.config.image_every == 0:
            self._add(S.IMAGE, t_ns, S.image_msg(r.jpeg, t_ns).SerializeToString(), seq)
        res = r.result
        if res is not None:
            for stage, ms in res.timings_ms.items():
                self._timings.setdefault(stage, []).append(float(ms))
        extra = dict(size_px=list(r.size_px), latency_ms=r.latency_ms, target_id=r.target_id, target_state=r.target_state,
                     vision_error=r.vision_error)
        if res is None:
            self._add(S.TRACKS, t_ns, S.json_bytes(S.tracks_doc(r.index, r.t_ns, (), **extra)), seq)
        else:
            from tracking.tracker import TrackState, published

            shown = published(res.tracks)
            boxes = [(t.id, t.xywh_px, t.state is TrackState.COASTING) for t in shown]
            self._add(S.ANNOTATIONS, t_ns, S.annotations_msg(t_ns, boxes, res.detections.xywh_px, r.target_id).SerializeToString(), seq)
            self._add(S.TRACKS, t_ns, S.json_bytes(S.tracks_doc(r.index, r.t_ns, res.tracks, timings_ms=res.timings_ms, **extra)), seq)
            self._add(S.DETECTIONS, t_ns, S.json_bytes(S.detections_doc(r.index, r.t_ns, res.blobs, res.detections)), seq)
        if r.target_fix is not None and r.target_id is not None:
            lat, lon, alt, acc = r.target_fix
            self._add(S.TARGETS_FIX, t_ns, S.location_fix_msg(t_ns, f"target/{r.target_id}", lat, lon, alt, acc).SerializeToString(), seq)
        if r.truth is not None:
            self._add(S.GROUND_TRUTH, t_ns, S.json_bytes(S.truth_doc(r.index, r.t_ns, r.truth)), seq)
        # /motion closes the frame: readers streaming a record take a frame as complete here
        self._add(S.MOTION, t_ns, S.json_bytes(S.motion_doc(r.index, r.t_ns, res.motion if res is not None else None, r.prior, r.prior_why)), seq)

    def _write(self, kind: str, topic: str, t_ns: int, payload: Any) -> None:
        if kind == "frame":
            self._write_frame(t_ns, payload)
        elif kind == "telemetry":
            doc = to_dict(payload)
            self._add(topic, t_ns, S.json_bytes(doc))
            if topic == S.POSITION:
                self._add(S.VEHICLE_FIX, t_ns, S.location_fix_msg(t_ns, "vehicle", payload.lat_deg, payload.lon_deg, payload.alt_amsl_m).SerializeToString())
        elif kind == "diagnostics":
            with self._cond:
                payload["recorder"] = {"queued_bytes": self._queued, "dropped": dict(self._dropped), "messages_written": self._n_msgs,
                                       "bytes_written": self._bytes, "frames_written": self._n_frames}
            payload["timings_ms"] = {k: {"n": len(v), "mean": float(np.mean(v)), "p95": float(np.percentile(v, 95)), "max": max(v)}
                                     for k, v in self._timings.items() if v}
            self._timings = {}
            self._add(S.DIAGNOSTICS, t_ns, S.json_bytes(payload))
        else:
            self._add(topic, t_ns, S.json_bytes(payload))

    def _flush(self) -> None:
        assert self._writer is not None and self._file is not None
        self._writer.flush()
        if self.config.fsync:
            os.fsync(self._file.fileno())
        self._flushes += 1

    def _run(self) -> None:
        next_flush = self._clock() + self.config.flush_interval_s
        while True:
            with self._cond:
                while not self._items and not self._closing and self._error is None:
                    wait = next_flush - self._clock()
                    if wait <= 0:
                        break
                    self._cond.wait(wait)
                batch = list(self._items)
                self._items.clear()
                self._queued = 0
                closing = self._closing
            if self._error is not None:
                return
            try:
                for item in batch:
                    self._write(*item)
                if self._clock() >= next_flush:
                    self._flush()
                    next_flush = self._clock() + self.config.flush_interval_s
                if closing:
                    assert self._writer is not None and self._file is not None
                    self._writer.finish()
                    self._file.flush()
                    if self.config.fsync:
                        os.fsync(self._file.fileno())
                    self._file.close()
                    self._file = self._writer = None
                    return
            except OSError as e:
                self._fail(e, "write failed")
                return
            except Exception as e:  # a serialisation bug must not kill the writer silently
                log.exception("recorder: cannot write a %s item", batch[0][0] if batch else "?")
                self._fail(e, "internal error")
                return


def flight_metadata(source_info: Any, pipeline_config: Any, recorder_config: RecorderConfig, *, app_config: Any = None,
                    camera: Any = None, command: list[str] | None = None) -> dict[str, dict[str, Any]]:
    """The record's metadata: configuration (replay rebuilds the pipeline from ``config.pipeline``),
    package versions, camera intrinsics, the source and how images reach the pipeline."""
    config: dict[str, Any] = {"pipeline": to_dict(pipeline_config), "recorder": to_dict(recorder_config)}
    if app_config is not None:
        config["app"] = to_dict(app_config)
    src = {"uri": source_info.uri, "kind": source_info.kind, "fps": source_info.fps, "n_frames": source_info.n_frames,
           "size_px": list(source_info.size_px)}
    cam = {"model": "none"} if camera is None else {"model": "pinhole", **to_dict(camera)}
    if camera is not None and hasattr(camera, "k"):
        try:
            cam["K"] = np.asarray(camera.k() if callable(camera.k) else camera.k, float).tolist()
        except Exception:  # intrinsics are a convenience; the config fields are recorded anyway
            pass
    image = {"pipeline_input": "luma of the recorded JPEG (cv2.imdecode IMREAD_GRAYSCALE)" if recorder_config.exact_replay
             else "the source's pixels (not recorded: replay approximates)", "exact_replay": recorder_config.exact_replay,
             "quality": recorder_config.jpeg_quality,
             "every": recorder_config.image_every, "opencv": cv2.__version__}
    return {"config": config, "versions": package_versions(), "camera": cam, "source": src, "image": image,
            "run": {"command": command if command is not None else sys.argv, "pid": os.getpid()}}
