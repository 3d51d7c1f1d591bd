"""The simulated world: determinism, ground truth against pixels, telemetry against motion."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from sitl import scenarios
from sitl.effects import EffectsConfig
from sitl.flight import Mount
from sitl.render import Simulator
from sitl.telemetry import TelemetryConfig
from sitl.vehicles import SpeedProfile
from tracking.geometry import CameraPose, apply_homography, ned_from_geodetic, plane_homography_between


@pytest.fixture(scope="module")
def convoy() -> Simulator:
    return Simulator(scenarios.build("pan-convoy", seed=3, n_frames=300))


def test_same_seed_same_frames_other_seed_other_frames(convoy: Simulator) -> None:
    again = Simulator(scenarios.build("pan-convoy", seed=3, n_frames=300))
    a, b = convoy.render(200), again.render(200)
    assert np.array_equal(a.image_bgr, b.image_bgr)
    assert np.array_equal(a.truth.xywh_px, b.truth.xywh_px)
    # Random access: rendering other frames first changes nothing.
    convoy.render(17)
    assert np.array_equal(convoy.render(200).image_bgr, a.image_bgr)
    other = Simulator(scenarios.build("pan-convoy", seed=4, n_frames=300)).render(200)
    assert np.mean(np.abs(other.image_bgr.astype(int) - a.image_bgr.astype(int))) > 5


def _vehicle_pixels(sim: Simulator, k: int) -> tuple[np.ndarray, object]:
    with_v = sim.render(k, effects=False, shadows=False)
    without = sim.render(k, effects=False, vehicles=False)
    diff = np.any(with_v.image_bgr != without.image_bgr, axis=2)
    return diff, with_v.truth


@pytest.mark.parametrize("name,k", [("pan-convoy", 230), ("busy", 200), ("orbit", 300), ("occlusion", 250)])
def test_ground_truth_boxes_cover_the_rendered_vehicles(name: str, k: int) -> None:
    sim = Simulator(scenarios.build(name, seed=1))
    diff, truth = _vehicle_pixels(sim, k)
    assert truth.in_view.sum() >= 1
    covered = np.zeros_like(diff)
    for (x, y, w, h), inview in zip(truth.xywh_px, truth.in_view):
        if inview:  # 1 px of antialiased edge may fall outside the silhouette
            covered[max(int(y) - 2, 0): int(np.ceil(y + h)) + 2, max(int(x) - 2, 0): int(np.ceil(x + w)) + 2] = True
    assert diff.sum() > 50
    assert not np.any(diff & ~covered), "vehicle pixels outside every ground-truth box"
    # Boxes are tight: a fully visible vehicle's pixels span its box.
    for (x, y, w, h), vis, inview in zip(truth.xywh_px, truth.visibility, truth.in_view):
        if inview and vis > 0.99 and w > 6 and h > 6:
            ys, xs = np.nonzero(diff[int(y): int(np.ceil(y + h)), int(x): int(np.ceil(x + w))])
            assert xs.max() - xs.min() + 1 >= w - 2.5 and ys.max() - ys.min() + 1 >= h - 2.5


def test_visibility_counts_occluders_and_conf_follows_it() -> None:
    sc = scenarios.build("occlusion", seed=1)
    sim = Simulator(sc)
    vis = np.array([sim.render(k, effects=False).truth.visibility for k in range(150, 450, 10)])
    inview = np.array([sim.render(k, effects=False).truth.in_view for k in range(150, 450, 10)])
    seen = vis[inview]
    # Trees and the bridge hide vehicles wholly at times and partly at others.
    assert (seen == 0).any() and ((seen > 0.1) & (seen < 0.9)).any() and (seen > 0.99).any()
    from sitl.export import gt_rows

    t = sim.render(int(np.argwhere(inview & (vis == 0))[0, 0]) * 10 + 150, effects=False).truth
    rows = [r.split(",") for r in gt_rows(5, t)]
    for r in rows:
        assert (r[6] == "1") == (float(r[8]) > 0)
    assert any(r[6] == "0" for r in rows)


def test_visibility_matches_the_pixels_left_showing() -> None:
    """Count a partly hidden vehicle's pixels with and without the occluding layers."""
    sim = Simulator(scenarios.build("occlusion", seed=1))
    checked = 0
    for k in range(150, 500, 10):
        t = sim.render(k, effects=False, shadows=False).truth
        boxes = t.xywh_px
        for i, ((x, y, w, h), vis) in enumerate(zip(boxes, t.visibility)):
            others = np.delete(boxes, i, axis=0)
            apart = np.all((others[:, 0] > x + w + 2) | (others[:, 0] + others[:, 2] < x - 2) | (others[:, 1] > y + h + 2) | (others[:, 1] + others[:, 3] < y - 2))
            inside = x > 2 and y > 2 and x + w < 638 and y + h < 478 and w * h > 150
            if not (0.05 < vis < 0.95 and apart and inside):
                continue
            sl = (slice(int(y) - 1, int(np.ceil(y + h)) + 1), slice(int(x) - 1, int(np.ceil(x + w)) + 1))
            def vehicle_diff(layers: bool) -> np.ndarray:
                a = sim.render(k, effects=False, shadows=False, layers=layers).image_bgr[sl]
                b = sim.render(k, effects=False, vehicles=False, layers=layers).image_bgr[sl]
                return np.abs(a.astype(int) - b.astype(int)).sum(axis=2)
            bare, covered = vehicle_diff(False), vehicle_diff(True)
            # A pixel shows the vehicle when at least half its contrast survives the layers
            # (the renderer's rule: a layer hides what is under alpha >= 0.5).
            share = np.sum((bare > 0) & (covered >= 0.5 * bare)) / np.sum(bare > 0)
            assert share == pytest.approx(vis, abs=0.1)
            checked += 1
    assert checked >= 2


