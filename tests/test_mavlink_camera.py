"""The MAVLink camera: pure decisions first, then the component over real sockets on 127.0.0.1.

The ground station is plain pymavlink (``mavutil``), so what we check is what a real GCS sees.
"""

from __future__ import annotations

import hashlib
import math
import os
import queue
import socket
import threading
import time

import pytest

from companion.mavlink import (
    CameraLinkConfig,
    EndpointError,
    MavlinkCamera,
    SigningConfig,
    SigningKeyError,
    StopTrackingCommand,
    TargetState,
    TargetStatus,
    TrackingMode,
    TrackPointCommand,
    TrackRectangleCommand,
    parse_endpoint,
)
from companion.mavlink import camera as cam
from companion.mavlink.dialect import mavlink2 as M, new_mavlink, signing_timestamp
from mavlink_gcs import Gcs, free_port, median_gap


ORIGIN = cam.CommandOrigin(255, 190, 0, 0.0)
CFG = CameraLinkConfig()


# --------------------------------------------------------------------------- a pymavlink GCS


def _udp_url(addr) -> str:
    return f"udpout:127.0.0.1:{addr[1]}"


@pytest.fixture
def camera_udp():
    """A camera on one udpin port (no autopilot) and a GCS talking to it directly."""
    c = MavlinkCamera(CameraLinkConfig(image_status_hz=0.0), ["udpin:127.0.0.1:0"]).start()
    g = Gcs(_udp_url(c.local_addresses()[0]), heartbeat=False)
    g.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    yield c, g
    g.close()
    c.stop()


# --------------------------------------------------------------------------- pure: commands


def test_track_rectangle_accepted_as_typed_value() -> None:
    out = cam.decide_command(CFG, M.MAV_CMD_CAMERA_TRACK_RECTANGLE, [0.1, 0.2, 0.4, 0.5, 0, 0, 0], ORIGIN)
    assert out.result == M.MAV_RESULT_ACCEPTED
    assert out.command == TrackRectangleCommand(0.1, 0.2, 0.4, 0.5, ORIGIN)


@pytest.mark.parametrize(
    "params, bad",
    [
        ([1.2, 0.2, 0.4, 0.5], 1),
        ([0.1, -0.1, 0.4, 0.5], 2),
        ([0.1, 0.2, math.nan, 0.5], 3),
        ([0.5, 0.2, 0.4, 0.6], 3),  # bottom-right left of top-left
        ([0.1, 0.6, 0.4, 0.5], 4),  # bottom-right above top-left
        ([0.1, 0.2, 0.4, math.inf], 4),
    ],
)
def test_bad_rectangles_are_denied_naming_the_parameter(params: list[float], bad: int) -> None:
    out = cam.decide_command(CFG, M.MAV_CMD_CAMERA_TRACK_RECTANGLE, params, ORIGIN)
    assert (out.result, out.bad_param, out.command) == (M.MAV_RESULT_DENIED, bad, None)
    assert f"param{bad}" in out.reason and len(out.reason) <= 50


def test_track_point_stop_and_camera_id() -> None:
    ok = cam.decide_command(CFG, M.MAV_CMD_CAMERA_TRACK_POINT, [0.5, 0.25, 0.1, 0], ORIGIN)
    assert ok.command == TrackPointCommand(0.5, 0.25, 0.1, ORIGIN)
    assert cam.decide_command(CFG, M.MAV_CMD_CAMERA_TRACK_POINT, [0.5, math.nan, 0.1], ORIGIN).bad_param == 2
    assert cam.decide_command(CFG, M.MAV_CMD_CAMERA_TRACK_POINT, [0.5, 0.5, 1.5], ORIGIN).bad_param == 3
    assert cam.decide_command(CFG, M.MAV_CMD_CAMERA_STOP_TRACKING, [], ORIGIN).command == StopTrackingCommand(ORIGIN)
    other = cam.decide_command(CFG, M.MAV_CMD_CAMERA_TRACK_POINT, [0.5, 0.5, 0.1, 101], ORIGIN)
    assert other.result == M.MAV_RESULT_DENIED and not other.for_us and other.command is None
    assert cam.decide_command(CFG, M.MAV_CMD_CAMERA_TRACK_POINT, [0.5, 0.5, 0.1, CFG.compid], ORIGIN).command is not None


