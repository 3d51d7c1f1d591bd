"""A MAVLink camera with tracking (camera protocol v2): a thin stateful shell on pure functions.

What it does on the wire, and why:

* Its own HEARTBEAT (MAV_TYPE_CAMERA) so ground stations and the autopilot's router find it.
* CAMERA_INFORMATION with the tracking capability flags on MAV_CMD_REQUEST_MESSAGE (and the
  legacy MAV_CMD_REQUEST_CAMERA_INFORMATION), which is how QGC decides to offer tracking.
* MAV_CMD_CAMERA_TRACK_POINT / TRACK_RECTANGLE / STOP_TRACKING are validated and ACKed; accepted
  ones reach the app as typed values, denied ones never do (the ACK's ``result_param2`` and a
  STATUSTEXT name the bad parameter).
* CAMERA_TRACKING_IMAGE_STATUS, CAMERA_TRACKING_GEO_STATUS and FOLLOW_TARGET stream whatever the
  app set last, at intervals set by MAV_CMD_SET_MESSAGE_INTERVAL. A new IMAGE_STATUS (a new
  frame's target) goes out at once when half its interval has passed since the last one, so the
  stream adds little latency while its average rate stays the requested one. FOLLOW_TARGET goes out under
  its own system id because ArduPilot's Follow mode ignores messages from its own system.
* From the autopilot: ATTITUDE, GLOBAL_POSITION_INT, SYSTEM_TIME (requested with
  SET_MESSAGE_INTERVAL until they arrive at the asked rate), GIMBAL_DEVICE_ATTITUDE_STATUS when
  present, and TIMESYNC to map the autopilot's boot clock onto ours. Samples reach the app with
  the receive time and the autopilot time; interpolation belongs to the telemetry module.

The decisions (command validation, interval rules, status messages, timesync maths, link
silence) are pure functions of their inputs and an explicit ``now_s``; :class:`MavlinkCamera`
only holds state, threads and sockets.
"""

from __future__ import annotations

import hashlib
import logging
import math
import queue
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Callable, Sequence, Union

from companion.mavlink.dialect import Link, LinkStats, MAVLinkMessage, MavlinkLinkError, mavlink2, start_links, stop_links

__all__ = [
    "SigningConfig",
    "SigningKeyError",
    "CameraLinkConfig",
    "CommandOrigin",
    "TrackPointCommand",
    "TrackRectangleCommand",
    "StopTrackingCommand",
    "CameraCommand",
    "TargetState",
    "TrackingMode",
    "TargetStatus",
    "AttitudeTelemetry",
    "PositionTelemetry",
    "GimbalTelemetry",
    "SystemTimeTelemetry",
    "LinkState",
    "LinkStateChange",
    "Telemetry",
    "AutopilotStatus",
    "CommandOutcome",
    "decide_command",
    "interval_from_request",
    "effective_status",
    "image_status_message",
    "geo_status_message",
    "follow_target_message",
    "camera_information_message",
    "TimesyncSample",
    "timesync_sample",
    "estimate_offset",
    "link_state",
    "link_trouble",
    "MavlinkCamera",
]

log = logging.getLogger(__name__)

M = mavlink2  # short alias for the generated constants

CAP_FLAGS = (
    M.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT
    | M.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
    | M.CAMERA_CAP_FLAGS_HAS_TRACKING_GEO_STATUS
)
ID_IMAGE_STATUS = M.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS
ID_GEO_STATUS = M.MAVLINK_MSG_ID_CAMERA_TRACKING_GEO_STATUS
ID_FOLLOW_TARGET = M.MAVLINK_MSG_ID_FOLLOW_TARGET
ID_CAMERA_INFORMATION = M.MAVLINK_MSG_ID_CAMERA_INFORMATION
_COMMAND_IDS = (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT, M.MAVLINK_MSG_ID_SETUP_SIGNING)
_MIN_STREAM_INTERVAL_S = 0.02  # 50 Hz: faster requests are accepted and served at this rate
_STATUSTEXT_LEN = 50


# --------------------------------------------------------------------------- configuration


class SigningKeyError(MavlinkLinkError):
    """A signing key file that holds neither 32 raw bytes nor 64 hex digits."""


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 signing. With it, our messages are signed and unsigned commands are dropped.

    ``accept_unsigned_telemetry`` lets unsigned non-command messages through (an autopilot
    that does not sign its telemetry still feeds us); set it False to require signatures on
    everything.
    """

    key: bytes = field(repr=False)
    accept_unsigned_telemetry: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes) or len(self.key) != 32:
            raise ValueError(f"SigningConfig.key must be 32 bytes, got {len(self.key) if isinstance(self.key, bytes) else type(self.key).__name__}")

    @classmethod
    def from_passphrase(cls, passphrase: str, *, accept_unsigned_telemetry: bool = True) -> "SigningConfig":
        """SHA-256 of the passphrase, as MAVProxy's ``signing setup`` derives it."""
        if not passphrase:
            raise ValueError("SigningConfig.from_passphrase: passphrase must not be empty")
        return cls(hashlib.sha256(passphrase.encode("utf-8")).digest(), accept_unsigned_telemetry)

    @classmethod
    def from_file(cls, path: Path | str, *, accept_unsigned_telemetry: bool = True) -> "SigningConfig":
        """A key file: 32 raw bytes, or 64 hex digits (whitespace ignored)."""
        data = Path(path).read_bytes()
        if len(data) == 32:
            return cls(data, accept_unsigned_telemetry)
        text = data.decode("ascii", errors="replace").strip()
        if len(text) == 64:
            try:
                return cls(bytes.fromhex(text), accept_unsigned_telemetry)
            except ValueError:
                pass
        raise SigningKeyError(f"signing key file {str(path)!r}: expected 32 raw bytes or 64 hex digits, got {len(data)} bytes")


def _check_range(owner: str, name: str, value: float, lo: float, hi: float) -> None:
    if not (isinstance(value, (int, float)) and lo <= value <= hi):
        raise ValueError(f"{owner}.{name} must be in [{lo}, {hi}], got {value!r}")


