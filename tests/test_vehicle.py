"""The simulated autopilot, and the whole MAVLink picture over real sockets on 127.0.0.1:

    pymavlink GCS ──udp── SimVehicle ──tcp── MavlinkCamera ── the test acting as the app

The GCS reaches the camera only through the vehicle's routing, as it would through ArduPilot.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from companion.mavlink import (
    AttitudeTelemetry,
    CameraLinkConfig,
    LinkState,
    LinkStateChange,
    MavlinkCamera,
    PositionTelemetry,
    SigningConfig,
    StopTrackingCommand,
    SystemTimeTelemetry,
    TargetState,
    TargetStatus,
    TrackRectangleCommand,
)
from companion.mavlink import camera as cam
from companion.mavlink.dialect import mavlink2 as M
from mavlink_gcs import Gcs, free_port, median_gap
from sitl.flight import uav_state
from sitl.scenarios import build
from sitl.vehicle import SimVehicle, VehicleConfig, is_for, main, route, run_vehicle


CAMERA = (1, M.MAV_COMP_ID_CAMERA)
VEHICLE = (1, 1)
BOOT0_MS = 987_654_321


def _scenario():
    """The orbit, climbing from 60 to 90 m over the first 4 s so altitude checks mean something."""
    sc = build("orbit", seed=1)
    return dataclasses.replace(sc, flight=dataclasses.replace(sc.flight, alt_knots=((0.0, 60.0), (4.0, 90.0))))


def _wait_until(pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def _drain(q: "queue.Queue") -> list:
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out


@dataclasses.dataclass
class System:
    vehicle: SimVehicle
    camera: MavlinkCamera
    gcs: Gcs


@pytest.fixture(scope="module")
def system():
    v = SimVehicle(_scenario(), ["tcpin:127.0.0.1:0", "udpin:127.0.0.1:0"], VehicleConfig(boot_ms_at_start=BOOT0_MS)).start()
    tcp_port, udp_port = v.local_addresses()[0][1], v.local_addresses()[1][1]
    c = MavlinkCamera(CameraLinkConfig(image_status_hz=0.0), [f"tcp:127.0.0.1:{tcp_port}"]).start()
    g = Gcs(f"udpout:127.0.0.1:{udp_port}")
    # The vehicle routes to the camera once it has heard it; the GCS hears the camera once routed.
    assert g.wait(lambda m: m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == CAMERA, 3.0) is not None
    yield System(v, c, g)
    g.close()
    c.stop()
    v.stop()


# --------------------------------------------------------------------------- pure routing


def test_routing_rules_like_ardupilot() -> None:
    routes = {(255, 190): 1, (1, 100): 0, (2, 1): 2}
    assert route(routes, 1, 0, 0) == {0, 2}  # broadcast: every other link heard from
    assert route(routes, 1, 1, 100) == {0}  # targeted: the link where it was seen
    assert route(routes, 0, 1, 100) == set()  # never back where it came from
    assert route(routes, 1, 1, 0) == {0}  # a whole system
    assert route(routes, 1, 9, 9) == set()  # unknown target: nowhere
    assert is_for(1, 1, 0, 0) and is_for(1, 1, 1, 0) and is_for(1, 1, 1, 1)
    assert not is_for(1, 1, 1, 100) and not is_for(1, 1, 2, 1)


# --------------------------------------------------------------------------- GCS ⇄ vehicle ⇄ camera


def test_gcs_gets_camera_information_through_the_vehicle(system: System) -> None:
    g = system.gcs
    mark = g.mark()
    ack = g.command(CAMERA, M.MAV_CMD_REQUEST_MESSAGE, cam.ID_CAMERA_INFORMATION)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    info = g.wait(lambda m: m.get_type() == "CAMERA_INFORMATION", 1.0, mark)
    flags = M.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT | M.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE | M.CAMERA_CAP_FLAGS_HAS_TRACKING_GEO_STATUS
    assert info is not None and info.flags & flags == flags
    assert info.focal_length == pytest.approx(4.0) and (info.get_srcSystem(), info.get_srcComponent()) == CAMERA


def test_track_rectangle_then_status_at_the_requested_interval(system: System) -> None:
    g, c = system.gcs, system.camera
    _drain(c.commands)
    ack = g.command(CAMERA, M.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.25, 0.30, 0.45, 0.60)
    assert ack.result == M.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    cmd = c.commands.get(timeout=1.0)
    assert isinstance(cmd, TrackRectangleCommand)
    assert (cmd.top_left_x_norm, cmd.top_left_y_norm) == pytest.approx((0.25, 0.30))
    assert (cmd.bottom_right_x_norm, cmd.bottom_right_y_norm) == pytest.approx((0.45, 0.60))
    assert (cmd.origin.sysid, cmd.origin.compid) == (255, 190)
    # The app starts tracking what it was given and reports it.
    rect = (cmd.top_left_x_norm, cmd.top_left_y_norm, cmd.bottom_right_x_norm, cmd.bottom_right_y_norm)
    c.set_target(TargetStatus(TargetState.ACTIVE, time.monotonic() + 30, rect_norm=rect))
    assert g.command(CAMERA, M.MAV_CMD_SET_MESSAGE_INTERVAL, cam.ID_IMAGE_STATUS, 100_000).result == M.MAV_RESULT_ACCEPTED
    time.sleep(0.15)
    mark = g.mark()
    time.sleep(1.0)
    arrivals = g.since(mark, "CAMERA_TRACKING_IMAGE_STATUS", CAMERA)
    assert median_gap([t for t, _ in arrivals]) == pytest.approx(0.1, abs=0.02)  # 10 Hz (no stamp: arrivals)
    last = arrivals[-1][1]
    assert (last.tracking_status, last.tracking_mode) == (M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, M.CAMERA_TRACKING_MODE_RECTANGLE)
    assert (last.rec_top_x, last.rec_top_y, last.rec_bottom_x, last.rec_bottom_y) == pytest.approx(rect, abs=1e-6)
    # Coasting shows as ERROR, stop tracking as IDLE.
    c.set_target(TargetStatus(TargetState.COASTING, time.monotonic() + 30, rect_norm=rect))
    assert g.wait(lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS" and m.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ERROR, 1.0, g.mark())
    assert g.command(CAMERA, M.MAV_CMD_CAMERA_STOP_TRACKING).result == M.MAV_RESULT_ACCEPTED
    assert isinstance(c.commands.get(timeout=1.0), StopTrackingCommand)
    c.set_target(TargetStatus(TargetState.IDLE, time.monotonic()))
    assert g.wait(lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS" and m.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_IDLE, 1.0, g.mark())
    assert g.command(CAMERA, M.MAV_CMD_SET_MESSAGE_INTERVAL, cam.ID_IMAGE_STATUS, -1).result == M.MAV_RESULT_ACCEPTED


def test_out_of_range_rectangle_is_denied_and_never_reaches_the_app(system: System) -> None:
    g, c = system.gcs, system.camera
    _drain(c.commands)
    mark = g.mark()
    ack = g.command(CAMERA, M.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.2, 0.2, 1.3, 0.5)
    assert (ack.result, ack.result_param2) == (M.MAV_RESULT_DENIED, 3)
    txt = g.wait(lambda m: m.get_type() == "STATUSTEXT" and (m.get_srcSystem(), m.get_srcComponent()) == CAMERA, 1.0, mark)
    assert txt is not None and "bottom_right_x" in txt.text
    ack = g.command(CAMERA, M.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.5, 0.2, 0.4, 0.5)  # corners swapped
    assert ack.result == M.MAV_RESULT_DENIED
    time.sleep(0.1)
    assert c.commands.empty()


def test_camera_telemetry_matches_the_flight(system: System) -> None:
    v, c = system.vehicle, system.camera
    _drain(c.telemetry)
    time.sleep(1.0)
    samples = _drain(c.telemetry)
    pos = [s for s in samples if isinstance(s, PositionTelemetry)]
    att = [s for s in samples if isinstance(s, AttitudeTelemetry)]
    st = [s for s in samples if isinstance(s, SystemTimeTelemetry)]
    # The sender's intervals from its own stamps (a loaded machine that stalls the vehicle past
    # an interval makes it skip samples, which a count would read as a slower rate).
    pos_gap_ms, att_gap_ms = (median_gap([s.boot_ms for s in xs]) for xs in (pos, att))
    assert len(pos) >= 5 and len(att) >= 25 and st, (len(pos), len(att), len(st))
    assert (pos_gap_ms, att_gap_ms) == pytest.approx((100, 20), abs=2)  # 10 Hz, and the 50 Hz the camera asked for
    sc = v.scenario
    climbing = []
    for p in pos:
        t = v.flight_time_at_boot_ms(p.boot_ms)
        s = uav_state(sc.flight, t)
        assert p.relative_alt_m == pytest.approx(-s.position_ned_m[2], abs=0.002)
        assert p.alt_amsl_m == pytest.approx(sc.ground_amsl_m - s.position_ned_m[2], abs=0.002)
        n, e = s.position_ned_m[:2]
        assert p.lat_deg == pytest.approx(sc.lat0_deg + math.degrees(n / 6_378_137.0), abs=2e-7)
        climbing.append(p.relative_alt_m)
    for a in att:
        s = uav_state(sc.flight, v.flight_time_at_boot_ms(a.boot_ms))
        assert (a.roll_rad, a.pitch_rad, a.yaw_rad) == pytest.approx((s.roll_rad, s.pitch_rad, s.yaw_rad), abs=1e-5)
        assert a.sysid == 1 and a.compid == 1
    assert all(b.rx_s >= a.rx_s for a, b in zip(att, att[1:]))
    # The GCS link keeps the vehicle's default 25 Hz: SET_MESSAGE_INTERVAL is per link, as in ArduPilot.
    g = system.gcs
    mark = g.mark()
    time.sleep(0.6)
    n = len(g.messages(mark, "ATTITUDE", VEHICLE))
    assert 11 <= n <= 18, n


def test_timesync_finds_the_vehicle_boot_clock(system: System) -> None:
    v, c = system.vehicle, system.camera
    assert _wait_until(lambda: c.autopilot().n_timesync_samples >= 8, 3.0)
    ap = c.autopilot()
    assert ap.state is LinkState.OK and ap.link_index == 0
    truth = v.boot_offset_s()  # boot clock − our clock; the vehicle started ~1 s before the camera asked
    assert abs(truth) > 900_000  # a boot clock far from ours
    assert ap.offset_s == pytest.approx(truth, abs=0.003), (ap.offset_s - truth)
    assert 0 < ap.rtt_s < 0.05
    _drain(c.telemetry)
    a = c.telemetry.get(timeout=1.0)
    while not isinstance(a, AttitudeTelemetry):
        a = c.telemetry.get(timeout=1.0)
    assert a.t_local_s is not None and -0.002 <= a.rx_s - a.t_local_s < 0.05  # sampled just before it arrived


def test_vehicle_answers_its_commands_and_timesync(system: System) -> None:
    g = system.gcs
    assert g.command(VEHICLE, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 250_000).result == M.MAV_RESULT_ACCEPTED
    time.sleep(0.3)
    mark = g.mark()
    time.sleep(1.0)
    assert 3 <= len(g.messages(mark, "GLOBAL_POSITION_INT", VEHICLE)) <= 5
    assert g.command(VEHICLE, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0).result == M.MAV_RESULT_ACCEPTED
    assert g.command(VEHICLE, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_UNSUPPORTED
    assert g.command(VEHICLE, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == M.MAV_RESULT_DENIED
    mark = g.mark()
    g.conn.mav.send(M.MAVLink_timesync_message(0, 42))
    r = g.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 42 and m.get_srcComponent() == 1, 1.0, mark)
    assert r is not None and abs(r.tc1 / 1e6 - system.vehicle.boot_ms()) < 100
    hb = g.wait(lambda m: m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == VEHICLE, 2.0, 0)
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA)


def test_follow_target_reaches_the_gcs_side(system: System) -> None:
    g, c = system.gcs, system.camera
    c.set_target(TargetStatus(TargetState.ACTIVE, time.monotonic() + 30, rect_norm=(0.4, 0.4, 0.5, 0.5), lat_deg=30.46, lon_deg=-86.55, alt_amsl_m=20.0, vel_ned_m_s=(5.0, 0.0, 0.0)))
    ft = g.wait(lambda m: m.get_type() == "FOLLOW_TARGET", 1.0, g.mark())
    assert ft is not None and ft.get_srcSystem() == c.config.follow_sysid and ft.est_capabilities == 3
    c.set_target(None)


# --------------------------------------------------------------------------- loss, signing, router


def _next_change(c: MavlinkCamera, timeout_s: float) -> LinkStateChange | None:
    """The next link state change in the camera's telemetry queue (other samples are skipped)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            s = c.telemetry.get(timeout=0.05)
        except queue.Empty:
            continue
        if isinstance(s, LinkStateChange):
            return s
    return None


