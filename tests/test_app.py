"""The companion app end to end, over real sockets on 127.0.0.1:

    pymavlink GCS ──udp── SimVehicle ──tcp── App (MavlinkCamera + sim camera driven by telemetry)
                                              └──udp── a second GCS straight on the camera

The simulated vehicle flies the out-of-view scenario without its pans (the UAV follows two cars
for the whole clip); the app renders what its camera sees from the telemetry it receives. The
GCS designates a car by its true image box and checks what the camera reports against the
simulator's ground truth. Pure parts (target selection, the frame mailbox) are tested first.
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import math
import os
import signal
import threading
import time
from typing import Callable, Iterator

import numpy as np
import pytest

from companion.app import App, AppConfig, LatestFrame, SelectionPolicy, TargetSelector, run_app, run_builtin_demo
from companion.mavlink import CameraLinkConfig, CommandOrigin, StopTrackingCommand, TargetState, TrackPointCommand, TrackRectangleCommand
from companion.mavlink.dialect import mavlink2 as M
from mavlink_gcs import Gcs, free_port
from companion.sources import Source, SourceInfo
from sitl.render import Simulator
from sitl.scenarios import build
from sitl.vehicle import SimVehicle, VehicleConfig
from sitl.vehicles import box_corners_ned, vehicle_state
from tracking.geometry import ned_from_geodetic
from tracking.tracker import Track, TrackState
from tracking.types import Frame


CAMERA = (1, M.MAV_COMP_ID_CAMERA)
ORIGIN = CommandOrigin(255, 190, 0, 0.0)


# --------------------------------------------------------------------------- pure parts


def _track(i: int, xywh: tuple[float, float, float, float], state: TrackState = TrackState.CONFIRMED) -> Track:
    return Track(i, state, xywh, (0.0, 0.0), 1.0, 10, 10, 0, 0.0)


def test_latest_frame_keeps_the_newest_and_counts_drops() -> None:
    slot = LatestFrame()
    img = np.zeros((16, 16), np.uint8)
    for k in range(3):
        slot.put(Frame(k, k, img))
    assert slot.take(0.01).index == 2 and slot.dropped == 2
    assert slot.take(0.01) is None and not slot.finished
    slot.close()
    assert slot.finished and slot.take(1.0) is None  # closed: returns at once


def test_selector_rectangle_waits_then_selects_coasts_and_reacquires() -> None:
    sel = TargetSelector(SelectionPolicy.NONE, designation_timeout_s=2.0)
    sel.command(TrackRectangleCommand(0.5, 0.5, 0.6, 0.6, ORIGIN), (640, 480), 0.0)
    waiting = sel.update((_track(1, (10, 10, 20, 20)), _track(2, (325, 245, 20, 20), TrackState.TENTATIVE)), None, 0.1)
    assert waiting.track is None and waiting.waiting and waiting.state is TargetState.IDLE
    s = sel.update((_track(1, (10, 10, 20, 20)), _track(2, (325, 245, 20, 20))), None, 0.2)
    assert s.track.id == 2 and s.state is TargetState.ACTIVE
    assert sel.update((_track(2, (330, 245, 20, 20), TrackState.COASTING),), None, 0.3).state is TargetState.COASTING
    # The track is gone; a new one where it was is the same vehicle re-acquired.
    assert sel.update((), None, 0.4).waiting
    assert sel.update((_track(7, (334, 247, 20, 20)),), None, 0.5).track.id == 7
    # Moving the camera carries a waiting region: a homography shifting the image 100 px right.
    sel.command(TrackRectangleCommand(0.1, 0.1, 0.2, 0.2, ORIGIN), (640, 480), 1.0)
    shift = np.array([[1.0, 0, 100], [0, 1, 0], [0, 0, 1]])
    assert sel.update((_track(3, (70, 50, 20, 20)),), shift, 1.1).waiting
    assert sel.update((_track(3, (170, 55, 20, 20)),), None, 1.2).track.id == 3
    # A region nothing appears under expires.
    sel.command(TrackRectangleCommand(0.8, 0.8, 0.9, 0.9, ORIGIN), (640, 480), 2.0)
    assert sel.update((), None, 3.9).waiting and not sel.update((), None, 4.1).waiting


def test_selector_point_stop_and_policies() -> None:
    tracks = (_track(4, (100, 100, 10, 10)), _track(2, (300, 200, 40, 30)), _track(9, (500, 50, 20, 20), TrackState.TENTATIVE))
    sel = TargetSelector(SelectionPolicy.NONE)
    assert sel.update(tracks, None, 0.0).track is None  # policy none: wait to be told
    sel.command(TrackPointCommand(104 / 640, 106 / 480, 0.01, ORIGIN), (640, 480), 0.0)
    s = sel.update(tracks, None, 0.1)
    assert s.track.id == 4 and s.radius_norm == 0.01 and s.mode.value == "point"
    assert TargetSelector(SelectionPolicy.FIRST).update(tracks, None, 0.0).track.id == 2
    largest = TargetSelector(SelectionPolicy.LARGEST)
    assert largest.update(tracks, None, 0.0).track.id == 2
    largest.command(StopTrackingCommand(ORIGIN), (640, 480), 0.1)
    assert largest.update(tracks, None, 0.2).track is None  # once told to stop, the policy stays quiet


def test_selector_ignores_a_scans_restoration_until_a_detection_confirms_it() -> None:
    sel = TargetSelector(SelectionPolicy.FIRST)
    candidate = dataclasses.replace(_track(3, (100, 100, 20, 10)), probation=True)
    assert sel.update((candidate,), None, 0.0).track is None  # not shown, so not selected
    assert sel.update((dataclasses.replace(candidate, probation=False),), None, 0.1).track.id == 3


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="AppConfig.progress_interval_s"):
        AppConfig(source="sim:orbit", progress_interval_s=0.2)
    with pytest.raises(ValueError, match="AppConfig.selection"):
        AppConfig(source="sim:orbit", selection="biggest")
    assert AppConfig(source="sim:orbit", selection="largest").selection is SelectionPolicy.LARGEST


# --------------------------------------------------------------------------- helpers


def _wait_until(pred: Callable[[], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def _scenario():
    """Out-of-view without the pans: the UAV follows the two cars for 20 s at 90 m."""
    sc = build("out-of-view", seed=0, n_frames=500)
    return dataclasses.replace(sc, flight=dataclasses.replace(sc.flight, yaw_bumps=()))


def _true_box(sim: Simulator, index: int, t_s: float) -> np.ndarray:
    """A vehicle's silhouette box (xyxy px, unclipped) at flight time t_s, as the renderer draws it."""
    spec = sim.scenario.vehicles[index]
    pose = sim.pose_at(t_s)
    cam = (box_corners_ned(spec, vehicle_state(spec, t_s)) - pose.position_ned_m) @ pose.r_ned_from_cam
    px = cam @ sim.k.T
    px = px[:, :2] / px[:, 2:3]
    return np.array([px[:, 0].min(), px[:, 1].min(), px[:, 0].max(), px[:, 1].max()])


