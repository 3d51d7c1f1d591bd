"""The camera model: round trips, the simulator's ground truth, distortion, gimbal, accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.camera import (
    CameraConfig,
    CameraView,
    GimbalAttitude,
    PoseUncertainty,
    camera_rotation,
    ground_accuracy_m,
    ground_from_pixels,
    locate,
    pixels_from_ground,
    pixels_from_rays,
    rays_from_pixels,
)
from companion.telemetry import quaternion_from_euler
from sitl.flight import uav_state
from sitl.render import Simulator
from sitl.scenarios import build
from tracking.geometry import geodetic_from_ned, ned_from_geodetic, rot_x, rot_y, rotation_body_from_camera, rotation_ned_from_body

CAM = CameraConfig.from_hfov(640, 480, 60.0, mount_pitch_deg=-60.0)
WIDE = CameraConfig.from_hfov(640, 480, 75.0, distortion=(-0.25, 0.06, 0.0012, -0.0008, -0.005), mount_pitch_deg=-50.0)


def _grid(cam: CameraConfig, n: int = 9) -> np.ndarray:
    xs, ys = np.meshgrid(np.linspace(0, cam.width_px - 1, n), np.linspace(0, cam.height_px - 1, n))
    return np.column_stack([xs.ravel(), ys.ravel()])


def _view(cam: CameraConfig, roll: float, pitch: float, yaw: float, height_m: float) -> CameraView:
    return CameraView(camera_rotation(cam, roll, pitch, yaw), 30.46, -86.55, height_m, 20.0)


@pytest.mark.parametrize("cam", [CAM, WIDE], ids=["pinhole", "distorted"])
@pytest.mark.parametrize("att", [(0.0, 0.0, 0.0), (0.05, -0.08, 2.0), (-0.1, 0.04, -3.1)])
def test_pixel_ground_pixel_round_trip(cam: CameraConfig, att: tuple[float, float, float]) -> None:
    view = _view(cam, *att, height_m=100.0)
    px = _grid(cam)
    g = ground_from_pixels(cam, view, px, plane_height_m=1.0)
    assert g.valid.sum() >= 0.6 * len(px)  # most of a 60 deg down-looking image is ground
    back = pixels_from_ground(cam, view, g.north_m[g.valid], g.east_m[g.valid], plane_height_m=1.0)
    assert np.abs(back - px[g.valid]).max() < 1e-6
    # Lat/lon are the flat-earth plane around the camera, inverted exactly.
    n, e = ned_from_geodetic(g.lat_deg[g.valid], g.lon_deg[g.valid], view.lat_deg, view.lon_deg)
    assert np.abs(n - g.north_m[g.valid]).max() < 1e-6 and np.abs(e - g.east_m[g.valid]).max() < 1e-6


def test_rays_above_the_horizon_miss() -> None:
    level = CameraConfig.from_hfov(640, 480, 60.0, mount_pitch_deg=0.0)  # looking at the horizon
    g = ground_from_pixels(level, _view(level, 0, 0, 0, 50.0), np.array([[320.0, 10.0], [320.0, 470.0]]))
    assert list(g.valid) == [False, True] and math.isnan(g.lat_deg[0])
    assert locate(level, _view(level, 0, 0, 0, 50.0), (320.0, 10.0)) is None


def test_distortion_round_trip_over_the_whole_image() -> None:
    px = _grid(WIDE, 15)
    rays = rays_from_pixels(WIDE, px)
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0)
    assert np.abs(pixels_from_rays(WIDE, rays) - px).max() < 1e-6
    # The distortion matters: a pinhole model is pixels off in the corners.
    pin = CameraConfig(640, 480, WIDE.fx_px, WIDE.fy_px, WIDE.cx_px, WIDE.cy_px)
    assert np.abs(pixels_from_rays(pin, rays) - px).max() > 20.0


def test_simulated_vehicles_are_located_within_a_metre_at_100_m() -> None:
    """The image centre of each simulated car, projected with exact telemetry, lands on the car."""
    sc = build("pan-convoy", seed=3)
    sim = Simulator(sc)
    m = sc.flight.mount
    cam = CameraConfig.from_hfov(sc.width_px, sc.height_px, sc.hfov_deg, mount_roll_deg=m.roll_deg, mount_pitch_deg=m.pitch_deg, mount_yaw_deg=m.yaw_deg)
    checked = []
    for k in (100, 130, 160):
        t = k / sc.fps
        s = uav_state(sc.flight, t)
        assert -s.position_ned_m[2] == pytest.approx(100.0)
        lat, lon = geodetic_from_ned(s.position_ned_m[0], s.position_ned_m[1], sc.lat0_deg, sc.lon0_deg)
        view = CameraView(camera_rotation(cam, s.roll_rad, s.pitch_rad, s.yaw_rad), float(lat), float(lon), -float(s.position_ned_m[2]), sc.ground_amsl_m)
        _, truth = sim.render_view(t, sim.pose_at(t))
        for i, spec in enumerate(sc.vehicles):
            x, y, w, h = truth.xywh_px[i]
            whole = truth.visibility[i] > 0.95 and x > 1 and y > 1 and x + w < sc.width_px - 1 and y + h < sc.height_px - 1
            if not whole:
                continue
            fix = locate(cam, view, (x + w / 2, y + h / 2), plane_height_m=spec.height_m / 2)
            n, e = ned_from_geodetic(fix.lat_deg, fix.lon_deg, sc.lat0_deg, sc.lon0_deg)
            err = math.hypot(n - truth.centre_ne_m[i, 0], e - truth.centre_ne_m[i, 1])
            checked.append(err)
            assert fix.alt_amsl_m == pytest.approx(sc.ground_amsl_m + spec.height_m / 2)
            assert 100.0 < fix.range_m < 250.0
    assert len(checked) >= 5, checked
    assert max(checked) < 1.0, checked


def test_gimbal_attitude_replaces_the_mount() -> None:
    fixed = CameraConfig.from_hfov(640, 480, 60.0, mount_pitch_deg=-90.0)
    yaw = 0.7
    # A gimbal looking straight down, yaw relative to the vehicle: the vehicle's roll and pitch do not matter.
    down = GimbalAttitude(tuple(quaternion_from_euler(0.0, -math.pi / 2 + 1e-9, 0.0)), flags=32)
    r = camera_rotation(fixed, 0.2, -0.1, yaw, down)
    assert np.allclose(r, camera_rotation(fixed, 0.0, 0.0, yaw), atol=1e-6)
    # Yaw in the earth frame ignores the vehicle's heading; legacy YAW_LOCK means the same.
    north = GimbalAttitude(tuple(quaternion_from_euler(0.0, -0.5, 0.0)), flags=64)
    assert np.allclose(camera_rotation(fixed, 0.0, 0.0, yaw, north), rotation_body_from_camera(0.0, -0.5, 0.0), atol=1e-9)
    assert np.allclose(camera_rotation(fixed, 0.0, 0.0, yaw, GimbalAttitude(north.q_wxyz, flags=16)), rotation_body_from_camera(0.0, -0.5, 0.0), atol=1e-9)
    # Without a gimbal: the fixed mount on the moving body.
    assert np.allclose(camera_rotation(fixed, 0.2, -0.1, yaw), rotation_ned_from_body(0.2, -0.1, yaw) @ fixed.r_body_from_cam())
    with pytest.raises(ValueError, match="unit quaternion"):
        GimbalAttitude((2.0, 0.0, 0.0, 0.0))


def test_accuracy_model_matches_monte_carlo() -> None:
    """Attitude and altitude noise pushed through the projection spread as the model says."""
    rng = np.random.default_rng(5)
    view = _view(CAM, 0.0, 0.0, 0.4, 100.0)
    pts = np.array([[320.0, 240.0], [100.0, 60.0], [600.0, 400.0]])
    unc = PoseUncertainty(attitude_rad=0.005, altitude_m=1.0, position_m=0.0, pixel_px=0.0)
    g0 = ground_from_pixels(CAM, view, pts)
    predicted = ground_accuracy_m(CAM, view, g0.ray_ned, unc)
    errs = []
    for _ in range(3000):
        d = rng.normal(0, unc.attitude_rad, 3)
        r = rot_x(d[0]) @ rot_y(d[1]) @ rotation_ned_from_body(0, 0, d[2]) @ view.r_ned_from_cam
        v = CameraView(r, view.lat_deg, view.lon_deg, view.height_agl_m + rng.normal(0, unc.altitude_m))
        g = ground_from_pixels(CAM, v, pts)
        errs.append(np.hypot(g.north_m - g0.north_m, g.east_m - g0.east_m))
    rms = np.sqrt(np.mean(np.square(errs), axis=0))
    assert np.all(np.abs(rms / predicted - 1.0) < 0.15), (rms, predicted)
    # Position error adds in quadrature; pixel error acts as angle.
    more = ground_accuracy_m(CAM, view, g0.ray_ned, PoseUncertainty(0.005, 1.0, 2.0, 0.0))
    assert np.allclose(more, np.hypot(predicted, 2.0))


def test_config_validation_names_the_field() -> None:
    for kw, field in [(dict(fx_px=-1.0), "fx_px"), (dict(cx_px=700.0), "cx_px"), (dict(distortion=(0.1, 0.2)), "distortion"),
                      (dict(mount_pitch_deg=-120.0), "mount_pitch_deg"), (dict(distortion=(math.nan, 0, 0, 0)), "distortion")]:
        base = dict(width_px=640, height_px=480, fx_px=500.0, fy_px=500.0, cx_px=320.0, cy_px=240.0)
        base.update(kw)
        with pytest.raises(ValueError, match=f"CameraConfig.{field}"):
            CameraConfig(**base)
    with pytest.raises(ValueError, match="height_agl_m"):
        CameraView(np.eye(3), 30.0, -86.0, 0.0)
    half = CAM.scaled(320, 240)
    assert (half.fx_px, half.cx_px, half.cy_px) == pytest.approx((CAM.fx_px / 2, 160.0, 120.0))