def test_message_interval_and_request_rules() -> None:
    assert cam.interval_from_request(-1, 0.2) is None
    assert cam.interval_from_request(0, 0.2) == 0.2
    assert cam.interval_from_request(250_000, 0.2) == 0.25
    assert cam.interval_from_request(1, 0.2) == 0.02  # floored at 50 Hz
    for bad in (-2, math.nan):
        with pytest.raises(ValueError):
            cam.interval_from_request(bad, 0.2)
    si = cam.decide_command(CFG, M.MAV_CMD_SET_MESSAGE_INTERVAL, [cam.ID_IMAGE_STATUS, 100_000], ORIGIN)
    assert si.set_interval == (cam.ID_IMAGE_STATUS, 0.1)
    assert cam.decide_command(CFG, M.MAV_CMD_SET_MESSAGE_INTERVAL, [cam.ID_GEO_STATUS, -7], ORIGIN).bad_param == 2
    assert cam.decide_command(CFG, M.MAV_CMD_SET_MESSAGE_INTERVAL, [30, 1000], ORIGIN).for_us is False
    assert cam.decide_command(CFG, M.MAV_CMD_REQUEST_MESSAGE, [cam.ID_CAMERA_INFORMATION], ORIGIN).emit == cam.ID_CAMERA_INFORMATION
    assert cam.decide_command(CFG, M.MAV_CMD_REQUEST_CAMERA_INFORMATION, [1], ORIGIN).emit == cam.ID_CAMERA_INFORMATION
    assert cam.decide_command(CFG, M.MAV_CMD_REQUEST_MESSAGE, [1.5], ORIGIN).result == M.MAV_RESULT_DENIED
    assert cam.decide_command(CFG, M.MAV_CMD_NAV_TAKEOFF, [], ORIGIN).result == M.MAV_RESULT_UNSUPPORTED


# --------------------------------------------------------------------------- pure: status out


def _status(state: TargetState = TargetState.ACTIVE, t_s: float = 10.0, **kw) -> TargetStatus:
    base = dict(rect_norm=(0.2, 0.3, 0.4, 0.6), lat_deg=30.1, lon_deg=-86.2, alt_amsl_m=21.5, vel_ned_m_s=(3.0, -1.0, 0.0), h_acc_m=2.0)
    base.update(kw)
    return TargetStatus(state, t_s, **base)


def test_image_status_maps_our_states_and_goes_idle_when_stale() -> None:
    m = cam.image_status_message(CFG, _status(), 10.5)
    assert (m.tracking_status, m.tracking_mode, m.target_data) == (M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, M.CAMERA_TRACKING_MODE_RECTANGLE, M.CAMERA_TRACKING_TARGET_DATA_IN_STATUS)
    assert (m.rec_top_x, m.rec_top_y, m.rec_bottom_x, m.rec_bottom_y) == (0.2, 0.3, 0.4, 0.6) and math.isnan(m.point_x)
    assert cam.image_status_message(CFG, _status(TargetState.COASTING), 10.5).tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ERROR
    coast = cam.image_status_message(CameraLinkConfig(use_coasting_flag=True), _status(TargetState.COASTING), 10.5)
    assert coast.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE | M.CAMERA_TRACKING_STATUS_FLAGS_COASTING
    for idle in (cam.image_status_message(CFG, _status(TargetState.IDLE), 10.5), cam.image_status_message(CFG, _status(), 10.0 + CFG.target_stale_s + 0.1), cam.image_status_message(CFG, None, 0.0)):
        assert (idle.tracking_status, idle.tracking_mode) == (M.CAMERA_TRACKING_STATUS_FLAGS_IDLE, M.CAMERA_TRACKING_MODE_NONE)
    pt = cam.image_status_message(CFG, _status(mode=TrackingMode.POINT, point_norm=(0.7, 0.1), radius_norm=0.05), 10.0)
    assert (pt.tracking_mode, pt.point_x, pt.point_y) == (M.CAMERA_TRACKING_MODE_POINT, pytest.approx(0.7), pytest.approx(0.1))