def test_telemetry_loss_is_reported_and_recovers() -> None:
    sc = _scenario()
    v = SimVehicle(sc, ["tcpin:127.0.0.1:0"]).start()
    port = v.local_addresses()[0][1]
    c = MavlinkCamera(CameraLinkConfig(telemetry_timeout_s=0.6, image_status_hz=0.0), [f"tcp:127.0.0.1:{port}"]).start()
    try:
        first = _next_change(c, 2.0)
        assert first is not None and first.state is LinkState.OK
        t_stop = time.monotonic()
        v.stop()
        silent = _next_change(c, 2.0)
        assert silent is not None and silent.state is LinkState.SILENT
        assert silent.t_s - t_stop >= 0.5  # not before the timeout
        assert c.autopilot().state is LinkState.SILENT and not c.link_stats()[0].connected
        v = SimVehicle(sc, [f"tcpin:127.0.0.1:{port}"]).start()  # the autopilot comes back
        back = _next_change(c, 3.0)
        assert back is not None and back.state is LinkState.OK
        time.sleep(1.5)  # long enough for the re-request of 50 Hz after the default 25 Hz
        samples = _drain(c.telemetry)
        att = [s.rx_s for s in samples if isinstance(s, AttitudeTelemetry)]
        recent = [t for t in att if t > att[-1] - 0.5]
        assert len(recent) >= 20, len(recent)  # streaming again, at the asked rate
    finally:
        c.stop()
        v.stop()