@dataclasses.dataclass
class Flight:
    scenario: object
    sim: Simulator
    vehicle: SimVehicle
    app: App
    thread: threading.Thread
    gcs: Gcs
    direct: Gcs
    ports: tuple[int, int]
    exit_codes: list[int]
    out: io.StringIO

    def flight_time(self, t_mono: float) -> float:
        return self.vehicle.flight_time_s(self.vehicle.elapsed_s(t_mono))


@pytest.fixture(scope="module")
def flight():
    sc = _scenario()
    sim = Simulator(sc)  # builds the world (seconds) before the flight starts
    v = SimVehicle(sc, ["tcpin:127.0.0.1:0", "udpin:127.0.0.1:0"], VehicleConfig()).start()
    tcp_port, udp_port = v.local_addresses()[0][1], v.local_addresses()[1][1]
    cfg = AppConfig(
        source="sim:out-of-view?frames=500",
        mavlink=(f"tcp:127.0.0.1:{tcp_port}", "udpin:127.0.0.1:0"),
        link=CameraLinkConfig(telemetry_timeout_s=0.6, image_status_hz=0.0, geo_status_hz=0.0),
        selection=SelectionPolicy.NONE,
    )
    out = io.StringIO()
    app = App(cfg, out=out, scenario=sc)
    codes: list[int] = []
    th = threading.Thread(target=lambda: codes.append(app.run()), name="app", daemon=True)
    th.start()
    assert _wait_until(lambda: app.camera is not None and app.camera.local_addresses()[1] is not None, 10.0)
    gcs = Gcs(f"udpout:127.0.0.1:{udp_port}")
    direct = Gcs(f"udpout:127.0.0.1:{app.camera.local_addresses()[1][1]}")
    f = Flight(sc, sim, v, app, th, gcs, direct, (tcp_port, udp_port), codes, out)
    # Ready: routed heartbeat at the GCS, cars confirmed as tracks, the prior in use.
    assert gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == CAMERA, 5.0) is not None
    assert _wait_until(lambda: app.stats().tracks_confirmed >= 2 and app.stats().prior.get("ok", 0) >= 5, 10.0), app.stats()
    yield f
    app.stop()
    th.join(10.0)
    gcs.close()
    direct.close()
    f.vehicle.stop()
    assert not th.is_alive() and codes == [0], (codes, out.getvalue()[-2000:])