def test_geo_status_and_follow_target() -> None:
    g = cam.geo_status_message(CFG, _status(), 10.0)
    assert (g.lat, g.lon, g.alt, g.vel_n, g.h_acc) == (301000000, -862000000, 21.5, 3.0, 2.0) and math.isnan(g.v_acc)
    assert cam.geo_status_message(CFG, _status(lat_deg=None, lon_deg=None), 10.0) is None
    f = cam.follow_target_message(CFG, _status(), 10.0, boot_ms=1234)
    assert (f.est_capabilities, f.lat, f.alt, list(f.vel), f.timestamp) == (cam.FOLLOW_POS | cam.FOLLOW_VEL, 301000000, 21.5, [3.0, -1.0, 0.0], 1234)
    assert cam.follow_target_message(CFG, _status(vel_ned_m_s=None), 10.0, 0).est_capabilities == cam.FOLLOW_POS
    assert cam.follow_target_message(CFG, _status(alt_amsl_m=None), 10.0, 0) is None  # never invent an altitude
    assert cam.follow_target_message(CameraLinkConfig(follow_while_coasting=False), _status(TargetState.COASTING), 10.0, 0) is None
    assert cam.follow_target_message(CFG, _status(TargetState.IDLE), 10.0, 0) is None


def test_target_status_validation_names_the_field() -> None:
    for kw, field in [(dict(rect_norm=(0.5, 0.1, 0.4, 0.2)), "rect_norm"), (dict(rect_norm=(0.1, 0.1, 1.2, 0.2)), "rect_norm[2]"),
                      (dict(lat_deg=95.0), "lat_deg"), (dict(lat_deg=None), "lat_deg and lon_deg"), (dict(h_acc_m=-1.0), "h_acc_m"),
                      (dict(vel_ned_m_s=(1.0, math.nan, 0.0)), "vel_ned_m_s[1]")]:
        with pytest.raises(ValueError, match=field.replace("[", r"\[").replace("]", r"\]")):
            _status(**kw)


# --------------------------------------------------------------------------- pure: time, config, endpoints


def test_timesync_estimate_is_within_half_the_path_asymmetry() -> None:
    truth_ns = 123_456_789_000
    samples = []
    for k, (up, down) in enumerate([(100_000, 120_000), (3_000_000, 150_000), (90_000, 95_000), (2_000_000, 2_500_000), (110_000, 100_000)]):
        ts1 = 1_000_000_000 * k
        tc1 = ts1 + up + truth_ns
        samples.append(cam.timesync_sample(ts1, tc1, ts1 + up + down))
    est = cam.estimate_offset(samples)
    assert abs(est.offset_ns - truth_ns) <= 10_000  # the quick exchanges are nearly symmetric
    assert est.rtt_ns < 300_000
    assert cam.estimate_offset([]) is None


def test_link_state_and_schedule() -> None:
    assert cam.link_state(None, 5.0, 1.0) is cam.LinkState.NEVER_HEARD
    assert cam.link_state(4.5, 5.0, 1.0) is cam.LinkState.OK
    assert cam.link_state(3.0, 5.0, 1.0) is cam.LinkState.SILENT
    s = cam._Schedule()
    fired = [t for t in [x * 0.01 for x in range(101)] if s.due("k", 0.1, t)]
    assert len(fired) == 11  # fixed rate, no drift, over 1 s at 10 Hz
    assert not s.due("k", None, 2.0)
    # fresh data goes early (a full interval after fresh data last went), restarting the schedule
    f = cam._Schedule()
    assert f.due("k", 0.1, 0.0, fresh=True)
    assert not f.due("k", 0.1, 0.04, fresh=True)  # too soon after the last fresh one
    assert f.due("k", 0.1, 0.12, fresh=True)
    assert not f.due("k", 0.1, 0.19) and f.due("k", 0.1, 0.225)  # the schedule restarted at 0.12
    def stream(interval_s: float, new_every_ms: int, phase_ms: int) -> tuple[list[int], list[int]]:
        """Sends over 1 s (ms) with new data every ``new_every_ms``, flagged fresh until sent, as the camera does."""
        sched, sent, waits, pending = cam._Schedule(), [], [], None
        for i in range(1000):
            if i % new_every_ms == phase_ms:
                pending = i
            if sched.due("k", interval_s, i * 0.001, fresh=pending is not None):
                sent.append(i)
                if pending is not None:
                    waits.append(i - pending)
                pending = None
        return sent, waits

    sent, waits = stream(0.02, 40, 7)  # 25 fps into a 50 Hz stream: each new status at once
    assert max(waits) == 0 and len(sent) <= 51, (waits, len(sent))
    sent, waits = stream(0.1, 40, 0)  # 25 fps into 10 Hz: exactly the requested rate
    assert len(sent) == 10 and max(waits) < 40