def test_signing_through_the_router() -> None:
    key = SigningConfig.from_passphrase("swordfish")
    v = SimVehicle(_scenario(), ["tcpin:127.0.0.1:0", "udpin:127.0.0.1:0"]).start()
    c = MavlinkCamera(CameraLinkConfig(signing=key, image_status_hz=0.0), [f"tcp:127.0.0.1:{v.local_addresses()[0][1]}"]).start()
    url = f"udpout:127.0.0.1:{v.local_addresses()[1][1]}"
    plain, signed = Gcs(url, sysid=240), Gcs(url, sysid=241, key=key.key)
    try:
        assert signed.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 100, 3.0) is not None
        assert plain.command(CAMERA, M.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.1, 0.1, 0.2, 0.2, timeout_s=0.6) is None
        assert c.commands.empty() and c.link_stats()[0].rejected_unsigned >= 1
        ack = signed.command(CAMERA, M.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.1, 0.1, 0.2, 0.2)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and ack._signed
        assert isinstance(c.commands.get(timeout=1.0), TrackRectangleCommand)
        assert c.autopilot().state is LinkState.OK  # unsigned telemetry still accepted
    finally:
        plain.close()
        signed.close()
        c.stop()
        v.stop()


def _mavproxy() -> list[str] | None:
    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
    return [sys.executable, exe] if Path(exe).exists() else None