# --------------------------------------------------------------------------- GCS ⇄ vehicle ⇄ app


def test_gcs_gets_camera_information(flight: Flight) -> None:
    g = flight.gcs
    mark = g.mark()
    ack = g.command(CAMERA, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_CAMERA_INFORMATION)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    info = g.wait(lambda m: m.get_type() == "CAMERA_INFORMATION", 1.0, mark)
    need = M.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE | M.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT | M.CAMERA_CAP_FLAGS_HAS_TRACKING_GEO_STATUS
    assert info is not None and info.flags & need == need
    assert (info.resolution_h, info.resolution_v) == (640, 480)


def _best_over_lag(t_rx: float, f: Flight, dist: Callable[[float], float], max_lag_s: float = 0.4) -> float:
    """Smallest distance to the truth over flight times up to ``max_lag_s`` before arrival.

    A status describes a frame captured before it was sent: the telemetry's own latency, the
    pipeline's time and up to one stream interval (0.1 s) add up to a few hundred ms.
    """
    t = f.flight_time(t_rx)
    return min(dist(t - lag) for lag in np.arange(0.0, max_lag_s + 1e-9, 0.02))


def test_track_rectangle_follows_the_designated_vehicle(flight: Flight) -> None:
    g, f = flight.gcs, flight
    assert g.command(CAMERA, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS, 100_000).result == M.MAV_RESULT_ACCEPTED
    assert g.command(CAMERA, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_CAMERA_TRACKING_GEO_STATUS, 100_000).result == M.MAV_RESULT_ACCEPTED
    # The GCS draws a rectangle around car 2 (the rear one) where it truly is now, with a margin.
    x0, y0, x1, y1 = _true_box(f.sim, 1, f.flight_time(time.monotonic())) + np.array([-6, -6, 6, 6])
    ack = g.command(CAMERA, M.MAV_CMD_CAMERA_TRACK_RECTANGLE, x0 / 640, y0 / 480, x1 / 640, y1 / 480)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    active = g.wait(lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS" and m.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, 3.0, g.mark())
    assert active is not None and active.tracking_mode == M.CAMERA_TRACKING_MODE_RECTANGLE
    mark = g.mark()
    time.sleep(2.5)
    images = g.since(mark, "CAMERA_TRACKING_IMAGE_STATUS", CAMERA)
    geos = g.since(mark, "CAMERA_TRACKING_GEO_STATUS", CAMERA)
    assert len(images) >= 18 and len(geos) >= 18, (len(images), len(geos))  # 10 Hz each
    states = [m.tracking_status for _, m in images]
    # Mostly ACTIVE; frames without a measurement report COASTING (as ERROR, QGC's way), and a
    # lost track is IDLE until the same car is re-acquired under its last box.
    assert states.count(M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE) >= 0.5 * len(states), states
    centre_err, other_err, ious = [], [], []
    for t_rx, m in images:
        if m.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_IDLE:
            continue
        c = np.array([(m.rec_top_x + m.rec_bottom_x) * 320, (m.rec_top_y + m.rec_bottom_y) * 240])
        got = np.array([m.rec_top_x * 640, m.rec_top_y * 480, m.rec_bottom_x * 640, m.rec_bottom_y * 480])

        def centre_dist(t: float, i: int = 1) -> float:
            b = _true_box(f.sim, i, t)
            return float(np.hypot(*(c - (b[:2] + b[2:]) / 2)))

        def one_minus_iou(t: float) -> float:
            b = _true_box(f.sim, 1, t)
            iw = max(0.0, min(b[2], got[2]) - max(b[0], got[0]))
            ih = max(0.0, min(b[3], got[3]) - max(b[1], got[1]))
            inter = iw * ih
            return 1.0 - inter / ((b[2] - b[0]) * (b[3] - b[1]) + (got[2] - got[0]) * (got[3] - got[1]) - inter)

        centre_err.append(_best_over_lag(t_rx, f, centre_dist))
        other_err.append(_best_over_lag(t_rx, f, lambda t: centre_dist(t, 0)))
        ious.append(1.0 - _best_over_lag(t_rx, f, one_minus_iou))
    # The car is ~11 x 27 px; the tracker's box also takes in its shadow, a few px to one side.
    # The pipeline's own box wanders for a few frames after a poor measurement and is pulled
    # back (offline on the same flight: median ~3 px, 90th percentile 6-13 px, spikes to 20 px),
    # so: median within 5 px, three quarters within 10 px (a third of the car's length), and
    # never past half the 60 px to the other car: the status follows this car, never the other.
    assert len(centre_err) >= 10, states
    assert np.median(centre_err) < 5.0 and np.percentile(centre_err, 75) < 10.0, centre_err
    assert max(centre_err) < 30.0 and min(other_err) > 30.0, (centre_err, other_err)
    assert np.median(ious) > 0.3, ious
    # GEO status: within 5 m of the car's true position (90 m up, ~5 px per m).
    geo_err, speeds = [], []
    for t_rx, m in geos:
        n, e = ned_from_geodetic(m.lat / 1e7, m.lon / 1e7, f.scenario.lat0_deg, f.scenario.lon0_deg)

        def ground_dist(t: float) -> float:
            p = vehicle_state(f.scenario.vehicles[1], t).centre_ne_m
            return float(math.hypot(n - p[0], e - p[1]))

        geo_err.append(_best_over_lag(t_rx, f, ground_dist))
        assert 0.5 < m.h_acc < 10.0 and m.alt == pytest.approx(f.scenario.ground_amsl_m + 0.75, abs=0.05)
        if not math.isnan(m.vel_n):
            speeds.append(math.hypot(m.vel_n, m.vel_e))
    assert max(geo_err) < 5.0, geo_err
    assert speeds and abs(np.median(speeds) - 10.0) < 1.5, speeds  # the cars drive at 10 m/s


def test_out_of_range_rectangle_is_denied_and_the_target_kept(flight: Flight) -> None:
    g, app = flight.gcs, flight.app
    before = app.stats().commands
    ack = g.command(CAMERA, M.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.2, 0.2, 1.3, 0.5)
    assert ack is not None and (ack.result, ack.result_param2) == (M.MAV_RESULT_DENIED, 3)
    time.sleep(0.3)
    assert app.stats().commands == before >= 1  # the designation from before stands


def test_stop_tracking_goes_idle(flight: Flight) -> None:
    g = flight.gcs
    assert g.command(CAMERA, M.MAV_CMD_CAMERA_STOP_TRACKING).result == M.MAV_RESULT_ACCEPTED
    idle = g.wait(lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS" and m.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_IDLE, 1.0, g.mark())
    assert idle is not None and flight.app.stats().target_id is None
    time.sleep(0.5)
    assert flight.app.stats().target_id is None  # and it stays so: no policy overrides a STOP


def test_telemetry_loss_and_return(flight: Flight) -> None:
    """The autopilot goes away: the app keeps running without a prior, then recovers."""
    f, app, direct = flight, flight.app, flight.direct
    s0 = app.stats()
    f.vehicle.stop()
    mark = direct.mark()
    time.sleep(2.0)
    s1 = app.stats()
    assert f.thread.is_alive() and s1.link_state == "silent"
    assert s1.frames_processed - s0.frames_processed >= 10  # the camera keeps filming, the loop keeps going
    lost = s1.prior.get("stale", 0) + s1.prior.get("no_telemetry", 0) - s0.prior.get("stale", 0) - s0.prior.get("no_telemetry", 0)
    assert lost >= 10 and s1.prior.get("ok", 0) - s0.prior.get("ok", 0) <= 12  # at most the last ~0.5 s before the timeout
    assert "stale" in s1.last_prior or "no_telemetry" in s1.last_prior, s1.last_prior
    assert len(direct.since(mark, "HEARTBEAT", CAMERA)) >= 1  # the heartbeat never stopped
    # The autopilot comes back (a reboot: its flight and clock start over) on the same ports.
    f.vehicle = SimVehicle(f.scenario, [f"tcpin:127.0.0.1:{f.ports[0]}", f"udpin:127.0.0.1:{f.ports[1]}"], VehicleConfig()).start()
    assert _wait_until(lambda: app.stats().prior.get("ok", 0) >= s1.prior.get("ok", 0) + 10, 8.0), app.stats()
    assert _wait_until(lambda: app.stats().tracks_confirmed >= 1, 5.0), app.stats()
    s2 = app.stats()
    assert s2.link_state == "ok" and s2.last_prior == "ok" and s2.vision_errors == 0
    lines = [ln for ln in f.out.getvalue().splitlines() if ln.startswith("companion ")]
    assert len(lines) >= 3 and len(lines) <= s2.elapsed_s + 1  # at most one progress line a second


# --------------------------------------------------------------------------- error policy, signals, demo


def _noise_source(n_frames: int | None, delay_s: float, bad: set[int] = frozenset(), size: tuple[int, int] = (160, 120)) -> Source:
    """Frames of textured noise; indices in ``bad`` carry a 4-channel image the pipeline cannot take."""
    rng = np.random.default_rng(1)
    base = rng.integers(0, 255, (size[1] + 40, size[0] + 40), dtype=np.uint8)

    def frames() -> Iterator[Frame]:
        for k in range(n_frames) if n_frames is not None else itertools.count():
            time.sleep(delay_s)
            img = np.ascontiguousarray(base[k % 20: k % 20 + size[1], 0: size[0]])
            if k in bad:
                img = np.zeros((size[1], size[0], 4), np.uint8)
            yield Frame(k, int(k * 4e7), img)

    return Source(SourceInfo("test:noise", "images", 25.0, n_frames, size), frames())


def test_a_vision_exception_is_counted_and_the_heartbeat_continues() -> None:
    cfg = AppConfig(source="test:noise", mavlink=("udpin:127.0.0.1:0",), progress_interval_s=0.0)
    out = io.StringIO()
    app = App(cfg, out=out, source=_noise_source(40, 0.05, bad={5, 6, 20}))
    codes: list[int] = []
    th = threading.Thread(target=lambda: codes.append(app.run()), daemon=True)
    th.start()
    assert _wait_until(lambda: app.camera is not None and app.camera.local_addresses()[0] is not None, 5.0)
    g = Gcs(f"udpout:127.0.0.1:{app.camera.local_addresses()[0][1]}")
    try:
        th.join(15.0)
        s = app.stats()
        assert codes == [0] and s.vision_errors == 3 and "ValueError" in s.last_error
        assert s.frames_processed == 37  # every good frame of an offline source, no drops
        assert len(g.since(0, "HEARTBEAT", CAMERA)) >= 1
        assert "3 vision errors" in out.getvalue()
    finally:
        g.close()


def test_a_refused_autopilot_link_is_named_on_the_status_line_and_in_the_summary() -> None:
    """``--source sim:... --mavlink tcp:`` to a port nobody serves: the sim camera waits for
    telemetry, and the lines say so and why, rather than only "never_heard" and 0 frames."""
    port = free_port()  # nothing listens there
    out = io.StringIO()
    app = App(AppConfig(source="sim:pan-convoy", mavlink=(f"tcp:127.0.0.1:{port}",), progress_interval_s=1.0), out=out)
    codes: list[int] = []
    th = threading.Thread(target=lambda: codes.append(app.run()), daemon=True)
    th.start()
    try:
        # Opening builds the simulated world first (about 2 s here, over 5 s on a loaded CI host).
        assert _wait_until(lambda: "Connection refused" in app.stats().link_trouble, 20.0), app.stats()
        assert _wait_until(lambda: "Connection refused" in out.getvalue(), 3.0), out.getvalue()
    finally:
        app.stop()
        th.join(10.0)
    lines = out.getvalue().splitlines()
    status = next(ln for ln in lines if "Connection refused" in ln and ln.startswith("companion "))
    assert f"autopilot never_heard (tcp:127.0.0.1:{port}: Connection refused)" in status, status
    assert "source waiting for the autopilot's attitude and position" in status and "frames 0 " in status, status
    assert codes == [0] and lines[-1].endswith(f"the autopilot was never heard (tcp:127.0.0.1:{port}: Connection refused)"), lines[-1]


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 0)])
def test_signals_stop_cleanly(sig: int, code: int) -> None:
    before = signal.getsignal(sig)
    timer = threading.Timer(0.8, lambda: os.kill(os.getpid(), sig))
    timer.start()
    t0 = time.monotonic()
    out = io.StringIO()
    got = run_app(AppConfig(source="test:noise", mavlink=("udpin:127.0.0.1:0",)), out=out, source=_noise_source(None, 0.02))
    timer.join()
    assert got == code and time.monotonic() - t0 < 5.0
    assert signal.getsignal(sig) is before  # handlers restored
    assert "frames processed" in out.getvalue()