def test_signing_keys() -> None:
    sc = SigningConfig.from_passphrase("hunter2")
    assert sc.key == hashlib.sha256(b"hunter2").digest() and "key" not in repr(sc).split("(")[1].split("=")[0]
    assert sc.key.hex() not in repr(sc)
    with pytest.raises(ValueError, match="32 bytes"):
        SigningConfig(b"short")


def test_signing_key_files(tmp_path) -> None:
    raw = os.urandom(32)
    (tmp_path / "raw.key").write_bytes(raw)
    (tmp_path / "hex.key").write_text(raw.hex() + "\n")
    (tmp_path / "bad.key").write_text("not a key")
    assert SigningConfig.from_file(tmp_path / "raw.key").key == raw
    assert SigningConfig.from_file(tmp_path / "hex.key").key == raw
    with pytest.raises(SigningKeyError, match="bad.key"):
        SigningConfig.from_file(tmp_path / "bad.key")


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="follow_sysid"):
        CameraLinkConfig(sysid=7, follow_sysid=7)
    with pytest.raises(ValueError, match="compid"):
        CameraLinkConfig(compid=0)
    with pytest.raises(ValueError, match="vendor_name"):
        CameraLinkConfig(vendor_name="x" * 33)
    with pytest.raises(ValueError, match="image_status_hz"):
        CameraLinkConfig(image_status_hz=-1)
    assert CameraLinkConfig(geo_status_hz=0).default_interval_s(cam.ID_GEO_STATUS) is None


def test_endpoints() -> None:
    assert parse_endpoint("udpin:0.0.0.0:14550").kind == "udpin"
    assert parse_endpoint("udp:127.0.0.1:14550").kind == "udpin"
    assert (parse_endpoint("tcp:127.0.0.1:5760").kind, parse_endpoint("tcp:127.0.0.1:5760").port) == ("tcp", 5760)
    assert parse_endpoint("/dev/ttyUSB0,57600") == parse_endpoint("/dev/ttyUSB0,57600")
    assert (parse_endpoint("/dev/ttyUSB0,57600").device, parse_endpoint("/dev/ttyUSB0,57600").baud) == ("/dev/ttyUSB0", 57600)
    assert parse_endpoint("serial:/dev/ttyAMA0:921600").baud == 921600
    for bad in ("", "udpout:127.0.0.1:0", "tcp:127.0.0.1:x", "carrier-pigeon:1", "tcp:5760"):
        with pytest.raises(EndpointError):
            parse_endpoint(bad)
    with pytest.raises(EndpointError, match="pyserial|No such file|could not open"):
        MavlinkCamera(CFG, ["/dev/does-not-exist-mavlink"]).start()


# --------------------------------------------------------------------------- over sockets


def test_camera_information_and_heartbeat(camera_udp) -> None:
    c, g = camera_udp
    hb = g.wait(lambda m: m.get_type() == "HEARTBEAT", 2.0)
    assert (hb.type, hb.get_srcSystem(), hb.get_srcComponent()) == (M.MAV_TYPE_CAMERA, 1, M.MAV_COMP_ID_CAMERA)
    mark = g.mark()
    ack = g.command((1, 100), M.MAV_CMD_REQUEST_MESSAGE, cam.ID_CAMERA_INFORMATION)
    assert ack.result == M.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    info = g.wait(lambda m: m.get_type() == "CAMERA_INFORMATION", 1.0, mark)
    assert info.flags & cam.CAP_FLAGS == cam.CAP_FLAGS
    assert bytes(info.vendor_name).rstrip(b"\0") == b"uav-companion" and (info.resolution_h, info.resolution_v) == (640, 480)
    mark = g.mark()
    assert g.command((1, 100), M.MAV_CMD_REQUEST_CAMERA_INFORMATION, 1).result == M.MAV_RESULT_ACCEPTED
    assert g.wait(lambda m: m.get_type() == "CAMERA_INFORMATION", 1.0, mark) is not None


