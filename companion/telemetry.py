"""Autopilot telemetry on our clock: a bounded buffer, interpolation at frame times, the prior.

Samples come from :class:`companion.mavlink.MavlinkCamera` as typed values whose ``t_local_s``
is the autopilot's sample time mapped onto our monotonic clock with TIMESYNC. Arrival times
are never used for alignment: they carry the link's queueing jitter. Samples without a clock
mapping yet, with NaN/inf anywhere or with values outside their physical range are rejected and
counted by reason (``"attitude.non_finite"``, ``"position.no_fix"``, ...); nothing invalid gets
past :meth:`TelemetryBuffer.add`.

At a frame's capture time the attitude is interpolated by quaternion slerp (Euler angles do not
interpolate across the ±180 deg yaw seam or near gimbal lock), the position and the autopilot's
boot clock linearly, the gimbal (when one reports) by slerp. A query is refused with a
:class:`Why` when the newest attitude is older than the timeout, when the time lies outside
what the buffer holds (beyond a short extrapolation), or across a gap in the stream; position
problems only degrade the prior to rotation-only. The buffer is thread-safe: link threads add,
the app's loop queries.
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass
from enum import Enum
from typing import Callable

import numpy as np

from companion.camera import CameraConfig, CameraView, GimbalAttitude, camera_rotation, rotation_from_quaternion
from companion.mavlink import AttitudeTelemetry, GimbalTelemetry, LinkState, LinkStateChange, PositionTelemetry, Telemetry
from tracking.geometry import (
    CameraPose,
    euler_from_rotation,
    image_to_plane_homography,
    ned_from_geodetic,
    plane_homography_between,
    rotation_homography,
)
from tracking.motion import HomographyPrior
from tracking.prior import TelemetryPose, homography_prior

__all__ = [
    "TelemetryBufferConfig",
    "Why",
    "VehicleState",
    "StateAt",
    "PriorStatus",
    "TelemetryStats",
    "TelemetryBuffer",
    "quaternion_from_euler",
    "slerp",
    "prior_between",
]


@dataclass(frozen=True, slots=True)
class TelemetryBufferConfig:
    """How much telemetry to keep and when to stop trusting it.

    ``timeout_s``: the newest attitude older than this (on our clock) means no prior at all;
    small catches a dead link quickly, large rides out radio drop-outs with an outdated pose.
    ``max_gap_s``: two samples farther apart than this are not interpolated between (a burst of
    loss in the stream). ``max_extrapolation_s``: how far past the newest sample a frame may be
    (its telemetry is still on the wire); position, at a lower rate, may be extrapolated by
    ``position_max_extrapolation_s``. ``position_timeout_s``/``gimbal_timeout_s``: older
    position degrades the prior to rotation-only; a gimbal seen once and then silent stops the
    prior (its pointing is unknown). ``prior_confident`` lets the prior veto and stand in for
    vision (see tracking.motion); turn it off when telemetry timing is doubtful.
    """

    capacity: int = 512
    timeout_s: float = 0.5
    max_gap_s: float = 0.25
    max_extrapolation_s: float = 0.05
    position_timeout_s: float = 1.0
    position_max_gap_s: float = 0.5
    position_max_extrapolation_s: float = 0.25
    gimbal_timeout_s: float = 1.0
    min_relative_alt_m: float = 1.0
    max_relative_alt_m: float = 10_000.0
    max_speed_m_s: float = 150.0
    max_rate_rad_s: float = 20.0
    prior_confident: bool = True

    def __post_init__(self) -> None:
        o = "TelemetryBufferConfig"
        if not (isinstance(self.capacity, int) and 8 <= self.capacity <= 1_000_000):
            raise ValueError(f"{o}.capacity must be an int in [8, 1000000], got {self.capacity!r}")
        for name, lo, hi in (("timeout_s", 0.01, 3600.0), ("max_gap_s", 0.001, 60.0), ("max_extrapolation_s", 0.0, 1.0),
                             ("position_timeout_s", 0.01, 3600.0), ("position_max_gap_s", 0.001, 60.0), ("position_max_extrapolation_s", 0.0, 5.0), ("gimbal_timeout_s", 0.01, 3600.0),
                             ("min_relative_alt_m", 0.01, 1000.0), ("max_relative_alt_m", 1.0, 100_000.0),
                             ("max_speed_m_s", 1.0, 10_000.0), ("max_rate_rad_s", 0.1, 1000.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{o}.{name} must be in [{lo}, {hi}], got {v!r}")
        if self.min_relative_alt_m >= self.max_relative_alt_m:
            raise ValueError(f"{o}: min_relative_alt_m ({self.min_relative_alt_m}) must be below max_relative_alt_m ({self.max_relative_alt_m})")


class Why(str, Enum):
    """Why a query got the answer it got; OK and ROTATION_ONLY come with a prior."""

    OK = "ok"
    ROTATION_ONLY = "rotation_only"  # attitude fine, position missing or stale
    NO_TELEMETRY = "no_telemetry"
    STALE = "stale"
    OUT_OF_RANGE = "out_of_range"  # the time is outside what the buffer holds
    GAP = "gap"
    FIRST_FRAME = "first_frame"
    NOT_LOCAL_CLOCK = "not_local_clock"  # frames timed by another clock (files): no alignment possible
    BAD_GEOMETRY = "bad_geometry"


# --------------------------------------------------------------------------- quaternions (pure)


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """(w, x, y, z) of ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``, MAVLink's body-to-NED rotation."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions along the shorter arc; u outside [0, 1] extrapolates."""
    a, b = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    dot = float(a @ b)
    if dot < 0.0:
        b, dot = -b, -dot
    if dot > 0.9995:  # nearly parallel: lerp is exact to float precision and avoids 0/0
        q = a + u * (b - a)
        return q / np.linalg.norm(q)
    theta = math.acos(min(dot, 1.0))
    q = (math.sin((1.0 - u) * theta) * a + math.sin(u * theta) * b) / math.sin(theta)
    return q / np.linalg.norm(q)


