"""Scripted 6-DoF flights of the UAV and its camera mount.

A flight is a pure function of time: position from waypoints or an orbit, altitude from knots,
yaw from the path plus scripted pans, roll and pitch as a gentle wobble (what a multirotor's
attitude loop does in light wind). The camera sits on a fixed mount or a stabilised gimbal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.geometry import CameraPose, rotation_body_from_camera, rotation_ned_from_body, rot_z

__all__ = ["YawBump", "Mount", "FlightScript", "UavState", "uav_state", "camera_pose", "body_rates"]


@dataclass(frozen=True, slots=True)
class YawBump:
    """A pan: yaw goes out by ``amplitude_deg`` over ``rise_s``, holds, and comes back."""

    t0_s: float
    rise_s: float
    hold_s: float
    amplitude_deg: float

    def __post_init__(self) -> None:
        if not (self.rise_s > 0 and self.hold_s >= 0):
            raise ValueError(f"YawBump: rise_s > 0 and hold_s >= 0, got {self.rise_s}, {self.hold_s}")

    def offset_rad(self, t_s: float) -> float:
        x = t_s - self.t0_s
        r, hold = self.rise_s, self.hold_s
        if x <= 0 or x >= 2 * r + hold:
            return 0.0
        if x < r:
            f = 0.5 - 0.5 * np.cos(np.pi * x / r)
        elif x < r + hold:
            f = 1.0
        else:
            f = 0.5 + 0.5 * np.cos(np.pi * (x - r - hold) / r)
        return float(np.radians(self.amplitude_deg) * f)


@dataclass(frozen=True, slots=True)
class Mount:
    """Camera mount: gimbal angles relative to the body; ``stabilised`` cancels roll and pitch."""

    pitch_deg: float = -90.0
    yaw_deg: float = 0.0
    roll_deg: float = 0.0
    stabilised: bool = False

    def __post_init__(self) -> None:
        if not -90.0 <= self.pitch_deg <= 0.0:
            raise ValueError(f"Mount.pitch_deg must be in [-90, 0] (down to level), got {self.pitch_deg}")

    def r_body_from_cam(self) -> np.ndarray:
        return rotation_body_from_camera(np.radians(self.roll_deg), np.radians(self.pitch_deg), np.radians(self.yaw_deg))


@dataclass(frozen=True, slots=True)
class FlightScript:
    """Where the UAV is and where it points, as a function of time.

    Position: ``waypoints`` ``(t_s, north_m, east_m)`` linearly interpolated, or an orbit when
    ``orbit_radius_m > 0``. Altitude above ground from ``alt_knots`` ``(t_s, alt_m)`` with
    smooth (cosine) transitions. Yaw: ``"path"`` follows the direction of travel, ``"fixed"``
    holds ``yaw_deg``, ``"centre"`` faces the orbit centre; then ``yaw_deg`` (for path/centre an
    offset), a sine pan and any bumps are added.
    """

    waypoints: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),)
    orbit_centre_ne_m: tuple[float, float] = (0.0, 0.0)
    orbit_radius_m: float = 0.0
    orbit_rate_deg_s: float = 0.0
    orbit_phase_deg: float = 0.0
    alt_knots: tuple[tuple[float, float], ...] = ((0.0, 100.0),)
    yaw_mode: str = "path"
    yaw_deg: float = 0.0
    pan_amplitude_deg: float = 0.0
    pan_period_s: float = 10.0
    yaw_bumps: tuple[YawBump, ...] = ()
    wobble_deg: float = 1.0
    wobble_period_s: tuple[float, float] = (3.1, 4.3)
    wobble_phase: tuple[float, float] = (0.0, 1.0)
    mount: Mount = Mount()

    def __post_init__(self) -> None:
        if self.yaw_mode not in ("path", "fixed", "centre"):
            raise ValueError(f"FlightScript.yaw_mode must be path, fixed or centre, got {self.yaw_mode!r}")
        if any(a <= 1.0 for _, a in self.alt_knots):
            raise ValueError("FlightScript.alt_knots: altitudes must be > 1 m above ground")
        if not self.waypoints:
            raise ValueError("FlightScript.waypoints: need at least one waypoint")
        if self.pan_period_s <= 0:
            raise ValueError(f"FlightScript.pan_period_s must be > 0, got {self.pan_period_s}")


@dataclass(frozen=True, slots=True)
class UavState:
    position_ned_m: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


def _smooth_knots(t_s: float, knots: tuple[tuple[float, float], ...]) -> float:
    ts = np.array([k[0] for k in knots])
    vs = np.array([k[1] for k in knots])
    if t_s <= ts[0] or len(ts) == 1:
        return float(vs[0])
    if t_s >= ts[-1]:
        return float(vs[-1])
    i = int(np.searchsorted(ts, t_s) - 1)
    f = (t_s - ts[i]) / (ts[i + 1] - ts[i])
    f = 0.5 - 0.5 * np.cos(np.pi * f)
    return float(vs[i] + f * (vs[i + 1] - vs[i]))


def _horizontal(script: FlightScript, t_s: float) -> np.ndarray:
    if script.orbit_radius_m > 0:
        a = np.radians(script.orbit_phase_deg + script.orbit_rate_deg_s * t_s)
        c = np.asarray(script.orbit_centre_ne_m, dtype=float)
        return c + script.orbit_radius_m * np.array([np.cos(a), np.sin(a)])
    w = np.array(script.waypoints, dtype=float)
    if len(w) == 1:
        return w[0, 1:].copy()
    return np.array([np.interp(t_s, w[:, 0], w[:, 1]), np.interp(t_s, w[:, 0], w[:, 2])])


def uav_state(script: FlightScript, t_s: float) -> UavState:
    ne = _horizontal(script, t_s)
    alt = _smooth_knots(t_s, script.alt_knots)
    if script.yaw_mode == "fixed":
        yaw = np.radians(script.yaw_deg)
    elif script.yaw_mode == "centre":
        d = np.asarray(script.orbit_centre_ne_m, dtype=float) - ne
        yaw = np.arctan2(d[1], d[0]) + np.radians(script.yaw_deg)
    else:
        d = _horizontal(script, t_s + 0.5) - _horizontal(script, t_s - 0.5)
        yaw = (np.arctan2(d[1], d[0]) if np.linalg.norm(d) > 1e-3 else 0.0) + np.radians(script.yaw_deg)
    yaw += np.radians(script.pan_amplitude_deg) * np.sin(2 * np.pi * t_s / script.pan_period_s)
    yaw += sum(b.offset_rad(t_s) for b in script.yaw_bumps)
    wob = np.radians(script.wobble_deg)
    roll = wob * np.sin(2 * np.pi * t_s / script.wobble_period_s[0] + script.wobble_phase[0])
    pitch = wob * np.sin(2 * np.pi * t_s / script.wobble_period_s[1] + script.wobble_phase[1])
    yaw = float(np.arctan2(np.sin(yaw), np.cos(yaw)))
    return UavState(np.array([ne[0], ne[1], -alt]), float(roll), float(pitch), yaw)


def camera_pose(script: FlightScript, state: UavState) -> CameraPose:
    """The camera's pose for a UAV state; a stabilised gimbal keeps only the body's yaw."""
    r_bc = script.mount.r_body_from_cam()
    if script.mount.stabilised:
        r = rot_z(state.yaw_rad) @ r_bc
    else:
        r = rotation_ned_from_body(state.roll_rad, state.pitch_rad, state.yaw_rad) @ r_bc
    return CameraPose(r, state.position_ned_m.copy())


def body_rates(script: FlightScript, t_s: float, dt_s: float = 1e-3) -> np.ndarray:
    """Body angular rates (p, q, r) in rad/s, as MAVLink ATTITUDE reports them."""
    def r_at(t: float) -> np.ndarray:
        s = uav_state(script, t)
        return rotation_ned_from_body(s.roll_rad, s.pitch_rad, s.yaw_rad)

    r0, r1 = r_at(t_s - dt_s), r_at(t_s + dt_s)
    rm = r_at(t_s)
    w = rm.T @ (r1 - r0) / (2 * dt_s)
    return np.array([w[2, 1] - w[1, 2], w[0, 2] - w[2, 0], w[1, 0] - w[0, 1]]) / 2.0