@dataclass(frozen=True, slots=True)
class CameraLinkConfig:
    """Who the camera is on the MAVLink network and what it streams by default.

    Rates are in Hz, 0 = off until a ground station asks. ``telemetry_timeout_s`` trades quick
    detection of a lost autopilot against false alarms on a lossy radio; raise it for
    long-range links. ``target_stale_s``: a target status older than this is reported IDLE, so
    a stalled vision thread never leaves the vehicle following a frozen position.
    """

    sysid: int = 1
    compid: int = M.MAV_COMP_ID_CAMERA
    mav_type: int = M.MAV_TYPE_CAMERA
    autopilot_compid: int = M.MAV_COMP_ID_AUTOPILOT1
    vendor_name: str = "uav-companion"
    model_name: str = "pn-tracker"
    firmware_version: int = 0
    focal_length_mm: float = 4.0
    sensor_size_h_mm: float = 6.17
    sensor_size_v_mm: float = 4.55
    resolution_h_px: int = 640
    resolution_v_px: int = 480
    heartbeat_hz: float = 1.0
    image_status_hz: float = 5.0
    geo_status_hz: float = 1.0
    follow_target_hz: float = 10.0
    follow_sysid: int = 200
    follow_while_coasting: bool = True
    use_coasting_flag: bool = False  # report COASTING as ACTIVE|COASTING instead of ERROR
    target_stale_s: float = 1.0
    attitude_hz: float = 50.0
    position_hz: float = 10.0
    system_time_hz: float = 1.0
    request_retry_s: float = 1.0
    telemetry_timeout_s: float = 3.0
    timesync_interval_s: float = 1.0
    timesync_window: int = 16
    timesync_max_rtt_s: float = 0.5
    telemetry_queue_size: int = 2000
    signing: SigningConfig | None = None

    def __post_init__(self) -> None:
        o = "CameraLinkConfig"
        for name in ("sysid", "follow_sysid"):
            _check_range(o, name, getattr(self, name), 1, 255)
        for name in ("compid", "autopilot_compid"):
            _check_range(o, name, getattr(self, name), 1, 255)
        _check_range(o, "mav_type", self.mav_type, 0, 255)
        if self.follow_sysid == self.sysid:
            raise ValueError(f"{o}.follow_sysid must differ from sysid ({self.sysid}): ArduPilot's Follow mode ignores its own system")
        if self.compid == self.autopilot_compid:
            raise ValueError(f"{o}.compid must differ from autopilot_compid, both {self.compid}")
        for name in ("vendor_name", "model_name"):
            v = getattr(self, name)
            if not isinstance(v, str) or len(v.encode("utf-8")) > 32:
                raise ValueError(f"{o}.{name} must be a string of at most 32 bytes, got {v!r}")
        _check_range(o, "firmware_version", self.firmware_version, 0, 2**32 - 1)
        for name in ("focal_length_mm", "sensor_size_h_mm", "sensor_size_v_mm"):
            _check_range(o, name, getattr(self, name), 0.0, 1000.0)
        for name in ("resolution_h_px", "resolution_v_px"):
            _check_range(o, name, getattr(self, name), 1, 65535)
        _check_range(o, "heartbeat_hz", self.heartbeat_hz, 0.2, 10.0)
        for name in ("image_status_hz", "geo_status_hz", "follow_target_hz", "attitude_hz", "position_hz", "system_time_hz"):
            _check_range(o, name, getattr(self, name), 0.0, 1000.0)
        for name in ("target_stale_s", "request_retry_s", "telemetry_timeout_s", "timesync_interval_s", "timesync_max_rtt_s"):
            _check_range(o, name, getattr(self, name), 0.01, 3600.0)
        _check_range(o, "timesync_window", self.timesync_window, 1, 1000)
        _check_range(o, "telemetry_queue_size", self.telemetry_queue_size, 1, 1_000_000)

    def default_interval_s(self, msg_id: int) -> float | None:
        """Configured interval of a stream we send; None when off by default."""
        hz = {ID_IMAGE_STATUS: self.image_status_hz, ID_GEO_STATUS: self.geo_status_hz, ID_FOLLOW_TARGET: self.follow_target_hz}[msg_id]
        return max(1.0 / hz, _MIN_STREAM_INTERVAL_S) if hz > 0 else None


STREAMED_IDS = (ID_IMAGE_STATUS, ID_GEO_STATUS, ID_FOLLOW_TARGET)


# --------------------------------------------------------------------------- typed values in


@dataclass(frozen=True, slots=True)
class CommandOrigin:
    """Who sent a command, on which of our links, and when we received it (our clock)."""

    sysid: int
    compid: int
    link_index: int
    rx_s: float


@dataclass(frozen=True, slots=True)
class TrackPointCommand:
    """Track what is at a point; coordinates normalised to the image (0 left/top, 1 right/bottom)."""

    x_norm: float
    y_norm: float
    radius_norm: float
    origin: CommandOrigin


@dataclass(frozen=True, slots=True)
class TrackRectangleCommand:
    """Track what is inside a rectangle, normalised, top-left strictly above-left of bottom-right."""

    top_left_x_norm: float
    top_left_y_norm: float
    bottom_right_x_norm: float
    bottom_right_y_norm: float
    origin: CommandOrigin


@dataclass(frozen=True, slots=True)
class StopTrackingCommand:
    origin: CommandOrigin


CameraCommand = Union[TrackPointCommand, TrackRectangleCommand, StopTrackingCommand]


@dataclass(frozen=True, slots=True)
class AttitudeTelemetry:
    """ATTITUDE. ``rx_s``: our clock at arrival; ``boot_ms``: the autopilot's sample time;
    ``t_local_s``: that sample time on our clock via TIMESYNC, None until it has converged."""

    rx_s: float
    boot_ms: int
    t_local_s: float | None
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_rad_s: tuple[float, float, float]
    sysid: int
    compid: int


