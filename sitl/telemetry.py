"""Simulated autopilot telemetry consistent with the rendered camera, and .tlog writing.

Samples are taken at their own rates on the autopilot's boot clock; each arrives ``latency_s``
later, which is the time a .tlog records. Noise is white per sample; bias is constant.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl.flight import FlightScript, body_rates, uav_state
from tracking.geometry import geodetic_from_ned

__all__ = ["TelemetryConfig", "AttitudeSample", "PositionSample", "sample_attitude", "sample_position", "write_tlog", "telemetry_at_frames"]


@dataclass(frozen=True, slots=True)
class TelemetryConfig:
    """What the autopilot reports and how well; zeros give exact telemetry."""

    attitude_rate_hz: float = 50.0
    position_rate_hz: float = 10.0
    attitude_noise_rad: float = 0.002  # ~0.1 deg, an EKF attitude's short-term jitter
    attitude_bias_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)  # roll, pitch, yaw
    # White jitter of the EKF's position output, per axis. GNSS error itself is slow (minutes)
    # and looks like a bias over a clip: set position_bias_m for that.
    position_noise_m: float = 0.05
    alt_noise_m: float = 0.05
    position_bias_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # north, east, up
    latency_s: float = 0.02  # sample time -> arrival at the companion

    def __post_init__(self) -> None:
        for name in ("attitude_rate_hz", "position_rate_hz"):
            if not 0 < getattr(self, name) <= 1000:
                raise ValueError(f"TelemetryConfig.{name} must be in (0, 1000], got {getattr(self, name)}")
        for name in ("attitude_noise_rad", "position_noise_m", "alt_noise_m", "latency_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"TelemetryConfig.{name} must be >= 0, got {getattr(self, name)}")

    @classmethod
    def exact(cls) -> "TelemetryConfig":
        return cls(attitude_noise_rad=0.0, position_noise_m=0.0, alt_noise_m=0.0, latency_s=0.0)


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """Arrays over samples: sample time on the flight clock, Euler angles and body rates."""

    t_s: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    yaw_rad: np.ndarray
    rates_rad_s: np.ndarray  # (n, 3): p, q, r


@dataclass(frozen=True, slots=True)
class PositionSample:
    t_s: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray
    alt_m: np.ndarray  # above ground
    vel_ned_m_s: np.ndarray  # (n, 3)


def _times(duration_s: float, rate_hz: float) -> np.ndarray:
    """Sample times from 0 through the first sample at or after the last frame, so that every
    frame lies between two samples."""
    period = 1.0 / rate_hz
    return np.arange(0.0, duration_s + period - 1e-9, period)


def sample_attitude(flight: FlightScript, cfg: TelemetryConfig, duration_s: float, rng: np.random.Generator) -> AttitudeSample:
    t = _times(duration_s, cfg.attitude_rate_hz)
    states = [uav_state(flight, float(x)) for x in t]
    ang = np.array([[s.roll_rad, s.pitch_rad, s.yaw_rad] for s in states])
    ang = ang + np.asarray(cfg.attitude_bias_rad) + rng.normal(0, cfg.attitude_noise_rad, ang.shape) * (cfg.attitude_noise_rad > 0)
    ang[:, 2] = np.arctan2(np.sin(ang[:, 2]), np.cos(ang[:, 2]))
    rates = np.array([body_rates(flight, float(x)) for x in t])
    return AttitudeSample(t, ang[:, 0], ang[:, 1], ang[:, 2], rates)


def sample_position(flight: FlightScript, cfg: TelemetryConfig, duration_s: float, rng: np.random.Generator) -> PositionSample:
    t = _times(duration_s, cfg.position_rate_hz)
    p = np.array([uav_state(flight, float(x)).position_ned_m for x in t])
    dt = 0.05
    vel = (np.array([uav_state(flight, float(x) + dt).position_ned_m for x in t]) - np.array([uav_state(flight, float(x) - dt).position_ned_m for x in t])) / (2 * dt)
    b = np.asarray(cfg.position_bias_m)
    north = p[:, 0] + b[0] + rng.normal(0, 1, len(t)) * cfg.position_noise_m
    east = p[:, 1] + b[1] + rng.normal(0, 1, len(t)) * cfg.position_noise_m
    alt = -p[:, 2] + b[2] + rng.normal(0, 1, len(t)) * cfg.alt_noise_m
    return PositionSample(t, north, east, alt, vel)


def write_tlog(
    path: Path,
    att: AttitudeSample,
    pos: PositionSample,
    *,
    latency_s: float,
    start_unix_s: float,
    boot_ms_at_start: int,
    lat0_deg: float,
    lon0_deg: float,
    ground_amsl_m: float,
    sysid: int = 1,
) -> int:
    """Write a MAVLink 2 telemetry log; returns the number of messages.

    Record timestamps (the .tlog's 8-byte big-endian microseconds) are arrival times on the
    Unix clock: ``start_unix_s + t_s + latency_s``; ``time_boot_ms`` is the sample time on the
    autopilot's clock. A HEARTBEAT and a SYSTEM_TIME each second let readers map one to the other.
    """
    from pymavlink.dialects.v20 import common as mavlink2  # explicit v2 dialect, no global state

    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    records: list[tuple[float, int, bytes]] = []

    def add(t_s: float, order: int, msg) -> None:
        records.append((t_s + latency_s, order, msg.pack(mav)))

    lat, lon = geodetic_from_ned(pos.north_m, pos.east_m, lat0_deg, lon0_deg)
    duration = max(float(att.t_s[-1]) if len(att.t_s) else 0.0, float(pos.t_s[-1]) if len(pos.t_s) else 0.0)
    for k, t in enumerate(np.arange(0.0, duration + 1e-9, 1.0)):
        boot = int(round(boot_ms_at_start + t * 1000))
        add(t, 0, mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3))
        add(t, 1, mavlink2.MAVLink_system_time_message(int(round((start_unix_s + t) * 1e6)), boot))
    for i, t in enumerate(att.t_s):
        boot = int(round(boot_ms_at_start + t * 1000))
        p, q, r = att.rates_rad_s[i]
        add(float(t), 2, mavlink2.MAVLink_attitude_message(boot, att.roll_rad[i], att.pitch_rad[i], att.yaw_rad[i], p, q, r))
    for i, t in enumerate(pos.t_s):
        boot = int(round(boot_ms_at_start + t * 1000))
        v = pos.vel_ned_m_s[i]
        hdg = int(round(np.degrees(np.arctan2(v[1], v[0])) % 360 * 100)) if np.hypot(v[0], v[1]) > 0.2 else 65535
        add(
            float(t),
            3,
            mavlink2.MAVLink_global_position_int_message(
                boot,
                int(round(lat[i] * 1e7)),
                int(round(lon[i] * 1e7)),
                int(round((ground_amsl_m + pos.alt_m[i]) * 1000)),
                int(round(pos.alt_m[i] * 1000)),
                int(round(v[0] * 100)),
                int(round(v[1] * 100)),
                int(round(v[2] * 100)),
                hdg % 65536 if hdg != 65535 else 65535,
            ),
        )
    records.sort(key=lambda r: (r[0], r[1]))
    with open(path, "wb") as f:
        for t, _, raw in records:
            f.write(struct.pack(">Q", int(round((start_unix_s + t) * 1e6))) + raw)
    return len(records)


def telemetry_at_frames(scenario, seed_offset: int = 404) -> list:
    """The scenario's (noisy) telemetry interpolated at every frame's capture time.

    Uses the same samples that ``companion sim export`` writes to the tlog (same seed), so a
    benchmark fed from this sees what a companion reading the log would.
    """
    from tracking.prior import interpolate_poses

    rng = np.random.default_rng([scenario.seed, seed_offset])
    cfg = scenario.telemetry
    att = sample_attitude(scenario.flight, cfg, scenario.duration_s, rng)
    pos = sample_position(scenario.flight, cfg, scenario.duration_s, rng)
    t = np.arange(scenario.n_frames) / scenario.fps
    return interpolate_poses(t, att.t_s, att.roll_rad, att.pitch_rad, att.yaw_rad, pos.t_s, pos.north_m, pos.east_m, pos.alt_m)
