"""The real-time companion: frames in, tracks out, a MAVLink camera with tracking on the side.

This is the one module with threads, wall time and a broad error policy:

* **Source.** Offline sources (files, image sequences, ``sim:`` without MAVLink) deliver every
  frame and the loop takes them as fast as it can. Live sources run on their own capture thread
  and hand over through :class:`LatestFrame`: when the loop is still busy, the older frame is
  replaced and counted as dropped, so latency stays one frame instead of growing.
* **Telemetry.** :class:`companion.mavlink.MavlinkCamera` callbacks feed a
  :class:`companion.telemetry.TelemetryBuffer`; each frame gets the homography prior between its
  capture time and the previous frame's, when both are on our clock (live sources) and the
  telemetry is fresh. Otherwise the pipeline runs without one and the reason is counted.
* **Target.** :class:`TargetSelector` turns TRACK_POINT / TRACK_RECTANGLE / STOP_TRACKING into a
  designated track, remembering a region (carried along by the frame-to-frame homography) until
  a confirmed track appears under it; without commands a :class:`SelectionPolicy` may pick one.
  The target's box, state and ground fix (:mod:`companion.camera`) go to the camera as a
  :class:`~companion.mavlink.TargetStatus`.
* **Errors.** Anything raised while processing a frame is caught, counted and reported; the
  pipeline is rebuilt (track IDs continue from the same counter) and the MAVLink side, which
  runs on its own threads, never stops its heartbeat.
* **Stop.** SIGINT/SIGTERM (when run on the main thread), :meth:`App.stop`, the end of an
  offline source or ``max_frames`` end the loop; every thread is joined and every port closed.

The ``sim:`` source with MAVLink is the simulated camera driven by telemetry
(:class:`TelemetrySimCamera`): it renders the scenario from the pose the autopilot reports, at
the autopilot's clock, so a :class:`sitl.vehicle.SimVehicle` flying the same scenario stands in
for a real aircraft.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import queue
import signal
import sys
import threading
import time
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Callable, Iterator, TextIO
from urllib.parse import parse_qs

import numpy as np

from companion.camera import CameraConfig, PoseUncertainty, camera_rotation, locate
from companion.mavlink import (
    CameraCommand,
    CameraLinkConfig,
    EndpointError,
    MavlinkCamera,
    StopTrackingCommand,
    TargetState,
    TargetStatus,
    Telemetry,
    TrackingMode,
    TrackPointCommand,
    TrackRectangleCommand,
)
from companion.sources import LiveConfig, Source, SourceError, SourceInfo, open_source
from companion.telemetry import PriorStatus, TelemetryBuffer, TelemetryBufferConfig, Why, prior_between
from tracking.geometry import CameraPose, apply_homography, intersection_area, ned_from_geodetic, rot_z
from tracking.pipeline import Pipeline, PipelineConfig, StepResult
from tracking.tracker import Track, TrackState
from tracking.types import Frame

__all__ = [
    "EXIT_OK",
    "EXIT_FAILURE",
    "EXIT_USAGE",
    "EXIT_INTERRUPTED",
    "SelectionPolicy",
    "RunMode",
    "AppConfig",
    "AppStats",
    "FrameReport",
    "LatestFrame",
    "Selection",
    "TargetSelector",
    "TelemetrySimCamera",
    "scenario_camera",
    "App",
    "run_app",
    "run_builtin_demo",
]

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
_LIVE_KINDS = frozenset({"v4l2", "rtsp", "live"})  # timed by CLOCK_MONOTONIC, i.e. time.monotonic; "live": any such injected source
_PUBLISHED = (TrackState.CONFIRMED, TrackState.COASTING)


def _shown(t: Track) -> bool:
    """Confirmed or coasting, and not a scan's restoration no detection has confirmed yet."""
    return t.state in _PUBLISHED and not t.probation


class SelectionPolicy(str, Enum):
    """Which track to report while no ground station has designated one."""

    NONE = "none"  # report IDLE until told
    FIRST = "first"  # the oldest confirmed track (lowest ID)
    LARGEST = "largest"  # the confirmed track with the largest box


class RunMode(str, Enum):
    """How frames are taken: ``auto`` is real time with MAVLink or a live source, else offline."""

    AUTO = "auto"
    REALTIME = "realtime"  # frames at their own pace on a capture thread, the newest wins (files are replayed at their fps)
    OFFLINE = "offline"  # every frame, as fast as processing goes (not for live sources)


def _finite(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True, slots=True)
class AppConfig:
    """Everything the app loop needs; the CLI builds it, nothing here sees argparse.

    ``source`` is a URI for :func:`companion.sources.open_source`; with ``mavlink`` endpoints a
    ``sim:`` source is rendered from telemetry (see :class:`TelemetrySimCamera`). ``camera``
    None takes the scenario's camera for ``sim:``, else a pinhole of ``hfov_deg`` looking
    straight down. ``designation_timeout_s``: how long a designated region (or a lost target's
    last box) waits for a confirmed track; longer re-acquires after longer occlusions but may
    lock onto a different vehicle that drove in. ``target_height_m``: the height above ground a
    box centre is projected to (half a car). ``progress_interval_s`` 0 turns the progress line
    off; otherwise at least 1 s. ``sim_loop`` must match the simulated vehicle's ``loop``.
    ``live``: timeouts and reconnection of v4l2/rtsp sources. ``mode``: see :class:`RunMode`;
    ``offline`` with MAVLink renders a ``sim:`` source from its script, not from telemetry.
    """

    source: str
    mavlink: tuple[str, ...] = ()
    resize: tuple[int, int] | None = None
    max_frames: int | None = None
    link: CameraLinkConfig = field(default_factory=CameraLinkConfig)
    camera: CameraConfig | None = None
    hfov_deg: float = 60.0
    telemetry: TelemetryBufferConfig = field(default_factory=TelemetryBufferConfig)
    uncertainty: PoseUncertainty = field(default_factory=PoseUncertainty)
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    selection: SelectionPolicy = SelectionPolicy.NONE
    designation_timeout_s: float = 3.0
    reacquire_margin: float = 0.5
    target_height_m: float = 0.75
    velocity_window_s: float = 1.0
    progress_interval_s: float = 1.0
    sim_loop: bool = True
    live: LiveConfig = field(default_factory=LiveConfig)
    mode: RunMode = RunMode.AUTO

    def __post_init__(self) -> None:
        o = "AppConfig"
        if not isinstance(self.source, str) or not self.source:
            raise ValueError(f"{o}.source must be a source URI such as file:video.mp4, got {self.source!r}")
        if not isinstance(self.mavlink, tuple) or not all(isinstance(u, str) and u for u in self.mavlink):
            raise ValueError(f"{o}.mavlink must be a tuple of connection strings, got {self.mavlink!r}")
        if self.resize is not None and not (len(self.resize) == 2 and all(isinstance(v, int) and 16 <= v <= 8192 for v in self.resize)):
            raise ValueError(f"{o}.resize must be None or (width, height) in [16, 8192], got {self.resize!r}")
        if self.max_frames is not None and not (isinstance(self.max_frames, int) and self.max_frames >= 1):
            raise ValueError(f"{o}.max_frames must be None or an int >= 1, got {self.max_frames!r}")
        try:
            object.__setattr__(self, "selection", SelectionPolicy(self.selection))
        except ValueError:
            raise ValueError(f"{o}.selection must be one of {', '.join(p.value for p in SelectionPolicy)}, got {self.selection!r}") from None
        try:
            object.__setattr__(self, "mode", RunMode(self.mode))
        except ValueError:
            raise ValueError(f"{o}.mode must be one of {', '.join(m.value for m in RunMode)}, got {self.mode!r}") from None
        for name, lo, hi in (("hfov_deg", 1.0, 170.0), ("designation_timeout_s", 0.0, 600.0), ("reacquire_margin", 0.0, 5.0),
                             ("target_height_m", 0.0, 100.0), ("velocity_window_s", 0.1, 60.0)):
            v = getattr(self, name)
            if not (_finite(v) and lo <= v <= hi):
                raise ValueError(f"{o}.{name} must be in [{lo}, {hi}], got {v!r}")
        p = self.progress_interval_s
        if not (_finite(p) and (p == 0 or 1.0 <= p <= 3600.0)):
            raise ValueError(f"{o}.progress_interval_s must be 0 (off) or in [1, 3600], got {p!r}")