@dataclass(frozen=True, slots=True)
class PositionTelemetry:
    """GLOBAL_POSITION_INT in SI units; ``heading_deg`` None when the autopilot reports unknown."""

    rx_s: float
    boot_ms: int
    t_local_s: float | None
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    relative_alt_m: float
    vel_ned_m_s: tuple[float, float, float]
    heading_deg: float | None
    sysid: int
    compid: int


@dataclass(frozen=True, slots=True)
class GimbalTelemetry:
    """GIMBAL_DEVICE_ATTITUDE_STATUS: quaternion (w, x, y, z), rates and flags as sent."""

    rx_s: float
    boot_ms: int
    t_local_s: float | None
    q_wxyz: tuple[float, float, float, float]
    angular_velocity_rad_s: tuple[float, float, float]
    flags: int
    sysid: int
    compid: int


@dataclass(frozen=True, slots=True)
class SystemTimeTelemetry:
    """SYSTEM_TIME: the autopilot's Unix time next to its boot time (a coarser clock mapping)."""

    rx_s: float
    boot_ms: int
    t_local_s: float | None
    unix_s: float
    sysid: int
    compid: int


class LinkState(Enum):
    NEVER_HEARD = "never_heard"
    OK = "ok"
    SILENT = "silent"


@dataclass(frozen=True, slots=True)
class LinkStateChange:
    """The autopilot link went silent or came back (our clock)."""

    t_s: float
    state: LinkState


Telemetry = Union[AttitudeTelemetry, PositionTelemetry, GimbalTelemetry, SystemTimeTelemetry, LinkStateChange]


@dataclass(frozen=True, slots=True)
class AutopilotStatus:
    """What the camera knows about its autopilot. ``offset_s`` = autopilot boot clock − ours."""

    state: LinkState
    last_heard_s: float | None
    link_index: int | None
    offset_s: float | None
    rtt_s: float | None
    n_timesync_samples: int


# --------------------------------------------------------------------------- typed values out


class TargetState(Enum):
    """Our tracker's view of the designated target."""

    ACTIVE = "active"
    COASTING = "coasting"  # predicted, not seen in the last frames
    IDLE = "idle"


class TrackingMode(Enum):
    POINT = "point"
    RECTANGLE = "rectangle"


def _opt_finite(owner: str, name: str, v: float | None, lo: float = -math.inf, hi: float = math.inf) -> None:
    if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{owner}.{name} must be None or finite in [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True, slots=True)
class TargetStatus:
    """The designated target as the app last saw it; the camera streams whatever was set last.

    ``t_s`` is when the app computed it, on the camera's clock (staleness is judged from it).
    Image coordinates are normalised to [0, 1]; ``rect_norm`` is (top-left x, y, bottom-right
    x, y). Geodetic fields are optional: GEO_STATUS and FOLLOW_TARGET need lat/lon.
    """

    state: TargetState
    t_s: float
    mode: TrackingMode = TrackingMode.RECTANGLE
    rect_norm: tuple[float, float, float, float] | None = None
    point_norm: tuple[float, float] | None = None
    radius_norm: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_amsl_m: float | None = None
    vel_ned_m_s: tuple[float, float, float] | None = None
    h_acc_m: float | None = None
    v_acc_m: float | None = None
    vel_acc_m_s: float | None = None
    dist_m: float | None = None
    hdg_rad: float | None = None
    hdg_acc_rad: float | None = None

    def __post_init__(self) -> None:
        o = "TargetStatus"
        if not isinstance(self.state, TargetState):
            raise ValueError(f"{o}.state must be a TargetState, got {self.state!r}")
        if not isinstance(self.mode, TrackingMode):
            raise ValueError(f"{o}.mode must be a TrackingMode, got {self.mode!r}")
        _opt_finite(o, "t_s", self.t_s)
        if self.rect_norm is not None:
            if len(self.rect_norm) != 4:
                raise ValueError(f"{o}.rect_norm must have 4 values, got {len(self.rect_norm)}")
            for i, v in enumerate(self.rect_norm):
                _opt_finite(o, f"rect_norm[{i}]", v, 0.0, 1.0)
            x0, y0, x1, y1 = self.rect_norm
            if not (x0 <= x1 and y0 <= y1):
                raise ValueError(f"{o}.rect_norm: top-left must not be right of or below bottom-right, got {self.rect_norm}")
        if self.point_norm is not None:
            if len(self.point_norm) != 2:
                raise ValueError(f"{o}.point_norm must have 2 values, got {len(self.point_norm)}")
            for i, v in enumerate(self.point_norm):
                _opt_finite(o, f"point_norm[{i}]", v, 0.0, 1.0)
        _opt_finite(o, "radius_norm", self.radius_norm, 0.0, 1.0)
        _opt_finite(o, "lat_deg", self.lat_deg, -90.0, 90.0)
        _opt_finite(o, "lon_deg", self.lon_deg, -180.0, 180.0)
        if (self.lat_deg is None) != (self.lon_deg is None):
            raise ValueError(f"{o}: lat_deg and lon_deg come together, got {self.lat_deg!r}, {self.lon_deg!r}")
        _opt_finite(o, "alt_amsl_m", self.alt_amsl_m, -1000.0, 100_000.0)
        if self.vel_ned_m_s is not None:
            if len(self.vel_ned_m_s) != 3:
                raise ValueError(f"{o}.vel_ned_m_s must have 3 values, got {len(self.vel_ned_m_s)}")
            for i, v in enumerate(self.vel_ned_m_s):
                _opt_finite(o, f"vel_ned_m_s[{i}]", v)
        for name in ("h_acc_m", "v_acc_m", "vel_acc_m_s", "dist_m", "hdg_acc_rad"):
            _opt_finite(o, name, getattr(self, name), 0.0)
        _opt_finite(o, "hdg_rad", self.hdg_rad, -2 * math.pi, 2 * math.pi)

    @property
    def has_geo(self) -> bool:
        return self.lat_deg is not None


