"""The telemetry buffer against the simulator's truth: slerp, staleness, rejection, the prior."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.camera import CameraConfig
from companion.mavlink import AttitudeTelemetry, GimbalTelemetry, LinkState, LinkStateChange, PositionTelemetry, SystemTimeTelemetry
from companion.telemetry import TelemetryBuffer, TelemetryBufferConfig, Why, prior_between, quaternion_from_euler, slerp
from sitl.flight import uav_state
from sitl.render import Simulator
from sitl.scenarios import build
from sitl.vehicle import attitude_message, global_position_message
from tracking.geometry import apply_homography, rotation_ned_from_body

T0_LOCAL_S = 5000.0  # our clock when the flight starts: far from 0 so nothing leans on it
BOOT0_MS = 120_000


def _attitude(flight, t_s: float, **override) -> AttitudeTelemetry:
    """What MavlinkCamera delivers for the vehicle's ATTITUDE at flight time t_s (exact TIMESYNC)."""
    m = attitude_message(flight, t_s, BOOT0_MS + int(round(t_s * 1000)))
    kw = dict(rx_s=T0_LOCAL_S + t_s + 0.01, boot_ms=int(m.time_boot_ms), t_local_s=T0_LOCAL_S + t_s, roll_rad=m.roll, pitch_rad=m.pitch,
              yaw_rad=m.yaw, rates_rad_s=(m.rollspeed, m.pitchspeed, m.yawspeed), sysid=1, compid=1)
    kw.update(override)
    return AttitudeTelemetry(**kw)


def _position(scenario, t_s: float, **override) -> PositionTelemetry:
    """GLOBAL_POSITION_INT as sent (1e-7 deg, mm) and typed as the camera does."""
    m = global_position_message(scenario, t_s, BOOT0_MS + int(round(t_s * 1000)))
    kw = dict(rx_s=T0_LOCAL_S + t_s + 0.01, boot_ms=int(m.time_boot_ms), t_local_s=T0_LOCAL_S + t_s, lat_deg=m.lat / 1e7, lon_deg=m.lon / 1e7,
              alt_amsl_m=m.alt / 1000.0, relative_alt_m=m.relative_alt / 1000.0, vel_ned_m_s=(m.vx / 100.0, m.vy / 100.0, m.vz / 100.0),
              heading_deg=m.hdg / 100.0, sysid=1, compid=1)
    kw.update(override)
    return PositionTelemetry(**kw)


def _fill(buf: TelemetryBuffer, scenario, t_end_s: float, att_hz: float = 50.0, pos_hz: float = 10.0) -> None:
    for t in np.arange(0.0, t_end_s + 1e-9, 1.0 / att_hz):
        assert buf.add(_attitude(scenario.flight, float(t)))
    for t in np.arange(0.0, t_end_s + 1e-9, 1.0 / pos_hz):
        assert buf.add(_position(scenario, float(t)))


def _angle_between(r_a: np.ndarray, r_b: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(r_a.T @ r_b) - 1.0) / 2.0, -1.0, 1.0)))


def _camera(scenario) -> CameraConfig:
    m = scenario.flight.mount
    return CameraConfig.from_hfov(scenario.width_px, scenario.height_px, scenario.hfov_deg, mount_roll_deg=m.roll_deg, mount_pitch_deg=m.pitch_deg, mount_yaw_deg=m.yaw_deg)


def test_slerp_between_50hz_samples_matches_the_flight_across_the_yaw_seam() -> None:
    sc = build("orbit", seed=2)
    buf = TelemetryBuffer(TelemetryBufferConfig(capacity=2000, timeout_s=3600.0))
    _fill(buf, sc, 24.0)
    yaws = [uav_state(sc.flight, t).yaw_rad for t in np.arange(0, 24, 0.02)]
    assert np.max(np.abs(np.diff(yaws))) > 6.0  # the orbit crosses ±180 deg: Euler lerp would spin the wrong way
    worst = 0.0
    for t in np.arange(0.011, 24.0, 0.037):
        st = buf.state_at(T0_LOCAL_S + t, now_s=T0_LOCAL_S + 24.0)
        assert st.why is Why.OK, st
        s = uav_state(sc.flight, float(t))
        worst = max(worst, _angle_between(rotation_ned_from_body(st.state.roll_rad, st.state.pitch_rad, st.state.yaw_rad),
                                          rotation_ned_from_body(s.roll_rad, s.pitch_rad, s.yaw_rad)))
        assert st.state.boot_ms == pytest.approx(BOOT0_MS + t * 1000.0, abs=0.6)
        assert st.state.relative_alt_m == pytest.approx(-s.position_ned_m[2], abs=0.01)
    assert worst < 2e-4, worst  # 0.01 deg: far below a pixel at 550 px focal length
    q0, q1 = quaternion_from_euler(0.0, 0.0, math.pi - 0.01), quaternion_from_euler(0.0, 0.0, -math.pi + 0.01)
    mid = slerp(q0, q1, 0.5)
    assert abs(abs(mid[0]) - 0.0) < 1e-9 and abs(abs(mid[3]) - 1.0) < 1e-9  # yaw = 180 deg, not 0