# --------------------------------------------------------------------------- live hand-over


class LatestFrame:
    """A one-frame mailbox between a capture thread and the loop: the newest frame wins.

    ``put`` replaces a frame nobody took and counts it in :attr:`dropped`; ``close`` ends the
    stream (with the error that ended it, if any). :attr:`taken_put_s` is when the frame last
    taken was put (``clock``), i.e. when it reached the loop: the latency benchmark's split.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._cond = threading.Condition()
        self._clock = clock
        self._frame: Frame | None = None
        self._put_s = math.nan
        self.taken_put_s = math.nan
        self._closed = False
        self.error: BaseException | None = None
        self.put_count = 0
        self.dropped = 0

    def put(self, frame: Frame) -> None:
        with self._cond:
            if self._frame is not None:
                self.dropped += 1
            self._frame = frame
            self._put_s = self._clock()
            self.put_count += 1
            self._cond.notify()

    def take(self, timeout_s: float) -> Frame | None:
        """The newest frame, or None after ``timeout_s`` or once closed and empty."""
        with self._cond:
            if self._frame is None and not self._closed:
                self._cond.wait(timeout_s)
            frame, self._frame = self._frame, None
            if frame is not None:
                self.taken_put_s = self._put_s
            return frame

    def close(self, error: BaseException | None = None) -> None:
        with self._cond:
            self._closed = True
            self.error = error
            self._cond.notify_all()

    @property
    def finished(self) -> bool:
        """Closed and nothing left to take."""
        with self._cond:
            return self._closed and self._frame is None


# --------------------------------------------------------------------------- target selection


@dataclass(frozen=True, slots=True)
class Selection:
    """The target this frame: the track (None: none), what to report and how it was asked for."""

    track: Track | None
    state: TargetState
    mode: TrackingMode = TrackingMode.RECTANGLE
    radius_norm: float | None = None
    waiting: bool = False  # a designated region is waiting for a confirmed track


def _xyxy(xywh: tuple[float, float, float, float] | np.ndarray) -> np.ndarray:
    x, y, w, h = (float(v) for v in xywh)
    return np.array([x, y, x + w, y + h])


def _carry(xyxy: np.ndarray, h: np.ndarray | None) -> np.ndarray:
    """A region's bounding box after the homography (unchanged without one)."""
    if h is None:
        return xyxy
    x0, y0, x1, y1 = xyxy
    pts = apply_homography(h, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
    if not np.all(np.isfinite(pts)):
        return xyxy
    return np.array([pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max()])


class TargetSelector:
    """Designation state: which track is the target, or which region is waiting for one.

    A command replaces whatever was designated. STOP clears it and, like any command, ends the
    automatic policy: once a ground station has spoken, only it designates. A designated track
    that disappears leaves its last box (grown by ``reacquire_margin``) as a waiting region, so
    the same vehicle re-acquired under a new ID is picked up again.
    """

    def __init__(self, policy: SelectionPolicy = SelectionPolicy.NONE, designation_timeout_s: float = 3.0, reacquire_margin: float = 0.5) -> None:
        self.policy = SelectionPolicy(policy)
        self.timeout_s = designation_timeout_s
        self.margin = reacquire_margin
        self.track_id: int | None = None
        self._region: np.ndarray | None = None  # xyxy px in the current image
        self._point: tuple[float, float] | None = None
        self._region_since_s = 0.0
        self._mode = TrackingMode.RECTANGLE
        self._radius_norm: float | None = None
        self._last_box: np.ndarray | None = None
        self.commanded = False

    def command(self, cmd: CameraCommand, size_px: tuple[int, int], t_s: float) -> None:
        w, h = size_px
        self.commanded = True
        self.track_id, self._last_box = None, None
        if isinstance(cmd, StopTrackingCommand):
            self._region = self._point = None
            return
        if isinstance(cmd, TrackRectangleCommand):
            self._region = np.array([cmd.top_left_x_norm * w, cmd.top_left_y_norm * h, cmd.bottom_right_x_norm * w, cmd.bottom_right_y_norm * h])
            self._point, self._mode, self._radius_norm = None, TrackingMode.RECTANGLE, None
        elif isinstance(cmd, TrackPointCommand):
            px, py = cmd.x_norm * w, cmd.y_norm * h
            r = max(cmd.radius_norm * w, 4.0)  # MAVLink: radius normalised to the image width
            self._region = np.array([px - r, py - r, px + r, py + r])
            self._point, self._mode, self._radius_norm = (px, py), TrackingMode.POINT, cmd.radius_norm
        self._region_since_s = t_s

    def reset(self, t_s: float) -> None:
        """The pipeline restarted: its tracks are gone, keep what was designated as a region."""
        if self.track_id is not None and self._last_box is not None:
            self._lost(t_s)

    def _lost(self, t_s: float) -> None:
        b = self._last_box
        assert b is not None
        grow = self.margin * np.array([b[2] - b[0], b[3] - b[1]])
        grow = np.maximum(grow, 4.0)
        self._region = np.array([b[0] - grow[0], b[1] - grow[1], b[2] + grow[0], b[3] + grow[1]])
        self._point = None
        self._region_since_s = t_s
        self.track_id = None

    def _pick_in_region(self, tracks: list[Track]) -> Track | None:
        r = self._region
        assert r is not None
        if self._point is not None:  # the track whose box holds the point (within the radius), nearest first
            px, py = self._point
            pad = (r[2] - r[0]) / 2
            hits = [t for t in tracks if t.xywh_px[0] - pad <= px <= t.xywh_px[0] + t.xywh_px[2] + pad
                    and t.xywh_px[1] - pad <= py <= t.xywh_px[1] + t.xywh_px[3] + pad]
            return min(hits, key=lambda t: math.hypot(t.xywh_px[0] + t.xywh_px[2] / 2 - px, t.xywh_px[1] + t.xywh_px[3] / 2 - py), default=None)
        region_xywh = np.array([[r[0], r[1], r[2] - r[0], r[3] - r[1]]])
        cx, cy = (r[0] + r[2]) / 2, (r[1] + r[3]) / 2
        best, best_key = None, None
        for t in tracks:
            area = max(t.xywh_px[2] * t.xywh_px[3], 1e-9)
            inside = float(intersection_area(np.array([t.xywh_px]), region_xywh)[0, 0]) / area
            if inside < 0.5:  # most of the track must be under the region
                continue
            key = (round(inside, 2), -math.hypot(t.xywh_px[0] + t.xywh_px[2] / 2 - cx, t.xywh_px[1] + t.xywh_px[3] / 2 - cy))
            if best_key is None or key > best_key:
                best, best_key = t, key
        return best

    def update(self, tracks: tuple[Track, ...], h_prev_to_cur: np.ndarray | None, t_s: float) -> Selection:
        """Advance by one frame's tracks; ``h_prev_to_cur`` carries a waiting region along."""
        live = {t.id: t for t in tracks}
        published = [t for t in tracks if _shown(t)]
        if self._region is not None:
            self._region = _carry(self._region, h_prev_to_cur)
            if self._point is not None:
                self._point = tuple(apply_homography(h_prev_to_cur, np.array([self._point]))[0]) if h_prev_to_cur is not None else self._point  # type: ignore[assignment]
        if self.track_id is not None:
            t = live.get(self.track_id)
            if t is not None and _shown(t):
                self._last_box = _xyxy(t.xywh_px)
                return self._selection(t)
            self._lost(t_s)
        if self._region is not None:
            if t_s - self._region_since_s > self.timeout_s:
                self._region = self._point = None
            else:
                t = self._pick_in_region([t for t in published if t.state is TrackState.CONFIRMED])
                if t is None:
                    return Selection(None, TargetState.IDLE, self._mode, self._radius_norm, waiting=True)
                self.track_id, self._region, self._point, self._last_box = t.id, None, None, _xyxy(t.xywh_px)
                return self._selection(t)
        if not self.commanded and self.policy is not SelectionPolicy.NONE:
            confirmed = [t for t in published if t.state is TrackState.CONFIRMED]
            if confirmed:
                if self.policy is SelectionPolicy.FIRST:
                    t = min(confirmed, key=lambda t: t.id)
                else:
                    t = max(confirmed, key=lambda t: t.xywh_px[2] * t.xywh_px[3])
                self.track_id, self._last_box = t.id, _xyxy(t.xywh_px)
                self._mode, self._radius_norm = TrackingMode.RECTANGLE, None
                return self._selection(t)
        return Selection(None, TargetState.IDLE, self._mode, self._radius_norm)

    def _selection(self, t: Track) -> Selection:
        state = TargetState.ACTIVE if t.state is TrackState.CONFIRMED else TargetState.COASTING
        return Selection(t, state, self._mode, self._radius_norm)


# --------------------------------------------------------------------------- the sim camera


def _parse_sim_uri(uri: str) -> tuple[str, int, int | None]:
    """``sim:NAME[?seed=N&frames=N]`` → (name, seed, frames); SourceError otherwise."""
    from sitl.scenarios import names

    name, _, q = uri[4:].partition("?")
    params = {k: v[-1] for k, v in parse_qs(q, keep_blank_values=True).items()} if q else {}
    unknown = set(params) - {"seed", "frames"}
    if unknown:
        raise SourceError(uri, f"unknown option(s) {', '.join(sorted(unknown))}; allowed: frames, seed")
    if name not in names():
        raise SourceError(uri, f"unknown scenario {name!r}; choose one of {', '.join(names())}")
    out: dict[str, int] = {}
    for key, lo in (("seed", 0), ("frames", 1)):
        if key in params:
            try:
                out[key] = int(params[key])
            except ValueError:
                raise SourceError(uri, f"{key} must be a whole number, got {params[key]!r}") from None
            if out[key] < lo:
                raise SourceError(uri, f"{key} must be >= {lo}, got {out[key]}")
    return name, out.get("seed", 0), out.get("frames")


def scenario_camera(scenario) -> CameraConfig:
    """The camera model a scenario renders with (pinhole, its mount)."""
    m = scenario.flight.mount
    return CameraConfig.from_hfov(scenario.width_px, scenario.height_px, scenario.hfov_deg,
                                  mount_roll_deg=m.roll_deg, mount_pitch_deg=m.pitch_deg, mount_yaw_deg=m.yaw_deg)


class TelemetrySimCamera:
    """The ``sim:`` source driven by telemetry: renders what the camera sees where MAVLink says it is.

    Frames are filmed at the scenario's fps on our clock, each at the pose telemetry gives for
    its capture instant (attitude interpolated or extrapolated up to the buffer's
    ``max_extrapolation_s``, position, at its lower rate, up to ``position_max_extrapolation_s``);
    when telemetry is too late for that, at the newest instant both reach. Each is rendered
    with :meth:`sitl.render.Simulator.render_view` at that pose; the ground vehicles are placed
    at the flight time the autopilot's boot clock gives (``boot_ms_at_start`` of the scenario is
    flight time 0, as ``SimVehicle`` does). When telemetry stops the simulated camera keeps
    filming: flight time runs on from the last fix and the pose is the scenario's own. Frames
    come no faster than the scenario's fps.
    """

    def __init__(self, scenario, buffer: TelemetryBuffer, camera: CameraConfig, *, clock: Callable[[], float], stop: threading.Event,
                 loop: bool = True, stale_s: float = 0.5, resize: tuple[int, int] | None = None, truth_frames: int = 256) -> None:
        from sitl.render import Simulator

        self.scenario = scenario
        self.sim = Simulator(scenario)
        self._buffer, self._camera, self._clock, self._stop = buffer, camera, clock, stop
        self._loop, self._stale_s, self._resize = loop, stale_s, resize
        size = resize or (scenario.width_px, scenario.height_px)
        self.info = SourceInfo(f"sim:{scenario.name}", "sim-telemetry", scenario.fps, None, size)
        self._truth: "OrderedDict[int, tuple[float, object]]" = OrderedDict()
        self._truth_frames = truth_frames
        self._lock = threading.Lock()
        self.finished = False  # the flight ended (loop False)
        self.frames_from_telemetry = 0
        self.frames_dead_reckoned = 0

    def truth(self, index: int) -> tuple[float, object] | None:
        """(flight time, :class:`sitl.render.FrameTruth`) of a recent frame, for the demo's summary."""
        with self._lock:
            return self._truth.get(index)

    def _flight_time(self, boot_ms: float) -> float:
        el = max(0.0, (boot_ms - self.scenario.boot_ms_at_start) / 1000.0)
        d = self.scenario.duration_s
        return el % d if self._loop and d > 0 else el

    def _pose(self, state) -> CameraPose:
        sc = self.scenario
        n, e = ned_from_geodetic(state.lat_deg, state.lon_deg, sc.lat0_deg, sc.lon0_deg)
        if sc.flight.mount.stabilised:
            r = rot_z(state.yaw_rad) @ self._camera.r_body_from_cam()
        else:
            r = camera_rotation(self._camera, state.roll_rad, state.pitch_rad, state.yaw_rad, state.gimbal)
        return CameraPose(r, np.array([float(n), float(e), -state.relative_alt_m]))

    def __iter__(self) -> Iterator[Frame]:
        import cv2

        period = 1.0 / self.scenario.fps
        due = self._clock()
        k = 0
        last_t: float | None = None
        anchor: tuple[float, float] | None = None  # (our time, flight time) of the last telemetry frame

        def placed(t_s: float, now_s: float):
            """The vehicle at ``t_s`` when telemetry gives its position there, else None."""
            s = self._buffer.state_at(t_s, now_s).state
            return s if s is not None and s.has_position else None

        while not self._stop.is_set():
            wait = due - self._clock()
            if wait > 0 and self._stop.wait(wait):
                return
            now = self._clock()
            # Film now, as a camera does: the pose at this instant, interpolated or (position at
            # its lower rate) extrapolated within the buffer's bounds. Only when telemetry is too
            # late for that, at the newest instant both attitude and position reach.
            t_cap: float | None = now
            state = placed(now, now) if last_t is None or now > last_t else None
            if state is None:
                t_cap = self._buffer.newest_common_time_s()
                if t_cap is not None and now - t_cap <= self._stale_s and (last_t is None or t_cap > last_t):
                    state = placed(t_cap, now)
            if state is not None:
                t_flight = self._flight_time(state.boot_ms)
                pose = self._pose(state)
                anchor = (t_cap, (state.boot_ms - self.scenario.boot_ms_at_start) / 1000.0)
                self.frames_from_telemetry += 1
            elif t_cap is not None and now - t_cap <= self._stale_s:
                self._stop.wait(0.005)  # fresh telemetry, just nothing new since the last frame
                continue
            elif anchor is not None:  # telemetry lost: the camera keeps filming
                t_cap = max(now, (last_t or now) + 1e-3)
                el = anchor[1] + (t_cap - anchor[0])
                d = self.scenario.duration_s
                t_flight = el % d if self._loop and d > 0 else el
                pose = self.sim.pose_at(t_flight)
                self.frames_dead_reckoned += 1
            else:
                self._stop.wait(0.02)  # never heard the autopilot: nothing to point at yet
                continue
            if not self._loop and t_flight > self.scenario.duration_s + 1e-9:
                self.finished = True
                return
            img, truth = self.sim.render_view(t_flight, pose)
            if self._resize is not None and (img.shape[1], img.shape[0]) != self._resize:
                img = cv2.resize(img, self._resize, interpolation=cv2.INTER_AREA)
            with self._lock:
                self._truth[k] = (t_flight, truth)
                while len(self._truth) > self._truth_frames:
                    self._truth.popitem(last=False)
            yield Frame(k, int(round(t_cap * 1e9)), img)
            k += 1
            last_t = t_cap
            due = max(due + period, self._clock() - period)


def _paced(frames: Iterator[Frame], clock: Callable[[], float], stop: threading.Event) -> Iterator[Frame]:
    """An offline source replayed in real time: each frame released at its own offset from the
    first and stamped with our clock at release, as a camera would deliver it."""
    t0_s: float | None = None
    for f in frames:
        if t0_s is None:
            t0_s = clock() - f.t_ns / 1e9
        wait = t0_s + f.t_ns / 1e9 - clock()
        if wait > 0 and stop.wait(wait):
            return
        yield Frame(f.index, int(round(clock() * 1e9)), f.image_bgr)


# --------------------------------------------------------------------------- the app


@dataclass(frozen=True, slots=True)
class AppStats:
    """A snapshot of the loop for status lines, tests and the demo summary."""

    elapsed_s: float
    frames_in: int
    frames_processed: int
    frames_dropped: int
    fps: float
    vision_errors: int
    last_error: str | None
    commands: int
    tracks_confirmed: int
    track_ids: int
    target_id: int | None
    target_state: TargetState
    prior: dict[str, int]
    last_prior: str
    link_state: str
    telemetry_rejected: dict[str, int]
    messages_in: int
    messages_out: int
    source_state: str = "-"  # live sources: "live" or "LOST", with reconnects once lost
    source_reconnects: int = 0
    link_trouble: str = ""  # why the autopilot is not heard ("" while it is, or without MAVLink)


@dataclass(frozen=True, slots=True)
class FrameReport:
    """What one processed frame produced, for an observer (the demo's ground-truth summary)."""

    frame: Frame
    result: StepResult
    selection: Selection
    status: TargetStatus
    prior: PriorStatus
    received_s: float = math.nan  # live sources: when the frame reached the loop (our clock)
    processed_s: float = math.nan  # when its status was handed to the MAVLink camera


class App:
    """The companion loop. Build it, :meth:`run` it (blocking), :meth:`stop` it from anywhere.

    ``source`` injects an opened :class:`Source` instead of ``config.source``'s; ``scenario``
    injects the scenario a ``sim:`` source renders (otherwise built from the URI);
    ``observer`` is called on the loop thread after every processed frame. ``recorder`` (a
    :class:`logs.recorder.FlightRecorder`, not yet opened) records the flight: the app opens it
    with the run's metadata, feeds it every frame, telemetry sample and MAVLink frame, and
    closes it; the pipeline then sees each frame as recorded (decoded JPEG) so replay is exact.
    """

    def __init__(self, config: AppConfig, *, clock: Callable[[], float] = time.monotonic, out: TextIO | None = None,
                 source: Source | None = None, scenario=None, observer: Callable[[FrameReport], None] | None = None,
                 stop_event: threading.Event | None = None, recorder=None) -> None:
        self.config = config
        self._recorder = recorder
        self._coded = None  # logs.recorder.CodedFrames over an offline source while recording
        self._diag_at_s = clock()
        self._clock = clock
        self._out = out if out is not None else sys.stderr
        self._injected_source = source
        self._source: Source | None = None
        self._scenario = scenario
        self._observer = observer
        self._stop = stop_event if stop_event is not None else threading.Event()
        self._interrupted = False
        self._lock = threading.Lock()
        self._commands: "queue.Queue[CameraCommand]" = queue.Queue()
        self._buffer = TelemetryBuffer(config.telemetry, clock=clock)
        self._ids = itertools.count(1)
        self._pipeline = Pipeline(config.pipeline, ids=self._ids)
        self._selector = TargetSelector(config.selection, config.designation_timeout_s, config.reacquire_margin)
        self.camera: MavlinkCamera | None = None
        self.sim_camera: TelemetrySimCamera | None = None
        self._trouble_at_close = ""
        self.source_info: SourceInfo | None = None
        self.camera_model: CameraConfig | None = None
        self._slot: LatestFrame | None = None
        self._capture: threading.Thread | None = None
        self._t0_s = clock()
        self._n_in = self._n_done = 0
        self._vision_errors = 0
        self._last_error: str | None = None
        self._n_commands = 0
        self._prior_counts: Counter[str] = Counter()
        self._last_prior = "none"
        self._track_ids: set[int] = set()
        self._n_confirmed = 0
        self._target_id: int | None = None
        self._target_state = TargetState.IDLE
        self._prev_t_s: float | None = None
        self._local_clock = False
        self._size: tuple[int, int] = (0, 0)
        self._geo_origin: tuple[float, float] | None = None
        self._geo_track: int | None = None
        self._geo_hist: deque[tuple[float, float, float]] = deque(maxlen=256)
        self._progress_at = (self._t0_s, 0)

    # ------------------------------------------------------------------ control

    def stop(self, interrupted: bool = False) -> None:
        """Ask the loop to end (thread- and signal-safe)."""
        self._interrupted = self._interrupted or interrupted
        self._stop.set()

    def stats(self) -> AppStats:
        now = self._clock()
        with self._lock:
            dropped = self._slot.dropped if self._slot is not None else 0
            n_in = self._slot.put_count if self._slot is not None else self._n_in
            t_prev, n_prev = self._progress_at
            cam = self.camera
            ls = cam.link_stats() if cam is not None else ()
            link = cam.autopilot().state.value if cam is not None else "off"
            trouble = cam.autopilot_trouble() if cam is not None else ""
            src_status = self._source.status() if self._source is not None and self._source.status is not None else None
            if src_status is not None:
                src_state = src_status.describe()
            elif self.sim_camera is not None and self.sim_camera.frames_from_telemetry == 0:
                src_state = "waiting for the autopilot's attitude and position"
            else:
                src_state = "-"
            return AppStats(
                now - self._t0_s, n_in, self._n_done, dropped, (self._n_done - n_prev) / max(now - t_prev, 1e-9),
                self._vision_errors, self._last_error, self._n_commands, self._n_confirmed, len(self._track_ids), self._target_id, self._target_state,
                dict(self._prior_counts), self._last_prior, link, self._buffer.stats().rejected,
                sum(s.messages_in for s in ls), sum(s.messages_out for s in ls),
                src_state, src_status.reconnects if src_status is not None else 0, trouble,
            )

    @property
    def telemetry(self) -> TelemetryBuffer:
        return self._buffer

    # ------------------------------------------------------------------ callbacks (link threads)

    def _on_command(self, cmd: CameraCommand) -> None:
        self._commands.put(cmd)

    def _on_telemetry(self, sample: Telemetry) -> None:
        self._buffer.add(sample)
        if self._recorder is not None:
            self._recorder.record_telemetry(sample)

    # ------------------------------------------------------------------ opening

    def _open(self) -> Iterator[Frame] | None:
        """Open the source and the link; returns the offline frame iterator (None when live)."""
        cfg = self.config
        is_sim = cfg.source.startswith("sim:") and self._injected_source is None
        live_sim = is_sim and bool(cfg.mavlink) and cfg.mode is not RunMode.OFFLINE
        if is_sim and self._scenario is None:
            from sitl.scenarios import build

            name, seed, frames = _parse_sim_uri(cfg.source)
            self._scenario = build(name, seed=seed, n_frames=frames)
        if live_sim:
            cam = cfg.camera or scenario_camera(self._scenario)
            self.sim_camera = TelemetrySimCamera(self._scenario, self._buffer, cam, clock=self._clock, stop=self._stop,
                                                 loop=cfg.sim_loop, stale_s=cfg.telemetry.timeout_s, resize=cfg.resize)
            src: Source = Source(self.sim_camera.info, iter(self.sim_camera))
        else:
            src = self._injected_source or open_source(cfg.source, cfg.resize, cfg.live)
        self._source = src
        info = src.info
        self.source_info = info
        self._size = info.size_px
        if cfg.camera is not None:
            cam = cfg.camera
        elif is_sim:
            cam = scenario_camera(self._scenario)
        else:
            cam = CameraConfig.from_hfov(info.size_px[0], info.size_px[1], cfg.hfov_deg)
        if (cam.width_px, cam.height_px) != info.size_px:
            cam = cam.scaled(*info.size_px)
        self.camera_model = cam
        if cfg.mode is RunMode.OFFLINE and info.kind in _LIVE_KINDS:
            raise SourceError(cfg.source, "a live source runs in real time; drop --offline")
        rec = self._recorder
        if rec is not None:
            from logs.recorder import flight_metadata

            if rec.out is None:
                rec.out = self._out
            rec.open(flight_metadata(info, cfg.pipeline, rec.config, app_config=cfg, camera=cam))
        paced = cfg.mode is RunMode.REALTIME and info.kind != "sim-telemetry" and info.kind not in _LIVE_KINDS
        live = info.kind == "sim-telemetry" or info.kind in _LIVE_KINDS or paced
        self._local_clock = info.kind == "sim-telemetry" or paced or (info.kind in _LIVE_KINDS and self._clock is time.monotonic)
        if cfg.mavlink:
            link = dataclasses.replace(cfg.link, resolution_h_px=info.size_px[0], resolution_v_px=info.size_px[1])
            self.camera = MavlinkCamera(link, list(cfg.mavlink), on_command=self._on_command, on_telemetry=self._on_telemetry, clock=self._clock,
                                        tap=rec.record_mavlink if rec is not None and rec.opened else None)
            self.camera.start()  # EndpointError/OSError: run() reports it and closes the source
        if not live:
            if rec is not None and rec.opened:
                from logs.recorder import CodedFrames

                self._coded = CodedFrames(src, rec.config.jpeg_quality, exact=rec.config.exact_replay)
                return self._coded
            return iter(src)
        self._slot = LatestFrame(self._clock)
        frames_live = _paced(iter(src), self._clock, self._stop) if paced else iter(src)
        self._capture = threading.Thread(target=self._capture_loop, args=(frames_live,), name="capture", daemon=True)
        self._capture.start()
        return None

    def _capture_loop(self, frames: Iterator[Frame]) -> None:
        slot = self._slot
        assert slot is not None
        rec = self._recorder if self._recorder is not None and self._recorder.opened else None
        if rec is not None:
            from logs.recorder import code_frame
        try:
            for frame in frames:
                slot.put(code_frame(frame, rec.config.jpeg_quality, rec.config.exact_replay) if rec is not None else frame)  # type: ignore[arg-type]
                if self._stop.is_set():
                    break
        except Exception as e:  # a failing camera ends the run, with its reason
            log.exception("capture failed")
            slot.close(e)
            return
        slot.close()

    def _close(self) -> None:
        self._stop.set()
        src = self._source
        if src is not None and src.status is not None:
            src.close()  # a live source: wakes the capture thread from a read or a reconnect backoff
        if self._capture is not None:
            self._capture.join(5.0)
        if self._coded is not None:
            self._coded.close()
        if src is not None:
            try:
                src.close()
            except Exception:
                log.exception("closing the source failed")
        if self.camera is not None:
            self._trouble_at_close = self.camera.autopilot_trouble()  # the links' counters go with them
            self.camera.set_target(None)
            self.camera.stop()
        if self._recorder is not None and self._recorder.opened:
            self._diagnostics(force=True)
            st = self._recorder.close()
            drops = f", {sum(st.dropped.values())} items dropped ({', '.join(f'{k} {v}' for k, v in sorted(st.dropped.items()))})" if st.dropped else ""
            print(f"companion: flight recorded to {st.path} ({st.bytes_written / 1e6:.1f} MB{drops})"
                  + (f"; {st.error}" if st.error else ""), file=self._out, flush=True)

    # ------------------------------------------------------------------ the loop

    def run(self) -> int:
        """Run until the source ends, ``max_frames``, :meth:`stop` or a signal; the exit code."""
        cfg = self.config
        self._t0_s = self._clock()
        self._progress_at = (self._t0_s, 0)
        try:
            frames = self._open()
        except (SourceError, EndpointError) as e:
            print(f"companion: {e}", file=self._out)
            self._close()
            return EXIT_USAGE
        except OSError as e:  # e.g. a port already in use
            print(f"companion: {e}", file=self._out)
            self._close()
            return EXIT_FAILURE
        code = EXIT_OK
        try:
            while not self._stop.is_set():
                self._drain_commands(self._prev_t_s or 0.0)
                if frames is not None:
                    try:
                        frame = next(frames, None)
                    except Exception as e:  # a source failing mid-stream ends the run, with its reason
                        print(f"companion: source failed: {e}", file=self._out)
                        code = EXIT_FAILURE
                        break
                    if frame is None:
                        break
                    self._n_in += 1
                    received_s = math.nan
                else:
                    assert self._slot is not None
                    frame = self._slot.take(0.1)
                    received_s = self._slot.taken_put_s
                    if frame is None:
                        if self._slot.finished:
                            if self._slot.error is not None:
                                print(f"companion: source failed: {self._slot.error}", file=self._out)
                                code = EXIT_FAILURE
                            break
                        self._progress()
                        continue
                self._process(frame, received_s)
                self._progress()
                self._diagnostics()
                if cfg.max_frames is not None and self._n_done >= cfg.max_frames:
                    break
        finally:
            self._close()
        s = self.stats()
        errs = f", {s.vision_errors} vision errors (last: {s.last_error})" if s.vision_errors else ""
        recon = f", source reconnected {s.source_reconnects} times" if s.source_reconnects else ""
        unheard = f"; the autopilot was never heard ({self._trouble_at_close})" if s.link_state == "never_heard" else ""
        notes = "".join(f"; {note}" for note in self._source.notes()) if self._source is not None else ""
        print(f"companion: {s.frames_processed} frames processed, {s.frames_dropped} dropped in {s.elapsed_s:.1f} s{recon}; "
              f"{s.track_ids} confirmed track IDs{errs}{unheard}{notes}", file=self._out, flush=True)
        return EXIT_INTERRUPTED if self._interrupted else code

    def _drain_commands(self, t_s: float) -> None:
        while True:
            try:
                cmd = self._commands.get_nowait()
            except queue.Empty:
                return
            self._selector.command(cmd, self._size, t_s)
            with self._lock:
                self._n_commands += 1
            log.info("command %s", type(cmd).__name__)

    def _prior_for(self, t_s: float, now_s: float) -> tuple[PriorStatus, object]:
        if not self._local_clock:
            return PriorStatus(None, Why.NOT_LOCAL_CLOCK, "frames are not timed by our clock"), None
        cam = self.camera_model
        assert cam is not None
        b = self._buffer.state_at(t_s, now_s)
        if self._prev_t_s is None:
            return PriorStatus(None, Why.FIRST_FRAME), b.state
        a = self._buffer.state_at(self._prev_t_s, now_s)
        return prior_between(a, b, cam, self.config.telemetry.prior_confident), b.state

    def _process(self, item: Frame | tuple[Frame, bytes], received_s: float = math.nan) -> None:
        frame, jpeg = item if isinstance(item, tuple) else (item, None)
        now = self._clock()
        t_s = frame.t_ns / 1e9
        self._size = (frame.image_bgr.shape[1], frame.image_bgr.shape[0])
        try:
            prior, state = self._prior_for(t_s, now)
            with self._lock:
                self._prior_counts[prior.why.value] += 1
                self._last_prior = prior.why.value + (f" ({prior.detail})" if prior.detail and prior.prior is None else "")
            result = self._pipeline.track(frame, prior.prior)
            self._prev_t_s = t_s
            h = result.motion.H if result.motion is not None and result.motion.ok else None
            sel = self._selector.update(result.tracks, h, t_s)
            status = self._status(sel, state, now)
        except Exception as e:  # the policy: a vision fault costs this frame, never the process
            self._vision_error(e, frame, jpeg, now)
            return
        if self.camera is not None:
            self.camera.set_target(status)  # reported now: learning from this frame changes nothing in it
        with self._lock:  # what stats() says is what the camera reports, from the same instant
            self._target_id = sel.track.id if sel.track is not None else None
            self._target_state = sel.state
        processed_s = self._clock()
        try:
            result = self._pipeline.learn(result)
        except Exception as e:  # as above: its status went out, but the record says it failed
            self._vision_error(e, frame, jpeg, now)
            return
        self._record(frame, jpeg, result, prior, sel, status, now)
        confirmed = [t for t in result.tracks if _shown(t)]
        with self._lock:
            self._n_done += 1
            self._n_confirmed = len(confirmed)
            self._track_ids.update(t.id for t in confirmed)
        if self._observer is not None:
            try:
                self._observer(FrameReport(frame, result, sel, status, prior, received_s, processed_s))
            except Exception:
                log.exception("frame observer failed")

    def _record(self, frame: Frame, jpeg: bytes | None, result: StepResult | None, prior: PriorStatus | None, sel: Selection | None,
                status: TargetStatus | None, now_s: float, error: str | None = None) -> None:
        rec = self._recorder
        if rec is None or not rec.opened:
            return
        from logs.recorder import FrameRecord

        truth = None
        if self.sim_camera is not None:
            got = self.sim_camera.truth(frame.index)
            truth = got[1] if got is not None else None
        elif self._source is not None and getattr(self._source, "truth", None) is not None:
            truth = self._source.truth(frame.index)
        fix = None
        if status is not None and status.has_geo and sel is not None and sel.track is not None:
            fix = (status.lat_deg, status.lon_deg, status.alt_amsl_m if status.alt_amsl_m is not None else 0.0, status.h_acc_m)
        latency = (now_s - frame.t_ns / 1e9) * 1e3 if self._local_clock else None
        if result is not None:
            latency = (latency or 0.0) + result.timings_ms["total"]
        rec.record_frame(FrameRecord(
            frame.index, frame.t_ns, self._size, jpeg, result, prior.prior if prior is not None else None,
            prior.why.value if prior is not None else "", latency,
            sel.track.id if sel is not None and sel.track is not None else None, sel.state.value if sel is not None else "",
            fix, truth, error))

    def _diagnostics(self, force: bool = False) -> None:
        """Once a second: loop, drop, timing and link figures into ``/diagnostics``."""
        rec = self._recorder
        now = self._clock()
        if rec is None or not rec.opened or (not force and now - self._diag_at_s < 1.0):
            return
        self._diag_at_s = now
        s = self.stats()
        cam = self.camera
        links = [dataclasses.asdict(x) for x in cam.link_stats()] if cam is not None else []
        rec.record_diagnostics({"frames_in": s.frames_in, "frames_processed": s.frames_processed, "frames_dropped": s.frames_dropped,
                                "vision_errors": s.vision_errors, "last_error": s.last_error, "fps": s.fps, "link_state": s.link_state,
                                "prior": s.prior, "telemetry_rejected": s.telemetry_rejected, "messages_in": s.messages_in,
                                "messages_out": s.messages_out, "links": links, "target_id": s.target_id, "target_state": s.target_state.value})

    def _vision_error(self, e: Exception, frame: Frame, jpeg: bytes | None, now_s: float) -> None:
        """A vision fault costs this frame (recorded as failed) and the pipeline's state, never the process."""
        log.exception("frame processing failed")
        what = f"{type(e).__name__}: {e}"[:200]
        self._record(frame, jpeg, None, None, None, None, now_s, what)
        t_s = frame.t_ns / 1e9
        with self._lock:
            self._vision_errors += 1
            self._last_error = what
            self._target_id, self._target_state = None, TargetState.IDLE
        self._selector.reset(t_s)
        self._pipeline = Pipeline(self.config.pipeline, ids=self._ids)  # IDs continue, never reused
        self._prev_t_s = None
        if self.camera is not None:
            self.camera.set_target(TargetStatus(TargetState.IDLE, now_s))

    def _velocity(self, track_id: int, t_s: float, north_m: float, east_m: float) -> tuple[float, float, float] | None:
        """Ground velocity from the target's recent fixes (least squares over the window)."""
        if self._geo_track != track_id:
            self._geo_track = track_id
            self._geo_hist.clear()
        self._geo_hist.append((t_s, north_m, east_m))
        while self._geo_hist and t_s - self._geo_hist[0][0] > self.config.velocity_window_s:
            self._geo_hist.popleft()
        if len(self._geo_hist) < 3 or self._geo_hist[-1][0] - self._geo_hist[0][0] < 0.3:
            return None
        a = np.array(self._geo_hist)
        t = a[:, 0] - a[:, 0].mean()
        den = float(t @ t)
        return float(t @ a[:, 1]) / den, float(t @ a[:, 2]) / den, 0.0

    def _status(self, sel: Selection, state, now_s: float) -> TargetStatus:
        t = sel.track
        if t is None:
            return TargetStatus(TargetState.IDLE, now_s)
        w, h = self._size
        x, y, bw, bh = t.xywh_px
        clip = lambda v, hi: min(max(v / hi, 0.0), 1.0)  # noqa: E731
        rect = (clip(x, w), clip(y, h), clip(x + bw, w), clip(y + bh, h))
        cx, cy = x + bw / 2, y + bh / 2
        kw: dict = dict(mode=sel.mode, rect_norm=rect)
        if sel.mode is TrackingMode.POINT:
            kw.update(point_norm=(clip(cx, w), clip(cy, h)), radius_norm=sel.radius_norm)
        cam = self.camera_model
        view = state.camera_view(cam) if state is not None and cam is not None else None
        fix = locate(cam, view, (cx, cy), self.config.uncertainty, self.config.target_height_m) if view is not None else None
        if fix is not None:
            if self._geo_origin is None:
                self._geo_origin = (fix.lat_deg, fix.lon_deg)
            n, e = ned_from_geodetic(fix.lat_deg, fix.lon_deg, *self._geo_origin)
            vel = self._velocity(t.id, state.t_local_s, float(n), float(e))
            kw.update(lat_deg=fix.lat_deg, lon_deg=fix.lon_deg, alt_amsl_m=fix.alt_amsl_m, h_acc_m=fix.h_acc_m, dist_m=fix.range_m, vel_ned_m_s=vel)
            if vel is not None and math.hypot(vel[0], vel[1]) > 0.5:
                kw["hdg_rad"] = math.atan2(vel[1], vel[0])
        return TargetStatus(sel.state, now_s, **kw)

    def _progress(self) -> None:
        iv = self.config.progress_interval_s
        now = self._clock()
        if iv <= 0 or now - self._progress_at[0] < iv:
            return
        s = self.stats()
        with self._lock:
            self._progress_at = (now, self._n_done)
        target = f"#{s.target_id} {s.target_state.value}" if s.target_id is not None else "none"
        errs = f" | errors {s.vision_errors}" if s.vision_errors else ""
        source = f" | source {s.source_state}" if s.source_state != "-" else ""
        trouble = f" ({s.link_trouble})" if s.link_trouble else ""
        if self._recorder is not None and self._recorder.error:
            errs += " | recording stopped"
        print(f"companion {s.elapsed_s:6.1f} s | {s.fps:5.1f} fps | frames {s.frames_processed} dropped {s.frames_dropped}{source} | "
              f"tracks {s.tracks_confirmed} | target {target} | autopilot {s.link_state}{trouble} | prior {s.last_prior}{errs}",
              file=self._out, flush=True)


# --------------------------------------------------------------------------- entry points


class _Signals:
    """SIGINT/SIGTERM → :meth:`App.stop` while inside; previous handlers restored on exit."""

    def __init__(self, app: App, enabled: bool) -> None:
        self._app = app
        self._enabled = enabled and threading.current_thread() is threading.main_thread()
        self._old: dict[int, object] = {}

    def __enter__(self) -> "_Signals":
        if self._enabled:
            self._old[signal.SIGINT] = signal.signal(signal.SIGINT, lambda *_: self._app.stop(interrupted=True))
            self._old[signal.SIGTERM] = signal.signal(signal.SIGTERM, lambda *_: self._app.stop())
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)  # type: ignore[arg-type]