def _euler_from_quaternion(q: np.ndarray) -> tuple[float, float, float]:
    return euler_from_rotation(rotation_from_quaternion(q))


# --------------------------------------------------------------------------- values out


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The vehicle at one instant on our clock, interpolated from telemetry.

    Position fields are None when no usable position brackets the time; ``north_m``/``east_m``
    are relative to the buffer's origin (its first position since the last clear), so only
    differences mean something. ``boot_ms`` is the autopilot's clock at that instant.
    """

    t_local_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    boot_ms: float
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_amsl_m: float | None = None
    relative_alt_m: float | None = None
    north_m: float | None = None
    east_m: float | None = None
    vel_ned_m_s: tuple[float, float, float] | None = None
    gimbal: GimbalAttitude | None = None
    position_note: str = ""

    @property
    def has_position(self) -> bool:
        return self.relative_alt_m is not None

    def telemetry_pose(self) -> TelemetryPose:
        if self.has_position:
            return TelemetryPose(self.roll_rad, self.pitch_rad, self.yaw_rad, self.north_m, self.east_m, self.relative_alt_m)
        return TelemetryPose(self.roll_rad, self.pitch_rad, self.yaw_rad)

    def r_ned_from_cam(self, cam: CameraConfig) -> np.ndarray:
        return camera_rotation(cam, self.roll_rad, self.pitch_rad, self.yaw_rad, self.gimbal)

    def camera_view(self, cam: CameraConfig) -> CameraView | None:
        """What ground projection needs; None without a position."""
        if not self.has_position:
            return None
        ground = self.alt_amsl_m - self.relative_alt_m if self.alt_amsl_m is not None else None
        return CameraView(self.r_ned_from_cam(cam), self.lat_deg, self.lon_deg, self.relative_alt_m, ground)

    def camera_pose(self, cam: CameraConfig) -> CameraPose:
        pos = np.array([self.north_m, self.east_m, -self.relative_alt_m]) if self.has_position else np.zeros(3)
        return CameraPose(self.r_ned_from_cam(cam), pos)


@dataclass(frozen=True, slots=True)
class StateAt:
    """A state query's answer: the state, or None and why not (``detail`` is for people)."""

    state: VehicleState | None
    why: Why
    detail: str = ""


@dataclass(frozen=True, slots=True)
class PriorStatus:
    """The homography prior between two frames, or None and why not."""

    prior: HomographyPrior | None
    why: Why
    detail: str = ""


@dataclass(frozen=True, slots=True)
class TelemetryStats:
    n_attitude: int
    n_position: int
    n_gimbal: int
    accepted: int
    rejected: dict[str, int]
    clears: int
    link_state: LinkState | None
    newest_attitude_s: float | None


# --------------------------------------------------------------------------- the buffer


_TWO_PI = 2.0 * math.pi


def _all_finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