def test_stale_telemetry_gives_no_prior_and_says_why() -> None:
    sc = build("orbit", seed=2)
    cam = _camera(sc)
    buf = TelemetryBuffer(TelemetryBufferConfig(timeout_s=0.5, position_timeout_s=1.0))
    assert buf.prior(T0_LOCAL_S, T0_LOCAL_S + 0.04, cam, now_s=T0_LOCAL_S).why is Why.NO_TELEMETRY
    _fill(buf, sc, 2.0)
    fresh = buf.prior(T0_LOCAL_S + 1.90, T0_LOCAL_S + 1.94, cam, now_s=T0_LOCAL_S + 2.05)
    assert fresh.why is Why.OK and fresh.prior is not None and fresh.prior.confident
    stale = buf.prior(T0_LOCAL_S + 1.90, T0_LOCAL_S + 1.94, cam, now_s=T0_LOCAL_S + 2.6)
    assert (stale.prior, stale.why) == (None, Why.STALE) and "old" in stale.detail and "0.5" in stale.detail
    # A frame later than the newest sample (beyond the short extrapolation) is refused too.
    late = buf.prior(T0_LOCAL_S + 1.9, T0_LOCAL_S + 2.2, cam, now_s=T0_LOCAL_S + 2.21)
    assert late.why is Why.OUT_OF_RANGE and "after the newest" in late.detail
    # Attitude keeps coming but position stops: the prior degrades to rotation-only, saying why.
    for t in np.arange(2.02, 3.5, 0.02):
        buf.add(_attitude(sc.flight, float(t)))
    rot = buf.prior(T0_LOCAL_S + 3.40, T0_LOCAL_S + 3.44, cam, now_s=T0_LOCAL_S + 3.45)
    assert rot.why is Why.ROTATION_ONLY and rot.prior is not None and "position" in rot.detail
    # The link going silent empties the buffer: the autopilot may come back on another clock.
    buf.add(LinkStateChange(T0_LOCAL_S + 4.0, LinkState.SILENT))
    gone = buf.state_at(T0_LOCAL_S + 3.4, now_s=T0_LOCAL_S + 3.45)
    assert gone.why is Why.NO_TELEMETRY and "silent" in gone.detail and buf.stats().clears == 1