def test_commands_for_others_are_ignored_and_unknown_ones_unsupported(camera_udp) -> None:
    c, g = camera_udp
    assert g.command((1, 101), M.MAV_CMD_CAMERA_STOP_TRACKING, timeout_s=0.3) is None
    assert g.command((2, 100), M.MAV_CMD_CAMERA_STOP_TRACKING, timeout_s=0.3) is None
    assert g.command((1, 100), M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_UNSUPPORTED
    assert g.command((1, 0), M.MAV_CMD_NAV_TAKEOFF, timeout_s=0.3) is None  # broadcast: not ours to refuse
    assert g.command((1, 0), M.MAV_CMD_CAMERA_STOP_TRACKING).result == M.MAV_RESULT_ACCEPTED
    assert isinstance(c.commands.get(timeout=1.0), StopTrackingCommand)
    assert c.commands.empty()


def test_command_int_and_denial_statustext(camera_udp) -> None:
    c, g = camera_udp
    mark = g.mark()
    g.send(M.MAVLink_command_int_message(1, 100, 0, M.MAV_CMD_CAMERA_TRACK_POINT, 0, 0, 0.25, 0.75, 0.1, 0, 0, 0, 0))
    ack = g.wait(lambda m: m.get_type() == "COMMAND_ACK", 1.0, mark)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    got = c.commands.get(timeout=1.0)
    assert isinstance(got, TrackPointCommand) and (got.x_norm, got.y_norm) == (0.25, 0.75) and got.radius_norm == pytest.approx(0.1)
    assert (got.origin.sysid, got.origin.compid, got.origin.link_index) == (255, 190, 0)
    mark = g.mark()
    ack = g.command((1, 100), M.MAV_CMD_CAMERA_TRACK_POINT, 0.5, 2.0, 0.1)
    assert (ack.result, ack.result_param2) == (M.MAV_RESULT_DENIED, 2)
    txt = g.wait(lambda m: m.get_type() == "STATUSTEXT", 1.0, mark)
    assert "param2" in txt.text and "y" in txt.text
    time.sleep(0.1)
    assert c.commands.empty()


def test_message_interval_sets_the_stream_rate(camera_udp) -> None:
    c, g = camera_udp
    c.set_target(TargetStatus(TargetState.ACTIVE, time.monotonic() + 60, rect_norm=(0.1, 0.1, 0.2, 0.2)))
    assert g.command((1, 100), M.MAV_CMD_SET_MESSAGE_INTERVAL, cam.ID_IMAGE_STATUS, 50_000).result == M.MAV_RESULT_ACCEPTED
    time.sleep(0.1)
    mark = g.mark()
    time.sleep(1.0)
    got = g.since(mark, "CAMERA_TRACKING_IMAGE_STATUS")
    gap_s = median_gap([t for t, _ in got])  # CAMERA_TRACKING_IMAGE_STATUS has no stamp: arrivals
    assert len(got) >= 10 and gap_s == pytest.approx(0.05, abs=0.01), (len(got), gap_s)  # 20 Hz
    assert g.command((1, 100), M.MAV_CMD_SET_MESSAGE_INTERVAL, cam.ID_IMAGE_STATUS, -1).result == M.MAV_RESULT_ACCEPTED
    time.sleep(0.05)
    mark = g.mark()
    time.sleep(0.4)
    assert g.since(mark, "CAMERA_TRACKING_IMAGE_STATUS") == []
    assert c.message_intervals()[cam.ID_IMAGE_STATUS] is None
    assert g.command((1, 100), M.MAV_CMD_SET_MESSAGE_INTERVAL, cam.ID_IMAGE_STATUS, 0).result == M.MAV_RESULT_ACCEPTED
    assert c.message_intervals()[cam.ID_IMAGE_STATUS] is None  # this fixture's default is off
    ack = g.command((1, 100), M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 1000)
    assert (ack.result, ack.result_param2) == (M.MAV_RESULT_DENIED, 1)


def test_follow_target_under_its_own_sysid(camera_udp) -> None:
    c, g = camera_udp
    c.set_target(TargetStatus(TargetState.ACTIVE, time.monotonic() + 60, rect_norm=(0.1, 0.1, 0.2, 0.2),
                              lat_deg=30.5, lon_deg=-86.5, alt_amsl_m=22.0, vel_ned_m_s=(1.0, 2.0, 0.0)))
    mark = g.mark()
    time.sleep(0.8)
    ft = g.since(mark, "FOLLOW_TARGET")
    assert median_gap([m.timestamp for _, m in ft]) == pytest.approx(100, abs=5)  # 10 Hz, by the camera's own stamps
    m = ft[-1][1]
    assert (m.get_srcSystem(), m.lat, m.lon, m.est_capabilities) == (CFG.follow_sysid, 305000000, -865000000, 3)
    geo = g.wait(lambda m: m.get_type() == "CAMERA_TRACKING_GEO_STATUS", 1.5, mark)
    assert (geo.lat, geo.vel_e, geo.tracking_status) == (305000000, 2.0, M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE)
    c.set_target(None)
    time.sleep(0.15)
    mark = g.mark()
    time.sleep(0.3)
    assert g.since(mark, "FOLLOW_TARGET") == []


def test_camera_answers_timesync_requests(camera_udp) -> None:
    c, g = camera_udp
    mark = g.mark()
    g.send(M.MAVLink_timesync_message(0, 777_000_111))
    r = g.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 777_000_111, 1.0, mark)
    assert r is not None and r.tc1 != 0