def test_unopenable_source_and_endpoint_are_usage_errors() -> None:
    out = io.StringIO()
    assert run_app(AppConfig(source="file:/nonexistent.mp4"), out=out, install_signal_handlers=False) == 2
    assert "no such file" in out.getvalue()
    out = io.StringIO()
    assert run_app(AppConfig(source="test:noise", mavlink=("carrier-pigeon:1",)), out=out, source=_noise_source(3, 0.0), install_signal_handlers=False) == 2
    assert "carrier-pigeon" in out.getvalue()


def test_builtin_demo_flies_to_the_end_and_reports_geo_error() -> None:
    out = io.StringIO()
    assert run_builtin_demo("out-of-view", n_frames=100, out=out, install_signal_handlers=False) == 0
    text = out.getvalue()
    assert "demo sim:out-of-view" in text and "GEO status vs the true vehicle position: median" in text, text
    median_m = float(text.split("median ")[1].split(" m")[0])
    assert median_m < 3.0, text
    # The vision line says what the camera saw (out-of-view: its vehicles leave and come back)
    # and how motion went, so a flight with no tracks can be told apart from one with no cars.
    vision = next(line for line in text.splitlines() if line.strip().startswith("vision:"))
    in_view = float(vision.split("vehicles in view ")[1].split(" ")[0])
    ok = int(vision.split("motion: ")[1].split("ok ")[1].split(",")[0])
    processed = int(text.split("companion: ")[1].split(" frames processed")[0])
    assert 0.5 <= in_view <= 3 and ok >= 0.9 * (processed - 1), vision


def test_a_frames_status_goes_out_before_learning_from_it() -> None:
    """The loop hands each frame's status to the MAVLink camera as soon as ``Pipeline.track``
    returns; ``Pipeline.learn`` runs after it, so the report never waits for learning."""
    seen: list[tuple[float, float, float]] = []  # (status handed over, observer called, learn s)

    def observe(r) -> None:
        seen.append((r.processed_s, time.monotonic(), r.result.timings_ms["learn"] / 1e3))

    app = App(AppConfig(source="sim:out-of-view", max_frames=60, progress_interval_s=0), out=io.StringIO(), observer=observe)
    assert app.run() == 0
    learnt = [(p, t, dl) for p, t, dl in seen if dl > 0]
    assert len(learnt) >= 30, "the premise: most frames learn"
    # The whole of each frame's learning lies between its hand-over and the observer call.
    assert all(t - p >= dl - 1e-4 for p, t, dl in learnt), [(round(t - p, 4), round(dl, 4)) for p, t, dl in learnt]