def test_nan_and_out_of_range_samples_are_rejected_and_counted() -> None:
    sc = build("orbit", seed=2)
    buf = TelemetryBuffer(TelemetryBufferConfig(timeout_s=3600.0))
    _fill(buf, sc, 1.0)
    before = buf.state_at(T0_LOCAL_S + 0.51, now_s=T0_LOCAL_S + 1.0).state
    bad = [
        _attitude(sc.flight, 0.505, roll_rad=math.nan),
        _attitude(sc.flight, 0.506, rates_rad_s=(0.0, math.inf, 0.0)),
        _attitude(sc.flight, 0.507, pitch_rad=2.0),
        _attitude(sc.flight, 0.508, t_local_s=None),
        _attitude(sc.flight, 0.5),  # the same instant again
        _position(sc, 0.505, lat_deg=math.nan),
        _position(sc, 0.506, lat_deg=0.0, lon_deg=0.0),
        _position(sc, 0.507, relative_alt_m=-3.0),
        _position(sc, 0.508, vel_ned_m_s=(400.0, 0.0, 0.0)),
        GimbalTelemetry(T0_LOCAL_S, 0, T0_LOCAL_S + 0.5, (math.nan, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0, 1, 154),
        GimbalTelemetry(T0_LOCAL_S, 0, T0_LOCAL_S + 0.5, (3.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0, 1, 154),
    ]
    assert not any(buf.add(s) for s in bad)
    assert buf.stats().rejected == {
        "attitude.non_finite": 2, "attitude.out_of_range": 1, "attitude.no_timesync": 1, "attitude.duplicate": 1,
        "position.non_finite": 1, "position.no_fix": 1, "position.altitude_out_of_range": 1, "position.out_of_range": 1,
        "gimbal.non_finite": 1, "gimbal.out_of_range": 1,
    }
    after = buf.state_at(T0_LOCAL_S + 0.51, now_s=T0_LOCAL_S + 1.0).state
    assert after == before  # nothing of the bad samples got in
    assert not buf.add(SystemTimeTelemetry(0.0, 0, None, 0.0, 1, 1))  # not used, not an error
    assert sum(buf.stats().rejected.values()) == 11


def test_buffer_is_bounded() -> None:
    sc = build("orbit", seed=2)
    buf = TelemetryBuffer(TelemetryBufferConfig(capacity=64, timeout_s=3600.0))
    _fill(buf, sc, 4.0)
    st = buf.stats()
    assert (st.n_attitude, st.n_position) == (64, 41)
    assert buf.state_at(T0_LOCAL_S + 0.5, now_s=T0_LOCAL_S + 4.0).why is Why.OUT_OF_RANGE  # dropped, oldest first
    assert buf.state_at(T0_LOCAL_S + 3.5, now_s=T0_LOCAL_S + 4.0).why is Why.OK


@pytest.mark.parametrize("name", ["orbit", "pan-convoy"])
def test_prior_from_the_buffer_matches_the_true_homography(name: str) -> None:
    """Exact telemetry as MAVLink carries it (1e-7 deg, mm, 50/10 Hz) → within a pixel of the render."""
    sc = build(name, seed=4, n_frames=200)
    sim = Simulator(sc)
    cam = _camera(sc)
    buf = TelemetryBuffer(TelemetryBufferConfig(timeout_s=3600.0))
    _fill(buf, sc, sc.duration_s + 0.2)
    corners = np.array([[0, 0], [639, 0], [639, 479], [0, 479], [320, 240]], float)
    worst = worst_ground_m = 0.0
    for k in range(1, sc.n_frames, 7):
        ta, tb = (k - 1) / sc.fps, k / sc.fps
        ps = buf.prior(T0_LOCAL_S + ta, T0_LOCAL_S + tb, cam, now_s=T0_LOCAL_S + tb + 0.05)
        assert ps.why is Why.OK, ps
        h_true = sim.true_frame_homography(k - 1, k)
        worst = max(worst, float(np.max(np.linalg.norm(apply_homography(ps.prior.H, corners) - apply_homography(h_true, corners), axis=1))))
        # frame b's pixels on the ground, where lost targets are dead-reckoned (the lower half:
        # an oblique view's top corners may lie beyond the horizon). The buffer's north and
        # east count from its own origin, so offsets from the image centre's point are compared.
        g_true = np.linalg.inv(sim.ground_homography(sim.pose_at(tb)))
        low = corners[2:]
        ours, true = (apply_homography(g, low) for g in (ps.prior.ground_from_image, g_true))
        worst_ground_m = max(worst_ground_m, float(np.max(np.linalg.norm((ours - ours[-1]) - (true - true[-1]), axis=1))))
    assert worst < 1.0, worst
    assert worst_ground_m < 0.05, worst_ground_m
    # Without position the same buffer gives the rotation-only prior, and it is labelled so.
    a = buf.state_at(T0_LOCAL_S + 1.0, now_s=T0_LOCAL_S + 1.1)
    b = buf.state_at(T0_LOCAL_S + 1.04, now_s=T0_LOCAL_S + 1.1)
    strip = lambda s: type(s)(type(s.state)(s.state.t_local_s, s.state.roll_rad, s.state.pitch_rad, s.state.yaw_rad, s.state.boot_ms), s.why)
    rot = prior_between(strip(a), strip(b), cam)
    assert rot.why is Why.ROTATION_ONLY and rot.prior.ground_from_image is None


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="TelemetryBufferConfig.timeout_s"):
        TelemetryBufferConfig(timeout_s=0.0)
    with pytest.raises(ValueError, match="TelemetryBufferConfig.capacity"):
        TelemetryBufferConfig(capacity=2)


def test_a_reporting_gimbal_points_the_camera_and_going_silent_stops_the_prior() -> None:
    """A gimbal holding straight down on a level vehicle gives the fixed -90 deg mount's prior."""
    import dataclasses

    sc = build("busy", seed=1)
    sc = dataclasses.replace(sc, flight=dataclasses.replace(sc.flight, wobble_deg=0.0))  # level: roll = pitch = 0
    cam = _camera(sc)
    assert cam.mount_pitch_deg == -90.0
    fixed, gimballed = TelemetryBuffer(TelemetryBufferConfig(timeout_s=3600.0)), TelemetryBuffer(TelemetryBufferConfig(timeout_s=3600.0))
    _fill(fixed, sc, 2.0)
    _fill(gimballed, sc, 2.0)
    q_down = tuple(quaternion_from_euler(0.0, -math.pi / 2 + 1e-9, 0.0))  # yaw relative to the vehicle
    for t in np.arange(0.0, 2.0 + 1e-9, 0.1):
        assert gimballed.add(GimbalTelemetry(T0_LOCAL_S + t, 0, T0_LOCAL_S + float(t), q_down, (0.0, 0.0, 0.0), 32, 1, 154))
    now = T0_LOCAL_S + 2.0
    a = fixed.prior(T0_LOCAL_S + 1.0, T0_LOCAL_S + 1.04, cam, now_s=now)
    b = gimballed.prior(T0_LOCAL_S + 1.0, T0_LOCAL_S + 1.04, cam, now_s=now)
    assert b.why is Why.OK and gimballed.state_at(T0_LOCAL_S + 1.0, now).state.gimbal is not None
    corners = np.array([[0, 0], [639, 0], [639, 479], [0, 479]], float)
    assert np.abs(apply_homography(a.prior.H, corners) - apply_homography(b.prior.H, corners)).max() < 1e-3
    ground_a, ground_b = (apply_homography(p.prior.ground_from_image, corners) for p in (a, b))
    assert np.abs(ground_a - ground_b).max() < 1e-3  # metres
    late = gimballed.prior(T0_LOCAL_S + 1.0, T0_LOCAL_S + 1.04, cam, now_s=now + 1.5)
    assert late.prior is None and late.why is Why.STALE and "gimbal" in late.detail