def test_gimbal_attitude_from_our_system_reaches_the_app() -> None:
    c = MavlinkCamera(CameraLinkConfig(image_status_hz=0.0), ["udpin:127.0.0.1:0"]).start()
    gimbal = Gcs(_udp_url(c.local_addresses()[0]), sysid=1, compid=M.MAV_COMP_ID_GIMBAL, heartbeat=False)
    stranger = Gcs(_udp_url(c.local_addresses()[0]), sysid=9, compid=M.MAV_COMP_ID_GIMBAL, heartbeat=False)
    try:
        q = (0.7071, 0.0, -0.7071, 0.0)
        stranger.send(M.MAVLink_gimbal_device_attitude_status_message(0, 0, 500, 0, q, 0.0, 0.1, 0.0, 0))
        gimbal.send(M.MAVLink_gimbal_device_attitude_status_message(0, 0, 1500, 4, q, 0.0, 0.2, 0.0, 0))
        got = c.telemetry.get(timeout=1.0)
        assert isinstance(got, cam.GimbalTelemetry) and (got.boot_ms, got.flags, got.compid) == (1500, 4, M.MAV_COMP_ID_GIMBAL)
        assert got.q_wxyz == pytest.approx(q, abs=1e-6) and got.angular_velocity_rad_s[1] == pytest.approx(0.2)
        assert got.t_local_s is None  # no timesync with the autopilot yet
        time.sleep(0.1)
        assert c.telemetry.empty()  # another system's gimbal is not ours
    finally:
        gimbal.close()
        stranger.close()
        c.stop()


def _frame(msg, sysid: int = 255, compid: int = 190) -> bytes:
    return bytes(msg.pack(new_mavlink(sysid, compid)))


def test_garbage_on_udp_never_stops_the_camera(camera_udp) -> None:
    c, g = camera_udp
    addr = c.local_addresses()[0]
    good = _frame(M.MAVLink_command_long_message(1, 100, M.MAV_CMD_REQUEST_MESSAGE, 0, cam.ID_CAMERA_INFORMATION, 0, 0, 0, 0, 0, 0))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x55
    rng = __import__("random").Random(5)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(300):
            kind = k % 5
            if kind == 0:
                data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 400)))
            elif kind == 1:
                data = good[: rng.randint(1, len(good) - 1)]  # truncated
            elif kind == 2:
                data = bytes(bad_crc)
            elif kind == 3:
                data = bytes([0xFD, 0xFF, 0x00, 0x00]) + bytes(rng.getrandbits(8) for _ in range(30))  # long length, short body
            else:
                data = bytes([0xFE, 9]) + bytes(rng.getrandbits(8) for _ in range(3))  # MAVLink 1 stub
            s.sendto(data, addr)
            if k % 25 == 0:
                time.sleep(0.002)  # a burst of 300 datagrams could overflow any socket buffer
        mark = g.mark()
        s.sendto(good, addr)  # straight after the garbage: must be understood
        assert g.wait(lambda m: m.get_type() == "CAMERA_INFORMATION", 1.5, mark) is not None, c.link_stats()
    finally:
        s.close()
    st = c.link_stats()[0]
    assert st.bad_bytes > 1000 and st.bad_frames > 100 and st.handler_errors == 0
    assert c.tick_errors == 0