@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy is not installed (make test installs it: pip install --no-deps MAVProxy pyserial)")
def test_camera_through_mavproxy(tmp_path) -> None:
    """GCS ─udp─ MAVProxy ─udp─ vehicle ─tcp─ camera: a real router on the GCS side."""
    v = SimVehicle(_scenario(), ["tcpin:127.0.0.1:0", "udpin:127.0.0.1:0"]).start()
    c = MavlinkCamera(CameraLinkConfig(image_status_hz=0.0), [f"tcp:127.0.0.1:{v.local_addresses()[0][1]}"]).start()
    out_port = free_port()
    proc = subprocess.Popen(
        [*_mavproxy(), f"--master=udpout:127.0.0.1:{v.local_addresses()[1][1]}", f"--out=udpin:127.0.0.1:{out_port}",
         "--daemon", "--non-interactive", "--nowait", "--default-modules=", f"--state-basedir={tmp_path}"],
        cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    g = None
    try:
        g = Gcs(f"udpout:127.0.0.1:{out_port}")
        ok = None
        end = time.monotonic() + 10.0
        while ok is None and time.monotonic() < end and proc.poll() is None:
            g.heartbeat()
            ok = g.command(CAMERA, M.MAV_CMD_REQUEST_MESSAGE, cam.ID_CAMERA_INFORMATION, timeout_s=0.5)
        if proc.poll() is not None:
            pytest.skip(f"MAVProxy exited with {proc.returncode} (cannot run headless here)")
        assert ok is not None and ok.result == M.MAV_RESULT_ACCEPTED
        assert g.wait(lambda m: m.get_type() == "CAMERA_INFORMATION", 1.0, 0) is not None
    finally:
        if g is not None:
            g.close()
        proc.terminate()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(2.0)
        c.stop()
        v.stop()


def test_run_vehicle_and_main() -> None:
    stop = threading.Event()
    port = free_port()
    t = threading.Thread(target=run_vehicle, args=(_scenario(), [f"udpin:127.0.0.1:{port}"], stop), daemon=True)
    t.start()
    g = Gcs(f"udpout:127.0.0.1:{port}")
    try:
        heard = None
        for _ in range(10):  # the first heartbeat may beat the vehicle's socket to the port
            g.heartbeat()
            heard = heard or g.wait(lambda m: m.get_type() == "ATTITUDE", 0.3)
        assert heard is not None
    finally:
        g.close()
        stop.set()
        t.join(3.0)
    assert not t.is_alive()
    assert main(["orbit", "--mavlink", "carrier-pigeon:1"]) == 2
    assert main(["orbit", "--mavlink", "udpin:127.0.0.1:0", "--speedup", "0"]) == 2
    assert main(["no-such-scenario", "--mavlink", "udpin:127.0.0.1:0"]) == 2
    with pytest.raises(ValueError, match="attitude_hz"):
        VehicleConfig(attitude_hz=-1)