def run_app(config: AppConfig, *, clock: Callable[[], float] = time.monotonic, out: TextIO | None = None,
            stop_event: threading.Event | None = None, install_signal_handlers: bool = True, source: Source | None = None,
            observer: Callable[[FrameReport], None] | None = None, recorder=None) -> int:
    """Run the companion with ``config``; returns the exit code.

    0 done (end of source, ``max_frames``, SIGTERM or ``stop_event``), 1 the source failed while
    running, 2 the source or a MAVLink endpoint could not be opened (one line on ``out``, default
    stderr), 130 SIGINT. Signal handlers are installed only on the main thread.
    """
    app = App(config, clock=clock, out=out, source=source, observer=observer, stop_event=stop_event, recorder=recorder)
    with _Signals(app, install_signal_handlers):
        return app.run()


def run_builtin_demo(scenario: str = "pan-convoy", *, seed: int = 0, n_frames: int | None = None,
                     gcs_endpoint: str = "udpin:127.0.0.1:0", selection: SelectionPolicy = SelectionPolicy.FIRST,
                     out: TextIO | None = None, stop_event: threading.Event | None = None,
                     install_signal_handlers: bool = True, link: CameraLinkConfig | None = None,
                     no_telemetry_timeout_s: float = 15.0, recorder=None) -> int:
    """Fly a scenario with a simulated ArduPilot over real sockets and run the companion on it.

    The vehicle (:class:`sitl.vehicle.SimVehicle`) listens on TCP for the camera and on
    ``gcs_endpoint`` for a ground station (both on 127.0.0.1); the app renders frames at the
    pose the vehicle's telemetry reports, tracks, and serves the camera protocol. At the end of
    the flight it prints frames, drops, tracks, MAVLink messages and — the simulation knows the
    truth — how far the reported target position was from the true vehicle.
    """
    from sitl.scenarios import build
    from sitl.vehicle import SimVehicle, VehicleConfig
    from tracking.geometry import iou_matrix

    out = out if out is not None else sys.stdout
    try:
        sc = build(scenario, seed=seed, n_frames=n_frames)
    except KeyError as e:
        print(f"companion: {e.args[0]}", file=out)
        return EXIT_USAGE
    from sitl.render import Simulator

    Simulator(sc)  # build (and cache) the world before the flight starts: it takes seconds
    try:
        vehicle = SimVehicle(sc, ["tcpin:127.0.0.1:0", gcs_endpoint], VehicleConfig(loop=False)).start()
    except EndpointError as e:
        print(f"companion: {e}", file=out)
        return EXIT_USAGE
    tcp_port = vehicle.local_addresses()[0][1]
    gcs_addr = vehicle.local_addresses()[1]
    print(f"demo: simulated ArduPilot flying {sc.name} (seed {seed}, {sc.duration_s:.0f} s); "
          f"camera on tcp:127.0.0.1:{tcp_port}; ground station link {gcs_endpoint}"
          + (f" (bound to {gcs_addr[0]}:{gcs_addr[1]})" if gcs_addr else ""), file=out, flush=True)
    cfg = AppConfig(source=f"sim:{sc.name}?seed={seed}", mavlink=(f"tcp:127.0.0.1:{tcp_port}",), selection=selection,
                    sim_loop=False, link=link or CameraLinkConfig())
    errors_m: list[float] = []
    target_frames = 0
    # What the camera saw and what vision made of it: a flight that ends with no tracks says
    # whether the vehicles were out of view, the homography failed, or nothing was detected.
    in_view: list[int] = []
    blobs = detections = 0
    motion: Counter[str] = Counter()
    stop = stop_event if stop_event is not None else threading.Event()
    app_box: list[App] = []

    def observe(r: FrameReport) -> None:
        nonlocal target_frames, blobs, detections
        app = app_box[0]
        if r.selection.track is not None:
            target_frames += 1
        motion[r.result.motion.status.value if r.result.motion is not None else "first_frame"] += 1
        blobs += len(r.result.blobs)
        detections += len(r.result.detections)
        sim = app.sim_camera
        seen = sim.truth(r.frame.index) if sim is not None else None
        if seen is not None:
            in_view.append(int(np.count_nonzero(seen[1].in_view & (seen[1].visibility > 0))))  # type: ignore[attr-defined]
        if sim is None or not r.status.has_geo or r.selection.track is None:
            return
        got = sim.truth(r.frame.index)
        if got is None:
            return
        _, truth = got
        ious = iou_matrix(np.array([r.selection.track.xywh_px]), truth.xywh_px)[0]  # type: ignore[attr-defined]
        i = int(np.argmax(ious)) if len(ious) else -1
        if i < 0 or ious[i] < 0.1:
            return
        n, e = ned_from_geodetic(r.status.lat_deg, r.status.lon_deg, sc.lat0_deg, sc.lon0_deg)
        tn, te = truth.centre_ne_m[i]  # type: ignore[attr-defined]
        errors_m.append(math.hypot(float(n) - tn, float(e) - te))

    app = App(cfg, out=out, scenario=sc, observer=observe, stop_event=stop, recorder=recorder)
    app_box.append(app)

    def watchdog() -> None:  # a vehicle that never talks must not hang the demo
        end = time.monotonic() + no_telemetry_timeout_s
        while not stop.wait(0.2):
            if app.stats().frames_in > 0:
                return
            if time.monotonic() > end:
                print(f"companion: no telemetry from the simulated vehicle in {no_telemetry_timeout_s:g} s", file=out)
                app.stop()
                return

    t0 = time.monotonic()
    threading.Thread(target=watchdog, name="demo-watchdog", daemon=True).start()
    try:
        with _Signals(app, install_signal_handlers):
            code = app.run()
    finally:
        vstats = vehicle.link_stats()
        vehicle.stop()
    s = app.stats()
    dt = time.monotonic() - t0
    print(f"demo sim:{sc.name}: {s.frames_in} frames rendered from telemetry in {dt:.1f} s, {s.frames_processed} processed "
          f"({s.frames_processed / max(dt, 1e-9):.1f} fps), {s.frames_dropped} dropped; {s.track_ids} confirmed track IDs for "
          f"{len(sc.vehicles)} simulated vehicles; a target reported in {target_frames} frames", file=out)
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(s.telemetry_rejected.items())) or "none"
    print(f"  MAVLink: camera received {s.messages_in} and sent {s.messages_out} messages; vehicle received "
          f"{sum(v.messages_in for v in vstats)} and sent {sum(v.messages_out for v in vstats)}; telemetry rejected: {rejected}; "
          f"prior: {', '.join(f'{k} {v}' for k, v in sorted(s.prior.items())) or 'none'}", file=out)
    n_obs = max(sum(motion.values()), 1)  # frames observed
    print(f"  vision: vehicles in view {np.mean(in_view) if in_view else 0:.1f} per frame (max {max(in_view, default=0)}); "
          f"blobs {blobs / n_obs:.1f}, detections {detections / n_obs:.1f} per frame; motion: "
          + (", ".join(f"{k} {v}" for k, v in sorted(motion.items())) or "none"), file=out)
    if errors_m:
        e = np.array(errors_m)
        print(f"  GEO status vs the true vehicle position: median {np.median(e):.2f} m, 95% {np.percentile(e, 95):.2f} m, "
              f"max {e.max():.2f} m over {len(e)} frames", file=out)
    else:
        print("  GEO status vs the true vehicle position: no located target to compare", file=out)
    if s.vision_errors:
        print(f"  vision errors: {s.vision_errors} (last: {s.last_error})", file=out)
    out.flush()
    if code == EXIT_OK and s.frames_in == 0:
        return EXIT_FAILURE
    return code