def test_garbage_on_tcp_never_stops_the_camera() -> None:
    c = MavlinkCamera(CameraLinkConfig(image_status_hz=0.0), ["tcpin:127.0.0.1:0"]).start()
    try:
        s = socket.create_connection(c.local_addresses()[0], timeout=2.0)
        s.sendall(os.urandom(5000) + bytes([0xFD, 20, 0, 0]))
        good = _frame(M.MAVLink_command_long_message(1, 100, M.MAV_CMD_REQUEST_MESSAGE, 0, cam.ID_CAMERA_INFORMATION, 0, 0, 0, 0, 0, 0))
        parser = new_mavlink(255, 190)
        got = False
        end = time.monotonic() + 3.0
        s.settimeout(0.1)
        while not got and time.monotonic() < end:
            s.sendall(good)  # a stream resynchronises after at most one frame's worth of bytes
            try:
                for m in parser.parse_buffer(s.recv(65535)) or []:
                    got = got or m.get_type() == "CAMERA_INFORMATION"
            except socket.timeout:
                pass
        s.close()
        assert got
        assert c.link_stats()[0].bad_bytes > 1000
    finally:
        c.stop()


def _until(pred, timeout_s: float, every=None):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if every is not None:
            every()
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    return pred()


def test_a_refused_tcp_link_says_why_connects_when_the_autopilot_comes_and_says_when_it_goes(caplog) -> None:
    """An integrator with the wrong port sees "Connection refused", not only "never heard"."""
    port = free_port()  # nothing listens there yet
    c = MavlinkCamera(CameraLinkConfig(image_status_hz=0.0, telemetry_timeout_s=0.5), [f"tcp:127.0.0.1:{port}"]).start()
    caplog.set_level("WARNING", logger="companion.mavlink.dialect")
    try:
        assert _until(lambda: "Connection refused" in c.autopilot_trouble(), 3.0), c.link_stats()
        assert c.autopilot_trouble() == f"tcp:127.0.0.1:{port}: Connection refused"
        assert c.autopilot().state is cam.LinkState.NEVER_HEARD and c.link_stats()[0].error == "Connection refused"
        time.sleep(1.2)  # two more refused retries: said once, not every 0.5 s
        refused = [r for r in caplog.records if "Connection refused" in r.getMessage()]
        assert len(refused) == 1 and "retrying every 0.5 s" in refused[0].getMessage(), [r.getMessage() for r in caplog.records]
        # The autopilot (a pymavlink tcpin peer, system 1 component 1) starts on that port.
        ap = Gcs(f"tcpin:127.0.0.1:{port}", sysid=1, compid=1, heartbeat=False)
        try:
            beat = lambda: ap.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3))  # noqa: E731
            assert _until(lambda: c.autopilot().state is cam.LinkState.OK, 5.0, every=beat), c.link_stats()
            assert c.autopilot_trouble() == "" and c.link_stats()[0].error is None and c.link_stats()[0].connected
            assert any("connected" in r.getMessage() for r in caplog.records)
        finally:
            ap.close()
        # It goes away: the link says so, then that it is refused again, and never raises.
        assert _until(lambda: c.autopilot().state is cam.LinkState.SILENT, 3.0)
        assert _until(lambda: "Connection refused" in c.autopilot_trouble(), 3.0), c.link_stats()
        gone = [r.getMessage() for r in caplog.records if "closed by the server" in r.getMessage() or "connection lost" in r.getMessage()]
        assert len(gone) == 1, [r.getMessage() for r in caplog.records]
        assert c.tick_errors == 0
    finally:
        c.stop()


def test_garbage_or_others_only_on_the_link_is_named_as_why_the_autopilot_is_not_heard() -> None:
    c = MavlinkCamera(CameraLinkConfig(image_status_hz=0.0), ["udpin:127.0.0.1:0"]).start()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        url = "udpin:127.0.0.1:0"
        assert c.autopilot_trouble() == f"{url}: no peer yet"
        s.sendto(bytes(range(1, 200)), c.local_addresses()[0])  # not MAVLink (a wrong protocol, say)
        assert _until(lambda: "not MAVLink" in c.autopilot_trouble(), 2.0), c.link_stats()
        assert c.autopilot_trouble() == f"{url}: {c.link_stats()[0].bad_bytes} bytes that are not MAVLink, no message"
        # A ground station is heard, but the autopilot is not: say whom we listen for.
        s.sendto(_frame(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)), c.local_addresses()[0])
        assert _until(lambda: "none from the autopilot" in c.autopilot_trouble(), 2.0), c.link_stats()
        assert c.autopilot_trouble() == f"{url}: 1 message, none from the autopilot (system {CFG.sysid}, component {CFG.autopilot_compid})"
        # An autopilot heartbeat: the trouble is gone.
        s.sendto(_frame(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4, 3), CFG.sysid, CFG.autopilot_compid),
                 c.local_addresses()[0])
        assert _until(lambda: c.autopilot().state is cam.LinkState.OK, 2.0)
        assert c.autopilot_trouble() == ""
    finally:
        s.close()
        c.stop()


