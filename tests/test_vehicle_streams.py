"""The simulated vehicle's stream rates (SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM) and its
stabilised gimbal: GIMBAL_DEVICE_ATTITUDE_STATUS over real sockets, and the camera rotation the
companion derives from it against the simulator's truth."""

from __future__ import annotations

import dataclasses
import math
import queue
import time

import numpy as np
import pytest

from companion.camera import CameraConfig
from companion.mavlink import CameraLinkConfig, MavlinkCamera
from companion.mavlink.dialect import mavlink2 as M
from companion.telemetry import TelemetryBuffer, TelemetryBufferConfig
from mavlink_gcs import Gcs, median_gap
from sitl.flight import camera_pose, uav_state
from sitl.scenarios import build
from sitl.vehicle import GIMBAL_COMPID, SimVehicle, data_stream_intervals

VEHICLE = (1, 1)


def _count(g: Gcs, mtype: str, seconds: float, src=VEHICLE) -> list:
    mark = g.mark()
    time.sleep(seconds)
    return g.messages(mark, mtype, src)


def _interval_ms(msgs: list) -> float:
    """The sender's interval, from its own time_boot_ms stamps (:func:`mavlink_gcs.median_gap`):
    how late our reader thread got to the socket moves arrivals, not stamps."""
    return median_gap([m.time_boot_ms for m in msgs])


def _stabilised(wobble_deg: float = 4.0):
    """pan-convoy on a stabilised gimbal, with more body wobble so a fixed mount would be visibly wrong."""
    sc = build("pan-convoy")
    fl = sc.flight
    return dataclasses.replace(sc, flight=dataclasses.replace(fl, wobble_deg=wobble_deg, mount=dataclasses.replace(fl.mount, stabilised=True)))


def test_data_stream_groups_are_arducopters() -> None:
    assert data_stream_intervals(M.MAV_DATA_STREAM_EXTRA1, 50, True) == {M.MAVLINK_MSG_ID_ATTITUDE: 0.02}
    assert data_stream_intervals(M.MAV_DATA_STREAM_POSITION, 0, True) == {M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: None}
    assert set(data_stream_intervals(M.MAV_DATA_STREAM_ALL, 4, False).values()) == {None}
    assert data_stream_intervals(M.MAV_DATA_STREAM_RC_CHANNELS, 10, True) == {}


@pytest.mark.parametrize("transport", ["udp", "tcp"])
def test_attitude_at_the_requested_50_hz_by_either_request(transport: str) -> None:
    v = SimVehicle(build("pan-convoy"), ["udpin:127.0.0.1:0" if transport == "udp" else "tcpin:127.0.0.1:0"]).start()
    port = v.local_addresses()[0][1]
    g = Gcs(f"udpout:127.0.0.1:{port}" if transport == "udp" else f"tcp:127.0.0.1:{port}")
    try:
        time.sleep(0.3)
        default = _interval_ms(_count(g, "ATTITUDE", 1.0))
        assert default == pytest.approx(40, abs=2), default  # the default 25 Hz
        # The legacy request MAVProxy and QGC send: ArduCopter's EXTRA1 group is ATTITUDE.
        g.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 50, 1))
        time.sleep(0.2)
        att = _count(g, "ATTITUDE", 1.0)
        assert _interval_ms(att) == pytest.approx(20, abs=1), _interval_ms(att)  # 50 Hz, evenly spaced, not bursts
        g.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 0, 0))  # stop
        time.sleep(0.2)
        assert len(_count(g, "ATTITUDE", 0.5)) == 0
        assert g.command(VEHICLE, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 20_000).result == M.MAV_RESULT_ACCEPTED
        time.sleep(0.2)
        assert _interval_ms(_count(g, "ATTITUDE", 1.0)) == pytest.approx(20, abs=1)
        assert len(_count(g, "GIMBAL_DEVICE_ATTITUDE_STATUS", 0.3, None)) == 0  # a fixed mount: no gimbal device
    finally:
        g.close()
        v.stop()


def test_stabilised_gimbal_reports_and_the_companion_uses_it() -> None:
    sc = _stabilised()
    v = SimVehicle(sc, ["tcpin:127.0.0.1:0", "udpin:127.0.0.1:0"]).start()
    c = MavlinkCamera(CameraLinkConfig(image_status_hz=0.0), [f"tcp:127.0.0.1:{v.local_addresses()[0][1]}"]).start()
    g = Gcs(f"udpout:127.0.0.1:{v.local_addresses()[1][1]}")
    buf = TelemetryBuffer(TelemetryBufferConfig())
    m = sc.flight.mount
    cam = CameraConfig.from_hfov(sc.width_px, sc.height_px, sc.hfov_deg, mount_roll_deg=m.roll_deg, mount_pitch_deg=m.pitch_deg, mount_yaw_deg=m.yaw_deg)
    try:
        gim = _count(g, "GIMBAL_DEVICE_ATTITUDE_STATUS", 1.0, (1, GIMBAL_COMPID))
        assert _interval_ms(gim) == pytest.approx(40, abs=2), _interval_ms(gim)  # 25 Hz from the gimbal component of system 1
        assert gim[-1].flags & M.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
        time.sleep(1.0)
        while True:
            try:
                buf.add(c.telemetry.get_nowait())
            except queue.Empty:
                break
        assert buf.stats().n_gimbal >= 20
        t_new = buf.newest_common_time_s()
        errs_gimbal, errs_mount = [], []
        for lag in np.arange(0.05, 0.8, 0.05):
            st = buf.state_at(t_new - lag, t_new).state
            assert st is not None and st.gimbal is not None
            truth = camera_pose(sc.flight, uav_state(sc.flight, v.flight_time_at_boot_ms(int(round(st.boot_ms))))).r_ned_from_cam
            for r, errs in ((st.r_ned_from_cam(cam), errs_gimbal), (dataclasses.replace(st, gimbal=None).r_ned_from_cam(cam), errs_mount)):
                cos = (np.trace(truth.T @ r) - 1) / 2
                errs.append(math.degrees(math.acos(min(1.0, max(-1.0, cos)))))
        # With the gimbal's report the camera rotation is the simulator's to interpolation error;
        # read as a fixed mount it would carry the body's roll and pitch (up to 4 deg here).
        assert max(errs_gimbal) < 0.1, errs_gimbal
        assert max(errs_mount) > 1.0, errs_mount
    finally:
        g.close()
        c.stop()
        v.stop()