class _Stream:
    """Time-sorted samples of one kind, at most ``capacity``, oldest dropped first."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.t: list[float] = []
        self.v: list[tuple] = []

    def insert(self, t_s: float, value: tuple) -> bool:
        i = bisect.bisect_left(self.t, t_s)
        if i < len(self.t) and abs(self.t[i] - t_s) < 1e-6:
            return False
        self.t.insert(i, t_s)
        self.v.insert(i, value)
        if len(self.t) > self.capacity:
            del self.t[0], self.v[0]
        return True

    def clear(self) -> None:
        self.t.clear()
        self.v.clear()

    def bracket(self, t_s: float, max_gap_s: float, max_extrapolation_s: float) -> tuple[int, int, float] | tuple[None, Why, str]:
        """Indices (i, j) and the fraction u with t = t_i + u (t_j − t_i), or why not."""
        n = len(self.t)
        if n == 0:
            return None, Why.NO_TELEMETRY, "no samples"
        if t_s < self.t[0]:
            return None, Why.OUT_OF_RANGE, f"{self.t[0] - t_s:.3f} s before the oldest sample"
        if t_s > self.t[-1] + max_extrapolation_s:
            return None, Why.OUT_OF_RANGE, f"{t_s - self.t[-1]:.3f} s after the newest sample"
        if n == 1:
            return 0, 0, 0.0
        j = min(max(bisect.bisect_right(self.t, t_s), 1), n - 1)
        i = j - 1
        dt = self.t[j] - self.t[i]
        if dt > max_gap_s:
            return None, Why.GAP, f"{dt:.3f} s between samples around the time"
        return i, j, (t_s - self.t[i]) / dt


class TelemetryBuffer:
    """Bounded attitude/position/gimbal samples on our clock; interpolation and staleness.

    ``clock`` is the clock ``t_local_s`` is on (the camera's), used for staleness when a query
    does not pass ``now_s``.
    """

    def __init__(self, config: TelemetryBufferConfig | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config or TelemetryBufferConfig()
        self._clock = clock
        self._lock = threading.Lock()
        self._att = _Stream(self.config.capacity)
        self._pos = _Stream(self.config.capacity)
        self._gim = _Stream(self.config.capacity)
        self._origin: tuple[float, float] | None = None
        self._rejected: Counter[str] = Counter()
        self._accepted = 0
        self._clears = 0
        self._link_state: LinkState | None = None

    # ------------------------------------------------------------------ input

    def _reject(self, reason: str) -> bool:
        self._rejected[reason] += 1
        return False

    def add(self, sample: Telemetry) -> bool:
        """Take one sample from the camera; False (and a counted reason) when rejected."""
        cfg = self.config
        with self._lock:
            if isinstance(sample, LinkStateChange):
                self._link_state = sample.state
                if sample.state is LinkState.SILENT:  # it may come back rebooted, on another clock
                    self._clear_locked()
                return True
            if isinstance(sample, AttitudeTelemetry):
                kind = "attitude"
                if sample.t_local_s is None:
                    return self._reject(f"{kind}.no_timesync")
                if not _all_finite(sample.t_local_s, sample.roll_rad, sample.pitch_rad, sample.yaw_rad, *sample.rates_rad_s):
                    return self._reject(f"{kind}.non_finite")
                if abs(sample.roll_rad) > math.pi + 1e-6 or abs(sample.pitch_rad) > math.pi / 2 + 1e-6 or abs(sample.yaw_rad) > _TWO_PI + 1e-6 \
                        or any(abs(r) > cfg.max_rate_rad_s for r in sample.rates_rad_s):
                    return self._reject(f"{kind}.out_of_range")
                q = quaternion_from_euler(sample.roll_rad, sample.pitch_rad, sample.yaw_rad)
                ok = self._att.insert(sample.t_local_s, (q, float(sample.boot_ms)))
            elif isinstance(sample, PositionTelemetry):
                kind = "position"
                if sample.t_local_s is None:
                    return self._reject(f"{kind}.no_timesync")
                if not _all_finite(sample.t_local_s, sample.lat_deg, sample.lon_deg, sample.alt_amsl_m, sample.relative_alt_m, *sample.vel_ned_m_s):
                    return self._reject(f"{kind}.non_finite")
                if sample.lat_deg == 0.0 and sample.lon_deg == 0.0:
                    return self._reject(f"{kind}.no_fix")  # what autopilots send before a GNSS fix
                if abs(sample.lat_deg) > 90.0 or abs(sample.lon_deg) > 180.0 or any(abs(v) > cfg.max_speed_m_s for v in sample.vel_ned_m_s) \
                        or abs(sample.alt_amsl_m) > 100_000.0:
                    return self._reject(f"{kind}.out_of_range")
                if not cfg.min_relative_alt_m <= sample.relative_alt_m <= cfg.max_relative_alt_m:
                    return self._reject(f"{kind}.altitude_out_of_range")
                if self._origin is None:
                    self._origin = (sample.lat_deg, sample.lon_deg)
                n, e = ned_from_geodetic(sample.lat_deg, sample.lon_deg, *self._origin)
                ok = self._pos.insert(sample.t_local_s, (
                    float(n), float(e), sample.lat_deg, sample.lon_deg, sample.alt_amsl_m, sample.relative_alt_m, tuple(sample.vel_ned_m_s)))
            elif isinstance(sample, GimbalTelemetry):
                kind = "gimbal"
                if sample.t_local_s is None:
                    return self._reject(f"{kind}.no_timesync")
                if not _all_finite(sample.t_local_s, *sample.q_wxyz):
                    return self._reject(f"{kind}.non_finite")
                norm = math.sqrt(sum(x * x for x in sample.q_wxyz))
                if not 0.9 <= norm <= 1.1:
                    return self._reject(f"{kind}.out_of_range")
                ok = self._gim.insert(sample.t_local_s, (np.asarray(sample.q_wxyz, float) / norm, int(sample.flags)))
            else:
                return False  # SYSTEM_TIME and the like: not needed here, not an error
            if not ok:
                return self._reject(f"{kind}.duplicate")
            self._accepted += 1
            return True

    def _clear_locked(self) -> None:
        self._att.clear()
        self._pos.clear()
        self._gim.clear()
        self._origin = None
        self._clears += 1

    def clear(self) -> None:
        with self._lock:
            self._clear_locked()

    # ------------------------------------------------------------------ queries

    def stats(self) -> TelemetryStats:
        with self._lock:
            return TelemetryStats(len(self._att.t), len(self._pos.t), len(self._gim.t), self._accepted, dict(self._rejected),
                                  self._clears, self._link_state, self._att.t[-1] if self._att.t else None)

    def newest_common_time_s(self) -> float | None:
        """The latest time both attitude and position reach (a pose there needs no extrapolation)."""
        with self._lock:
            if not self._att.t:
                return None
            if not self._pos.t:
                return self._att.t[-1]
            return min(self._att.t[-1], self._pos.t[-1])

    def freshness(self, now_s: float | None = None) -> StateAt:
        """Whether there is fresh attitude at all (for status lines): OK, NO_TELEMETRY or STALE."""
        now = self._clock() if now_s is None else now_s
        with self._lock:
            return self._fresh_locked(now)

    def _fresh_locked(self, now_s: float) -> StateAt:
        if not self._att.t:
            return StateAt(None, Why.NO_TELEMETRY, "no attitude received" if self._clears == 0 else "no attitude since the link went silent")
        age = now_s - self._att.t[-1]
        if age > self.config.timeout_s:
            return StateAt(None, Why.STALE, f"newest attitude {age:.2f} s old > {self.config.timeout_s:g} s")
        return StateAt(None, Why.OK)

    def state_at(self, t_s: float, now_s: float | None = None) -> StateAt:
        """The vehicle at ``t_s`` (our clock), or why not."""
        cfg = self.config
        now = self._clock() if now_s is None else now_s
        with self._lock:
            fresh = self._fresh_locked(now)
            if fresh.why is not Why.OK:
                return fresh
            b = self._att.bracket(t_s, cfg.max_gap_s, cfg.max_extrapolation_s)
            if b[0] is None:
                return StateAt(None, b[1], f"attitude: {b[2]}")
            i, j, u = b
            (q0, boot0), (q1, boot1) = self._att.v[i], self._att.v[j]
            q = slerp(q0, q1, u) if i != j else q0
            roll, pitch, yaw = _euler_from_quaternion(q)
            boot_ms = boot0 + u * (boot1 - boot0) if i != j else boot0 + (t_s - self._att.t[i]) * 1000.0
            gimbal = None
            if self._gim.t:
                g_age = now - self._gim.t[-1]
                if g_age > cfg.gimbal_timeout_s:
                    return StateAt(None, Why.STALE, f"gimbal attitude {g_age:.2f} s old > {cfg.gimbal_timeout_s:g} s")
                gb = self._gim.bracket(t_s, cfg.gimbal_timeout_s, cfg.gimbal_timeout_s)
                if gb[0] is None:
                    return StateAt(None, gb[1], f"gimbal: {gb[2]}")
                gi, gj, gu = gb
                (gq0, flags), (gq1, _) = self._gim.v[gi], self._gim.v[gj]
                gq = slerp(gq0, gq1, min(max(gu, 0.0), 1.0)) if gi != gj else gq0
                gimbal = GimbalAttitude(tuple(float(x) for x in gq), flags)  # type: ignore[arg-type]
            kw: dict = {}
            note = ""
            if not self._pos.t:
                note = "no position received"
            elif now - self._pos.t[-1] > cfg.position_timeout_s:
                note = f"position {now - self._pos.t[-1]:.2f} s old > {cfg.position_timeout_s:g} s"
            else:
                pb = self._pos.bracket(t_s, cfg.position_max_gap_s, cfg.position_max_extrapolation_s)
                if pb[0] is None:
                    note = f"position: {pb[2]}"
                else:
                    pi, pj, pu = pb
                    a, c = self._pos.v[pi], self._pos.v[pj]
                    lerp = [x0 + pu * (x1 - x0) for x0, x1 in zip(a[:6], c[:6])]
                    vel = tuple(v0 + pu * (v1 - v0) for v0, v1 in zip(a[6], c[6]))
                    if lerp[5] < cfg.min_relative_alt_m:
                        note = f"extrapolated height {lerp[5]:.2f} m below {cfg.min_relative_alt_m:g} m"
                    else:
                        kw = dict(north_m=lerp[0], east_m=lerp[1], lat_deg=lerp[2], lon_deg=lerp[3], alt_amsl_m=lerp[4], relative_alt_m=lerp[5], vel_ned_m_s=vel)
            state = VehicleState(t_s, roll, pitch, yaw, boot_ms, gimbal=gimbal, position_note=note, **kw)
            return StateAt(state, Why.OK if state.has_position else Why.ROTATION_ONLY, note)

    def prior(self, t_a_s: float, t_b_s: float, cam: CameraConfig, now_s: float | None = None) -> PriorStatus:
        """Image-a → image-b homography prior for frames captured at ``t_a_s`` and ``t_b_s``."""
        now = self._clock() if now_s is None else now_s
        return prior_between(self.state_at(t_a_s, now), self.state_at(t_b_s, now), cam, self.config.prior_confident)


def prior_between(a: StateAt, b: StateAt, cam: CameraConfig, confident: bool = True) -> PriorStatus:
    """The prior from two state answers. Pure.

    A fixed mount goes through :func:`tracking.prior.homography_prior`; with a gimbal the camera
    rotation differs per frame, so the same plane homography is built from the two poses. With
    both positions the prior also maps frame b's pixels to the ground (``ground_from_image``).
    """
    for which, s in (("frame a", a), ("frame b", b)):
        if s.state is None:
            return PriorStatus(None, s.why, f"{which}: {s.detail}")
    sa, sb = a.state, b.state
    assert sa is not None and sb is not None
    both = sa.has_position and sb.has_position
    try:
        ca, cb = sa.camera_pose(cam), sb.camera_pose(cam)
        if sa.gimbal is None and sb.gimbal is None:
            pa, pb = sa.telemetry_pose(), sb.telemetry_pose()
            if not both:
                pa, pb = TelemetryPose(pa.roll_rad, pa.pitch_rad, pa.yaw_rad), TelemetryPose(pb.roll_rad, pb.pitch_rad, pb.yaw_rad)
            h = homography_prior(cam.k, cam.r_body_from_cam(), pa, pb)
        else:
            h = plane_homography_between(cam.k, ca, cb) if both else rotation_homography(cam.k, ca.r_ned_from_cam, cb.r_ned_from_cam)
        # Frame b's pixels on the ground: lost targets are dead-reckoned there (needs a position).
        g = image_to_plane_homography(cam.k, cb) if both else None
        prior = HomographyPrior(np.asarray(h, dtype=float), confident=confident, ground_from_image=g)
    except ValueError as e:  # camera at/below the plane, or a non-finite matrix
        return PriorStatus(None, Why.BAD_GEOMETRY, str(e))
    if both:
        return PriorStatus(prior, Why.OK)
    return PriorStatus(prior, Why.ROTATION_ONLY, sa.position_note or sb.position_note)