def _read_tlog(path: Path) -> dict[str, list]:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path))
    out: dict[str, list] = {}
    while (m := conn.recv_match()) is not None:
        out.setdefault(m.get_type(), []).append(m)
    return out


def _poses_from_tlog(msgs: dict[str, list], meta: dict, times_ms: np.ndarray) -> list[CameraPose]:
    att = msgs["ATTITUDE"]
    pos = msgs["GLOBAL_POSITION_INT"]
    ta = np.array([m.time_boot_ms for m in att], float)
    tp = np.array([m.time_boot_ms for m in pos], float)
    yaw = np.unwrap([m.yaw for m in att])
    roll = np.array([m.roll for m in att])
    pitch = np.array([m.pitch for m in att])
    lat = np.array([m.lat for m in pos]) / 1e7
    lon = np.array([m.lon for m in pos]) / 1e7
    alt = np.array([m.relative_alt for m in pos]) / 1000.0
    o = meta["origin"]
    mount = meta["camera_mount"]
    r_bc = Mount(mount["pitch_deg"], mount["yaw_deg"], mount["roll_deg"]).r_body_from_cam()
    poses = []
    for t in times_ms:
        n, e = ned_from_geodetic(np.interp(t, tp, lat), np.interp(t, tp, lon), o["lat_deg"], o["lon_deg"])
        p = np.array([float(n), float(e), -np.interp(t, tp, alt)])
        poses.append(CameraPose.from_attitude(np.interp(t, ta, roll), np.interp(t, ta, pitch), np.interp(t, ta, yaw), p, r_bc))
    return poses


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export") / "pan-convoy"
    r = subprocess.run(
        [sys.executable, "-m", "companion.cli", "sim", "export", "pan-convoy", "--seed", "3", "--frames", "60", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stderr
    return out


def test_export_writes_four_files_with_matching_frame_counts(exported: Path) -> None:
    assert {p.name for p in exported.iterdir()} >= {"video.mp4", "gt.csv", "telemetry.tlog", "scenario.json"}
    meta = json.loads((exported / "scenario.json").read_text())
    assert meta["n_frames"] == 60 and meta["seed"] == 3 and meta["scenario"] == "pan-convoy"
    cap = cv2.VideoCapture(str(exported / "video.mp4"))
    n_video = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        assert img.shape == (meta["height_px"], meta["width_px"], 3)
        n_video += 1
    assert n_video == 60
    gt = np.loadtxt(exported / "gt.csv", delimiter=",", ndmin=2)
    assert gt.shape[1] == 9 and gt[:, 0].min() >= 1 and gt[:, 0].max() <= 60
    # gt.csv holds the renderer's boxes for the frames it rendered.
    sim = Simulator(scenarios.build("pan-convoy", seed=3, n_frames=60))
    assert np.array_equal(sim.render(59).truth.xywh_px[sim.render(59).truth.in_view].round(2),
                          gt[gt[:, 0] == 60][:, 2:6][np.argsort(gt[gt[:, 0] == 60][:, 1])])
    msgs = _read_tlog(exported / "telemetry.tlog")
    t_att = np.array([m.time_boot_ms for m in msgs["ATTITUDE"]])
    frame_ms = meta["boot_ms_at_start"] + 1000 * np.arange(60) / meta["fps"]
    # Telemetry covers exactly the video's span, at 50 Hz.
    assert t_att[0] == frame_ms[0] and t_att[-1] == pytest.approx(frame_ms[-1], abs=20)
    assert len(t_att) == pytest.approx(1 + 59 / 25 * 50, abs=1)
    # Record (arrival) times are the sample times plus the configured latency, on the Unix clock.
    lag = np.array([m._timestamp for m in msgs["ATTITUDE"]]) - (meta["start_time_unix_s"] + (t_att - meta["boot_ms_at_start"]) / 1000)
    assert np.allclose(lag, meta["telemetry"]["latency_s"], atol=1e-5)


def test_telemetry_predicts_the_rendered_motion_within_a_pixel(tmp_path: Path) -> None:
    from sitl.export import export_scenario

    sc = scenarios.build("pan-convoy", seed=3, n_frames=120, telemetry=TelemetryConfig.exact(), effects=EffectsConfig.clean())
    export_scenario(sc, tmp_path)
    meta = json.loads((tmp_path / "scenario.json").read_text())
    msgs = _read_tlog(tmp_path / "telemetry.tlog")
    sim = Simulator(sc)
    pairs = [(10, 11), (99, 100), (40, 44), (0, 119)] + [(k, k + 1) for k in range(60, 119, 7)]
    frames_ms = meta["boot_ms_at_start"] + 1000 * np.arange(sc.n_frames) / sc.fps
    poses = _poses_from_tlog(msgs, meta, frames_ms)
    grid = np.stack(np.meshgrid(np.linspace(20, 620, 7), np.linspace(20, 460, 5)), -1).reshape(-1, 2)
    for a, b in pairs:
        h_tel = plane_homography_between(sim.k, poses[a], poses[b])
        err = np.linalg.norm(apply_homography(h_tel, grid) - apply_homography(sim.true_frame_homography(a, b), grid), axis=1)
        assert err.max() < 1.0, f"frames {a}->{b}: {err.max():.2f} px"
    # And in pixels: frame a warped by the telemetry homography matches frame b on the ground
    # as well as the renderer's own homography does (the floor is resampling), and a 1 px
    # error would show.
    a, b = 100, 106
    img_a = sim.render(a, effects=False, vehicles=False, layers=False).image_bgr
    img_b = sim.render(b, effects=False, vehicles=False, layers=False).image_bgr
    inner = (slice(40, 440), slice(40, 600))

    def residual(h: np.ndarray) -> float:
        w = cv2.warpPerspective(img_a, h, (640, 480))
        return float(np.mean(np.abs(w[inner].astype(int) - img_b[inner].astype(int))))

    h_tel = plane_homography_between(sim.k, poses[a], poses[b])
    shifted = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ h_tel
    assert residual(h_tel) == pytest.approx(residual(sim.true_frame_homography(a, b)), abs=0.15)
    assert residual(shifted) > residual(h_tel) + 1.0
    assert residual(np.eye(3)) > 3 * residual(h_tel)


def test_pan_convoy_pans_rapidly_and_the_convoys_pass(convoy: Simulator) -> None:
    centre = np.array([[320.0, 240.0]])
    shifts = [np.linalg.norm(apply_homography(convoy.true_frame_homography(k, k + 1), centre) - centre) for k in range(0, 299)]
    assert max(shifts) > 20  # px per frame at the fastest pan
    sc = convoy.scenario
    east = [v for v in sc.vehicles if v.route_ne_m[0][1] < 0]
    west = [v for v in sc.vehicles if v.route_ne_m[0][1] > 0]
    assert len(east) == len(west) == 4
    from sitl.vehicles import vehicle_state

    e0 = [vehicle_state(v, 0.0).centre_ne_m[1] for v in east]
    w0 = [vehicle_state(v, 0.0).centre_ne_m[1] for v in west]
    e1 = [vehicle_state(v, sc.duration_s).centre_ne_m[1] for v in east]
    w1 = [vehicle_state(v, sc.duration_s).centre_ne_m[1] for v in west]
    assert max(e0) < min(w0) and min(e1) > max(w1)  # they have passed each other


def test_out_of_view_targets_leave_and_return_twice() -> None:
    sim = Simulator(scenarios.build("out-of-view", seed=0))
    ks = range(0, sim.scenario.n_frames, 5)
    inview = np.array([sim.render(k, effects=False).truth.in_view[:2] for k in ks])
    for col in inview.T:
        returns = np.sum(~col[:-1] & col[1:])
        assert col[0] and col[-1] and returns == 2


def test_busy_has_twenty_moving_vehicles_in_view() -> None:
    sim = Simulator(scenarios.build("busy", seed=0))
    t = sim.render(250, effects=False).truth
    assert np.sum(t.in_view & t.moving) >= 20


def test_speed_profile_distance_is_the_integral_of_speed() -> None:
    p = SpeedProfile(((0.0, 10.0), (2.0, 10.0), (4.0, 0.0), (6.0, 0.0), (8.0, 4.0)))
    assert p.distance(2.0) == pytest.approx(20.0)
    assert p.distance(4.0) == pytest.approx(30.0)  # + triangle 2 s x 10 m/s / 2
    assert p.distance(6.0) == pytest.approx(30.0)  # stopped
    assert p.distance(9.0) == pytest.approx(30.0 + 4.0 + 4.0)


@pytest.mark.parametrize(
    "make,field",
    [
        (lambda: EffectsConfig(vignetting=1.5), "vignetting"),
        (lambda: TelemetryConfig(latency_s=-1), "latency_s"),
        (lambda: Mount(pitch_deg=30), "pitch_deg"),
        (lambda: scenarios.build("busy", n_frames=0), "n_frames"),
    ],
)
def test_config_errors_name_the_field(make, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        make()


@pytest.mark.parametrize(
    "args,needle",
    [
        (["sim", "export", "nowhere", "--out", "x"], "invalid choice"),
        (["sim", "export", "busy", "--frames", "0", "--out", "x"], "--frames"),
        (["--source", "sim:nowhere"], "unknown scenario"),
        (["--source", "sim:busy?seed=x"], "seed"),
    ],
)
def test_bad_options_are_one_clear_line(args: list[str], needle: str) -> None:
    r = subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert needle in r.stderr and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_exported_ground_truth_scores_perfectly_against_itself(exported: Path) -> None:
    from bench.score import score_files

    r = score_files(exported / "gt.csv", exported / "gt.csv")
    assert r["format"] == "mot"
    assert (r["mota"], r["idf1"], r["id_switches"]) == (1.0, 1.0, 0)
    gt = np.loadtxt(exported / "gt.csv", delimiter=",", ndmin=2)
    assert r["num_gt_ids"] == len(np.unique(gt[gt[:, 6] == 1][:, 1])) >= 1