# --------------------------------------------------------------------------- pure: commands


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """What to do about one command: the ACK result and any effect.

    ``bad_param`` is the 1-based index of the offending parameter (sent as ``result_param2``).
    ``set_interval`` is ``(msg_id, interval_s or None for off)``. ``emit`` is a message id to
    send once. ``for_us`` False means the command names another camera: stay silent when it was
    broadcast.
    """

    result: int
    bad_param: int = 0
    reason: str = ""
    command: CameraCommand | None = None
    set_interval: tuple[int, float | None] | None = None
    emit: int | None = None
    for_us: bool = True


def _deny(cmd: str, index: int, name: str, value: float, why: str) -> CommandOutcome:
    return CommandOutcome(M.MAV_RESULT_DENIED, index, f"{cmd} param{index} {name}={value:.3g} {why}")


def _camera_id_ok(value: float, compid: int) -> bool:
    """Target camera id: 0 (all cameras) or NaN (unset) or our component id."""
    return math.isnan(value) or value == 0 or value == compid


def interval_from_request(interval_us: float, default_s: float | None) -> float | None:
    """SET_MESSAGE_INTERVAL semantics: -1 off (None), 0 the default, > 0 µs (floored at 50 Hz).

    Raises ValueError for anything else (NaN, other negatives).
    """
    if not math.isfinite(interval_us) or (interval_us < 0 and interval_us != -1):
        raise ValueError(f"interval must be -1, 0 or > 0 µs, got {interval_us!r}")
    if interval_us == -1:
        return None
    if interval_us == 0:
        return default_s
    return max(interval_us / 1e6, _MIN_STREAM_INTERVAL_S)


def _message_id(value: float) -> int | None:
    if math.isfinite(value) and value == int(value) and 0 <= value < 2**24:
        return int(value)
    return None