def test_replies_go_to_the_link_the_command_came_from_status_to_all() -> None:
    c = MavlinkCamera(CameraLinkConfig(image_status_hz=10.0), ["udpin:127.0.0.1:0", "udpin:127.0.0.1:0"]).start()
    a = Gcs(_udp_url(c.local_addresses()[0]), sysid=250, heartbeat=False)
    b = Gcs(_udp_url(c.local_addresses()[1]), sysid=251, heartbeat=False)
    try:
        for g in (a, b):
            g.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        mark_b = b.mark()
        assert a.command((1, 100), M.MAV_CMD_REQUEST_MESSAGE, cam.ID_CAMERA_INFORMATION).result == M.MAV_RESULT_ACCEPTED
        time.sleep(0.3)
        assert b.since(mark_b, "COMMAND_ACK") == [] and b.since(mark_b, "CAMERA_INFORMATION") == []
        assert len(b.since(mark_b, "CAMERA_TRACKING_IMAGE_STATUS")) >= 2 and len(a.since(0, "CAMERA_TRACKING_IMAGE_STATUS")) >= 2
    finally:
        a.close()
        b.close()
        c.stop()


def test_signing_rejects_unsigned_commands_and_signs_ours() -> None:
    key = SigningConfig.from_passphrase("correct horse")
    received: "queue.Queue" = queue.Queue()
    c = MavlinkCamera(CameraLinkConfig(signing=key, image_status_hz=0.0), ["udpin:127.0.0.1:0"], on_command=received.put).start()
    url = _udp_url(c.local_addresses()[0])
    plain = Gcs(url, sysid=252, heartbeat=False)
    signed = Gcs(url, sysid=253, key=key.key, heartbeat=False)
    try:
        for g in (plain, signed):
            g.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        assert plain.command((1, 100), M.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.1, 0.1, 0.3, 0.3, timeout_s=0.5) is None
        assert received.empty()
        assert c.link_stats()[0].rejected_unsigned >= 1
        ack = signed.command((1, 100), M.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.1, 0.1, 0.3, 0.3)
        assert ack.result == M.MAV_RESULT_ACCEPTED and ack._signed
        assert isinstance(received.get(timeout=1.0), TrackRectangleCommand)
        hb = signed.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 100, 1.5, 0)
        assert hb is not None and hb._signed
        # A replayed signed frame is refused: its timestamp is not newer than the last one seen.
        mav = new_mavlink(254, 190)
        mav.signing.secret_key, mav.signing.link_id, mav.signing.sign_outgoing = key.key, 3, True
        mav.signing.timestamp = signing_timestamp(time.time())
        frame = bytes(M.MAVLink_command_long_message(1, 100, M.MAV_CMD_CAMERA_STOP_TRACKING, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav))
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.sendto(frame, c.local_addresses()[0])
            assert isinstance(received.get(timeout=1.0), StopTrackingCommand)
            s.sendto(frame, c.local_addresses()[0])
            time.sleep(0.3)
            assert received.empty()
        finally:
            s.close()
    finally:
        plain.close()
        signed.close()
        c.stop()


def test_signing_timestamp_epoch() -> None:
    assert signing_timestamp(1_420_070_400) == 0
    assert signing_timestamp(1_420_070_401.5) == 150_000


def test_clean_stop_joins_threads_and_frees_ports() -> None:
    before = {t.name for t in threading.enumerate()}
    c = MavlinkCamera(CFG, ["udpin:127.0.0.1:0", "tcpin:127.0.0.1:0"]).start()
    udp, tcp = c.local_addresses()
    c.stop()
    left = {t.name for t in threading.enumerate()} - before
    assert not [n for n in left if n.startswith("mavlink")], left
    for kind, addr in ((socket.SOCK_DGRAM, udp), (socket.SOCK_STREAM, tcp)):
        s = socket.socket(socket.AF_INET, kind)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(addr)  # would fail if our socket were still open
        s.close()