def decide_command(cfg: CameraLinkConfig, command_id: int, params: Sequence[float], origin: CommandOrigin) -> CommandOutcome:
    """Validate a command addressed to us (or broadcast) and say what to do. Pure."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    if command_id == M.MAV_CMD_CAMERA_TRACK_POINT:
        if not _camera_id_ok(p[3], cfg.compid):
            return CommandOutcome(M.MAV_RESULT_DENIED, 4, f"TRACK_POINT param4 camera id={p[3]:g} not ours", for_us=False)
        for i, name in ((1, "x"), (2, "y"), (3, "radius")):
            v = p[i - 1]
            if not 0.0 <= v <= 1.0:  # also False for NaN
                return _deny("TRACK_POINT", i, name, v, "not 0..1")
        return CommandOutcome(M.MAV_RESULT_ACCEPTED, command=TrackPointCommand(p[0], p[1], p[2], origin))
    if command_id == M.MAV_CMD_CAMERA_TRACK_RECTANGLE:
        if not _camera_id_ok(p[4], cfg.compid):
            return CommandOutcome(M.MAV_RESULT_DENIED, 5, f"TRACK_RECT param5 camera id={p[4]:g} not ours", for_us=False)
        for i, name in ((1, "top_left_x"), (2, "top_left_y"), (3, "bottom_right_x"), (4, "bottom_right_y")):
            v = p[i - 1]
            if not 0.0 <= v <= 1.0:
                return _deny("TRACK_RECT", i, name, v, "not 0..1")
        if not p[0] < p[2]:
            return _deny("TRACK_RECT", 3, "bottom_right_x", p[2], "<= param1")
        if not p[1] < p[3]:
            return _deny("TRACK_RECT", 4, "bottom_right_y", p[3], "<= param2")
        return CommandOutcome(M.MAV_RESULT_ACCEPTED, command=TrackRectangleCommand(p[0], p[1], p[2], p[3], origin))
    if command_id == M.MAV_CMD_CAMERA_STOP_TRACKING:
        if not _camera_id_ok(p[0], cfg.compid):
            return CommandOutcome(M.MAV_RESULT_DENIED, 1, f"STOP_TRACKING param1 camera id={p[0]:g} not ours", for_us=False)
        return CommandOutcome(M.MAV_RESULT_ACCEPTED, command=StopTrackingCommand(origin))
    if command_id == M.MAV_CMD_SET_MESSAGE_INTERVAL:
        msg_id = _message_id(p[0])
        if msg_id is None:
            return _deny("SET_INTERVAL", 1, "id", p[0], "not a msg id")
        if msg_id not in STREAMED_IDS:
            return CommandOutcome(M.MAV_RESULT_DENIED, 1, f"SET_INTERVAL param1 id {msg_id} not streamed", for_us=False)
        try:
            interval = interval_from_request(p[1], cfg.default_interval_s(msg_id))
        except ValueError:
            return _deny("SET_INTERVAL", 2, "interval", p[1], "not -1/0/>0")
        return CommandOutcome(M.MAV_RESULT_ACCEPTED, set_interval=(msg_id, interval))
    if command_id == M.MAV_CMD_REQUEST_MESSAGE:
        msg_id = _message_id(p[0])
        if msg_id is None:
            return _deny("REQUEST_MESSAGE", 1, "id", p[0], "not a msg id")
        if msg_id not in (ID_CAMERA_INFORMATION, ID_IMAGE_STATUS, ID_GEO_STATUS, M.MAVLINK_MSG_ID_HEARTBEAT):
            return CommandOutcome(M.MAV_RESULT_DENIED, 1, f"REQUEST_MESSAGE param1 id {msg_id} not provided", for_us=False)
        return CommandOutcome(M.MAV_RESULT_ACCEPTED, emit=msg_id)
    if command_id == M.MAV_CMD_REQUEST_CAMERA_INFORMATION:
        return CommandOutcome(M.MAV_RESULT_ACCEPTED, emit=ID_CAMERA_INFORMATION if p[0] == 1 else None)
    return CommandOutcome(M.MAV_RESULT_UNSUPPORTED, reason=f"command {command_id} unsupported", for_us=False)


# --------------------------------------------------------------------------- pure: status out


def effective_status(status: TargetStatus | None, now_s: float, stale_after_s: float) -> TargetStatus | None:
    """The status worth reporting now: None when idle, never set, or older than ``stale_after_s``."""
    if status is None or status.state is TargetState.IDLE or now_s - status.t_s > stale_after_s:
        return None
    return status


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


def _tracking_status_flags(status: TargetStatus | None, use_coasting_flag: bool) -> int:
    if status is None:
        return M.CAMERA_TRACKING_STATUS_FLAGS_IDLE
    if status.state is TargetState.ACTIVE:
        return M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    if use_coasting_flag:
        return M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE | M.CAMERA_TRACKING_STATUS_FLAGS_COASTING
    return M.CAMERA_TRACKING_STATUS_FLAGS_ERROR


def image_status_message(cfg: CameraLinkConfig, status: TargetStatus | None, now_s: float) -> MAVLinkMessage:
    """CAMERA_TRACKING_IMAGE_STATUS for the status set last (IDLE when none or stale)."""
    s = effective_status(status, now_s, cfg.target_stale_s)
    flags = _tracking_status_flags(s, cfg.use_coasting_flag)
    nan = math.nan
    if s is None:
        return M.MAVLink_camera_tracking_image_status_message(flags, M.CAMERA_TRACKING_MODE_NONE, 0, nan, nan, nan, nan, nan, nan, nan, 0)
    px, py = s.point_norm if s.point_norm is not None else (nan, nan)
    rx0, ry0, rx1, ry1 = s.rect_norm if s.rect_norm is not None else (nan, nan, nan, nan)
    if s.mode is TrackingMode.POINT:
        mode = M.CAMERA_TRACKING_MODE_POINT
        if s.point_norm is None and s.rect_norm is not None:  # a tracker always has a box: offer its centre
            px, py = (rx0 + rx1) / 2, (ry0 + ry1) / 2
    else:
        mode = M.CAMERA_TRACKING_MODE_RECTANGLE
    return M.MAVLink_camera_tracking_image_status_message(
        flags, mode, M.CAMERA_TRACKING_TARGET_DATA_IN_STATUS, px, py, _nan(s.radius_norm), rx0, ry0, rx1, ry1, 0
    )


def geo_status_message(cfg: CameraLinkConfig, status: TargetStatus | None, now_s: float) -> MAVLinkMessage | None:
    """CAMERA_TRACKING_GEO_STATUS; None when the target has no geodetic position."""
    s = effective_status(status, now_s, cfg.target_stale_s)
    if s is None or not s.has_geo:
        return None
    vn, ve, vd = s.vel_ned_m_s if s.vel_ned_m_s is not None else (math.nan, math.nan, math.nan)
    return M.MAVLink_camera_tracking_geo_status_message(
        _tracking_status_flags(s, cfg.use_coasting_flag),
        int(round(s.lat_deg * 1e7)),
        int(round(s.lon_deg * 1e7)),
        _nan(s.alt_amsl_m),
        _nan(s.h_acc_m),
        _nan(s.v_acc_m),
        vn,
        ve,
        vd,
        _nan(s.vel_acc_m_s),
        _nan(s.dist_m),
        _nan(s.hdg_rad),
        _nan(s.hdg_acc_rad),
        0,
    )


FOLLOW_POS, FOLLOW_VEL = 1 << 0, 1 << 1


def follow_target_message(cfg: CameraLinkConfig, status: TargetStatus | None, now_s: float, boot_ms: int) -> MAVLinkMessage | None:
    """FOLLOW_TARGET for ArduPilot's Follow mode; None unless there is a position to follow.

    ArduPilot needs the POS bit and reads ``alt`` as AMSL; without an altitude we send none
    rather than invent one.
    """
    s = effective_status(status, now_s, cfg.target_stale_s)
    if s is None or not s.has_geo or s.alt_amsl_m is None:
        return None
    if s.state is TargetState.COASTING and not cfg.follow_while_coasting:
        return None
    caps = FOLLOW_POS
    vel = [0.0, 0.0, 0.0]
    if s.vel_ned_m_s is not None:
        caps |= FOLLOW_VEL
        vel = [float(v) for v in s.vel_ned_m_s]
    cov = [float(s.h_acc_m or 0.0), float(s.v_acc_m or 0.0), 0.0]
    return M.MAVLink_follow_target_message(
        max(0, boot_ms), caps, int(round(s.lat_deg * 1e7)), int(round(s.lon_deg * 1e7)), float(s.alt_amsl_m),
        vel, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], cov, 0,
    )


def camera_information_message(cfg: CameraLinkConfig, boot_ms: int) -> MAVLinkMessage:
    def name(s: str) -> bytes:
        return s.encode("utf-8")[:32].ljust(32, b"\0")

    return M.MAVLink_camera_information_message(
        max(0, boot_ms) & 0xFFFFFFFF, name(cfg.vendor_name), name(cfg.model_name), cfg.firmware_version,
        cfg.focal_length_mm, cfg.sensor_size_h_mm, cfg.sensor_size_v_mm, cfg.resolution_h_px, cfg.resolution_v_px,
        0, CAP_FLAGS, 0, b"", 0, 0,
    )


# --------------------------------------------------------------------------- pure: time


@dataclass(frozen=True, slots=True)
class TimesyncSample:
    offset_ns: int  # remote clock − local clock
    rtt_ns: int


def timesync_sample(ts1_ns: int, tc1_ns: int, now_ns: int) -> TimesyncSample:
    """One exchange: our send time ``ts1``, their time ``tc1``, our receive time ``now``.

    Assumes the reply was stamped halfway through the round trip, which is what TIMESYNC can
    know; the error is at most half the asymmetry of the path.
    """
    rtt = now_ns - ts1_ns
    return TimesyncSample(offset_ns=tc1_ns - (ts1_ns + rtt // 2), rtt_ns=rtt)


def estimate_offset(samples: Sequence[TimesyncSample]) -> TimesyncSample | None:
    """Median offset of the quicker half of the exchanges (slow ones carry queueing delay)."""
    if not samples:
        return None
    best = sorted(samples, key=lambda s: s.rtt_ns)[: max(1, (len(samples) + 1) // 2)]
    return TimesyncSample(int(statistics.median(s.offset_ns for s in best)), int(statistics.median(s.rtt_ns for s in best)))


def link_state(last_heard_s: float | None, now_s: float, timeout_s: float) -> LinkState:
    if last_heard_s is None:
        return LinkState.NEVER_HEARD
    return LinkState.OK if now_s - last_heard_s <= timeout_s else LinkState.SILENT


def link_trouble(links: Sequence[LinkStats], state: LinkState, autopilot: tuple[int, int]) -> str:
    """Why the autopilot (``(sysid, compid)``) is not heard, from the links' counters; "" while it is.

    What an integrator checks first: the connection itself (refused, closed), no peer at all,
    bytes that are not MAVLink (a wrong baud rate, another protocol) or MAVLink from others
    only (a GCS, or an autopilot with another system id than ours).
    """
    if state is LinkState.OK:
        return ""
    why = []
    for s in links:
        if s.error is not None:
            why.append(f"{s.url}: {s.error}")
        elif s.peers == 0:
            why.append(f"{s.url}: no peer yet")
        elif s.messages_in == 0 and s.bad_bytes > 0:
            why.append(f"{s.url}: {s.bad_bytes} bytes that are not MAVLink, no message")
        elif s.messages_in == 0 and state is LinkState.NEVER_HEARD:
            why.append(f"{s.url}: nothing received")
        elif state is LinkState.NEVER_HEARD:
            n = s.messages_in
            why.append(f"{s.url}: {n} message{'' if n == 1 else 's'}, none from the autopilot (system {autopilot[0]}, component {autopilot[1]})")
    return "; ".join(why)


class _Schedule:
    """Next-due times per stream; fixed-rate without drift, catching up by skipping, not bursting."""

    def __init__(self) -> None:
        self._next: dict[object, float] = {}
        self._last_fresh: dict[object, float] = {}  # when new data last went out

    def reset(self, key: object) -> None:
        self._next.pop(key, None)

    def due(self, key: object, interval_s: float | None, now_s: float, fresh: bool = False) -> bool:
        """Whether ``key`` is due now, on a fixed-rate schedule; ``fresh`` (new data) goes early
        when a full interval has passed since new data last went, and restarts the schedule from
        now. So new data waits for no slot; new data goes out at most at the requested rate; with
        new data at least as fast as the stream the rate is the requested one, and it is never
        above twice that (a repeat of old data just before new data)."""
        if interval_s is None:
            self._next.pop(key, None)
            return False
        nxt = self._next.get(key)
        if fresh and nxt is not None and now_s < nxt and now_s - self._last_fresh.get(key, -math.inf) >= interval_s:
            self._last_fresh[key] = now_s
            self._next[key] = now_s + interval_s
            return True
        if nxt is not None and now_s < nxt:
            return False
        if fresh:
            self._last_fresh[key] = now_s
        self._next[key] = now_s + interval_s if nxt is None or now_s - nxt > interval_s else nxt + interval_s
        return True


# --------------------------------------------------------------------------- the shell


class MavlinkCamera:
    """The camera component on one or more endpoints.

    Accepted commands go to ``on_command`` if given, else to the :attr:`commands` queue;
    telemetry to ``on_telemetry`` if given, else to the bounded :attr:`telemetry` queue (the
    oldest sample is dropped when the app falls behind). Callbacks run on link threads: keep
    them short. Replies go to the link a command came from; status streams to every link.
    ``tap`` is handed to every :class:`Link` (raw frames in and out, for the flight recorder).
    """

    def __init__(
        self,
        config: CameraLinkConfig,
        endpoints: Sequence[str],
        *,
        on_command: Callable[[CameraCommand], None] | None = None,
        on_telemetry: Callable[[Telemetry], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        tap: Callable[[str, int, bytes, float, object], None] | None = None,
    ) -> None:
        if not endpoints:
            raise ValueError("MavlinkCamera: need at least one endpoint")
        self.config = config
        self._clock = clock
        self._on_command = on_command
        self._on_telemetry = on_telemetry
        self.commands: "queue.Queue[CameraCommand]" = queue.Queue()
        self.telemetry: "queue.Queue[Telemetry]" = queue.Queue(maxsize=config.telemetry_queue_size)
        sig = config.signing
        self._links = [
            Link(
                url,
                index=i,
                src_system=config.sysid,
                src_component=config.compid,
                on_message=self._on_message,
                clock=clock,
                wall_clock=wall_clock,
                signing_key=sig.key if sig is not None else None,
                accept_unsigned=(lambda msg_id, s=sig: s.accept_unsigned_telemetry and msg_id not in _COMMAND_IDS) if sig is not None else None,
                tap=tap,
            )
            for i, url in enumerate(endpoints)
        ]
        self._lock = threading.Lock()
        self._target: TargetStatus | None = None
        self._target_fresh = False  # set_target since the last IMAGE_STATUS
        self._wake = threading.Event()
        self._intervals: dict[int, float | None] = {i: config.default_interval_s(i) for i in STREAMED_IDS}
        self._schedule = _Schedule()
        self._t0_s = clock()
        self._ap_last_heard_s: float | None = None
        self._ap_link: int | None = None
        self._ap_state = LinkState.NEVER_HEARD
        self._wanted = {M.MAVLINK_MSG_ID_ATTITUDE: config.attitude_hz, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: config.position_hz, M.MAVLINK_MSG_ID_SYSTEM_TIME: config.system_time_hz}
        self._arrivals: dict[int, deque[float]] = {k: deque(maxlen=10) for k in self._wanted}
        self._requested_s: dict[int, float] = {}
        self._ts_pending: deque[int] = deque(maxlen=64)
        self._ts_samples: deque[TimesyncSample] = deque(maxlen=config.timesync_window)
        self._ts_estimate: TimesyncSample | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.tick_errors = 0

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "MavlinkCamera":
        """Open every endpoint (raises EndpointError, closing what was opened) and start."""
        if self._thread is not None:
            return self
        start_links(self._links)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mavlink-camera", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        stop_links(self._links)

    def __enter__(self) -> "MavlinkCamera":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ app side

    def set_target(self, status: TargetStatus | None) -> None:
        """The target to report from now on (None = idle). Thread-safe."""
        with self._lock:
            self._target = status
            self._target_fresh = True
        self._wake.set()  # the tick thread sends it now rather than at its next poll

    def link_stats(self) -> tuple[LinkStats, ...]:
        return tuple(link.stats() for link in self._links)

    def local_addresses(self) -> tuple[tuple[str, int] | None, ...]:
        return tuple(link.local_address for link in self._links)

    def message_intervals(self) -> dict[int, float | None]:
        with self._lock:
            return dict(self._intervals)

    def autopilot(self) -> AutopilotStatus:
        with self._lock:
            est = self._ts_estimate
            return AutopilotStatus(
                state=link_state(self._ap_last_heard_s, self._clock(), self.config.telemetry_timeout_s),
                last_heard_s=self._ap_last_heard_s,
                link_index=self._ap_link,
                offset_s=est.offset_ns / 1e9 if est is not None else None,
                rtt_s=est.rtt_ns / 1e9 if est is not None else None,
                n_timesync_samples=len(self._ts_samples),
            )

    def autopilot_trouble(self) -> str:
        """Why the autopilot is not heard now, in a line ("" while it is): see :func:`link_trouble`."""
        cfg = self.config
        return link_trouble(self.link_stats(), self.autopilot().state, (cfg.sysid, cfg.autopilot_compid))

    def boot_ms(self, now_s: float | None = None) -> int:
        """Our own 'time since boot' for outgoing time_boot_ms/timestamp fields."""
        return int(((self._clock() if now_s is None else now_s) - self._t0_s) * 1000)

    # ------------------------------------------------------------------ receive side

    def _deliver_command(self, cmd: CameraCommand) -> None:
        if self._on_command is not None:
            self._on_command(cmd)
        else:
            self.commands.put(cmd)

    def _deliver_telemetry(self, sample: Telemetry) -> None:
        if self._on_telemetry is not None:
            self._on_telemetry(sample)
            return
        while True:
            try:
                self.telemetry.put_nowait(sample)
                return
            except queue.Full:
                try:
                    self.telemetry.get_nowait()
                except queue.Empty:
                    pass

    def _local_time(self, boot_ms: int) -> float | None:
        est = self._ts_estimate
        return boot_ms / 1000.0 - est.offset_ns / 1e9 if est is not None else None

    def _on_message(self, link: Link, msg: MAVLinkMessage, rx_s: float) -> None:
        cfg = self.config
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (cfg.sysid, cfg.compid) or src == (cfg.follow_sysid, cfg.compid):
            return  # our own frames echoed back by a router
        mtype = msg.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._handle_command(link, msg, rx_s)
            return
        if mtype == "TIMESYNC":
            self._handle_timesync(link, msg, rx_s, src)
            return
        from_autopilot = src == (cfg.sysid, cfg.autopilot_compid)
        if from_autopilot:
            with self._lock:
                self._ap_last_heard_s = rx_s
                self._ap_link = link.index
                arrivals = self._arrivals.get(msg.get_msgId())
                if arrivals is not None:
                    arrivals.append(rx_s)
        if mtype == "GIMBAL_DEVICE_ATTITUDE_STATUS" and src[0] == cfg.sysid:
            q = tuple(float(v) for v in msg.q)
            self._deliver_telemetry(GimbalTelemetry(
                rx_s, int(msg.time_boot_ms), self._local_time(msg.time_boot_ms), q,  # type: ignore[arg-type]
                (float(msg.angular_velocity_x), float(msg.angular_velocity_y), float(msg.angular_velocity_z)),
                int(msg.flags), *src,
            ))
        if not from_autopilot:
            return
        if mtype == "ATTITUDE":
            self._deliver_telemetry(AttitudeTelemetry(
                rx_s, int(msg.time_boot_ms), self._local_time(msg.time_boot_ms),
                float(msg.roll), float(msg.pitch), float(msg.yaw),
                (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)), *src,
            ))
        elif mtype == "GLOBAL_POSITION_INT":
            self._deliver_telemetry(PositionTelemetry(
                rx_s, int(msg.time_boot_ms), self._local_time(msg.time_boot_ms),
                msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0, msg.relative_alt / 1000.0,
                (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0),
                msg.hdg / 100.0 if msg.hdg != 65535 else None, *src,
            ))
        elif mtype == "SYSTEM_TIME":
            self._deliver_telemetry(SystemTimeTelemetry(
                rx_s, int(msg.time_boot_ms), self._local_time(msg.time_boot_ms), msg.time_unix_usec / 1e6, *src,
            ))

    def _handle_timesync(self, link: Link, msg: MAVLinkMessage, rx_s: float, src: tuple[int, int]) -> None:
        now_ns = int(rx_s * 1e9)
        if msg.tc1 == 0:  # a request: answer with our time, mirroring theirs
            link.send(M.MAVLink_timesync_message(now_ns, msg.ts1))
            return
        cfg = self.config
        if src != (cfg.sysid, cfg.autopilot_compid):
            return
        with self._lock:
            if msg.ts1 not in self._ts_pending:
                return  # a reply to someone else's request, forwarded by a router
            self._ts_pending.remove(msg.ts1)
            sample = timesync_sample(msg.ts1, msg.tc1, now_ns)
            if 0 <= sample.rtt_ns <= cfg.timesync_max_rtt_s * 1e9:
                self._ts_samples.append(sample)
                self._ts_estimate = estimate_offset(self._ts_samples)

    def _handle_command(self, link: Link, msg: MAVLinkMessage, rx_s: float) -> None:
        cfg = self.config
        ts, tc = msg.target_system, msg.target_component
        if ts not in (0, cfg.sysid) or tc not in (0, cfg.compid):
            return  # addressed to someone else
        broadcast = ts == 0 or tc == 0
        if msg.get_type() == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        origin = CommandOrigin(msg.get_srcSystem(), msg.get_srcComponent(), link.index, rx_s)
        out = decide_command(cfg, msg.command, params, origin)
        if broadcast and not out.for_us:
            return
        if out.set_interval is not None:
            msg_id, interval = out.set_interval
            with self._lock:
                self._intervals[msg_id] = interval
                self._schedule.reset(msg_id)
        link.send(M.MAVLink_command_ack_message(msg.command, out.result, 0, out.bad_param, origin.sysid, origin.compid))
        if out.result == M.MAV_RESULT_DENIED and out.reason:
            link.send(M.MAVLink_statustext_message(M.MAV_SEVERITY_WARNING, out.reason.encode("ascii", "replace")[:_STATUSTEXT_LEN]))
        if out.emit is not None:
            reply = self._one_shot(out.emit, rx_s)
            if reply is not None:
                link.send(reply)
        if out.command is not None:
            self._deliver_command(out.command)

    def _one_shot(self, msg_id: int, now_s: float) -> MAVLinkMessage | None:
        with self._lock:
            target = self._target
        if msg_id == ID_CAMERA_INFORMATION:
            return camera_information_message(self.config, self.boot_ms(now_s))
        if msg_id == ID_IMAGE_STATUS:
            return image_status_message(self.config, target, now_s)
        if msg_id == ID_GEO_STATUS:
            return geo_status_message(self.config, target, now_s)
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat()
        return None

    # ------------------------------------------------------------------ periodic side

    def _heartbeat(self) -> MAVLinkMessage:
        return M.MAVLink_heartbeat_message(self.config.mav_type, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)

    def _broadcast(self, msg: MAVLinkMessage, **kw: int) -> None:
        for link in self._links:
            link.send(msg, **kw)

    def _tick(self, now_s: float) -> None:
        cfg = self.config
        if self._schedule.due("heartbeat", 1.0 / cfg.heartbeat_hz, now_s):
            self._broadcast(self._heartbeat())
        with self._lock:
            target, fresh = self._target, self._target_fresh
            intervals = dict(self._intervals)
        if self._schedule.due(ID_IMAGE_STATUS, intervals[ID_IMAGE_STATUS], now_s, fresh=fresh):
            with self._lock:
                self._target_fresh = self._target is not target  # a newer one came meanwhile
            self._broadcast(image_status_message(cfg, target, now_s))
        if self._schedule.due(ID_GEO_STATUS, intervals[ID_GEO_STATUS], now_s):
            m = geo_status_message(cfg, target, now_s)
            if m is not None:
                self._broadcast(m)
        if self._schedule.due(ID_FOLLOW_TARGET, intervals[ID_FOLLOW_TARGET], now_s):
            m = follow_target_message(cfg, target, now_s, self.boot_ms(now_s))
            if m is not None:
                self._broadcast(m, src_system=cfg.follow_sysid)
        self._tick_autopilot(now_s)

    def _tick_autopilot(self, now_s: float) -> None:
        cfg = self.config
        with self._lock:
            state = link_state(self._ap_last_heard_s, now_s, cfg.telemetry_timeout_s)
            changed = state is not self._ap_state
            self._ap_state = state
            if changed and state is LinkState.SILENT:
                # The autopilot may come back rebooted: forget its clock and our stream requests.
                self._ts_samples.clear()
                self._ts_estimate = None
                self._ts_pending.clear()
                self._requested_s.clear()
                for a in self._arrivals.values():
                    a.clear()
            link_index = self._ap_link
        if changed and state is not LinkState.NEVER_HEARD:
            log.info("autopilot link %s", state.value)
            self._deliver_telemetry(LinkStateChange(now_s, state))
        if state is not LinkState.OK or link_index is None:
            return
        link = self._links[link_index]
        for msg_id, hz in self._wanted.items():
            if hz > 0 and self._stream_needs_request(msg_id, hz, now_s):
                self._requested_s[msg_id] = now_s
                link.send(M.MAVLink_command_long_message(
                    cfg.sysid, cfg.autopilot_compid, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(msg_id), 1e6 / hz, 0, 0, 0, 0, 0
                ))
        n = len(self._ts_samples)
        interval = cfg.timesync_interval_s if n >= min(8, cfg.timesync_window) else min(0.1, cfg.timesync_interval_s)
        if self._schedule.due("timesync", interval, now_s):
            ts1 = int(now_s * 1e9)
            with self._lock:
                self._ts_pending.append(ts1)
            link.send(M.MAVLink_timesync_message(0, ts1))

    def _stream_needs_request(self, msg_id: int, hz: float, now_s: float) -> bool:
        """Ask (again) until the stream arrives at no less than half the rate we asked for."""
        cfg = self.config
        if now_s - self._requested_s.get(msg_id, -math.inf) < cfg.request_retry_s:
            return False
        with self._lock:
            arrivals = list(self._arrivals[msg_id])
        if not arrivals or now_s - arrivals[-1] > max(3.0 / hz, 2 * cfg.request_retry_s):
            return True
        if len(arrivals) < _arrivals_needed(hz):
            return False  # still measuring
        span = arrivals[-1] - arrivals[0]
        return span > 0 and (len(arrivals) - 1) / span < 0.5 * hz

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.005)
            self._wake.clear()
            if self._stop.is_set():
                break
            try:
                self._tick(self._clock())
            except Exception:  # the heartbeat must outlive a bug in one stream
                self.tick_errors += 1
                log.exception("camera tick failed")


def _arrivals_needed(hz: float) -> int:
    """How many arrivals measure a rate: up to 10, fewer for slow streams (SYSTEM_TIME at 1 Hz)."""
    return 10 if hz >= 5 else 3
