"""The telemetry homography prior against the simulator's true ground-plane homography."""

from __future__ import annotations

import numpy as np
import pytest

from sitl import scenarios
from sitl.render import Simulator
from sitl.telemetry import TelemetryConfig, telemetry_at_frames
from tracking.geometry import apply_homography
from tracking.prior import TelemetryPose, homography_prior, telemetry_prior

GRID = np.stack(np.meshgrid(np.linspace(0, 640, 9), np.linspace(0, 480, 7)), -1).reshape(-1, 2)


def _err_px(h_a: np.ndarray, h_b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(apply_homography(h_a, GRID) - apply_homography(h_b, GRID), axis=1)


@pytest.mark.parametrize("name", ["pan-convoy", "orbit", "occlusion", "out-of-view"])
def test_exact_telemetry_prior_is_the_true_homography(name: str) -> None:
    sc = scenarios.build(name, seed=2, telemetry=TelemetryConfig.exact())
    sim = Simulator(sc)
    tel = telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    for a, b in [(0, 1), (150, 151), (160, 168), (sc.n_frames - 2, sc.n_frames - 1)]:
        h = homography_prior(sim.k, r_bc, tel[a], tel[b])
        assert _err_px(h, sim.true_frame_homography(a, b)).max() < 0.3, (a, b)


def test_noisy_telemetry_prior_is_close_and_rotation_only_is_worse_when_moving() -> None:
    sc = scenarios.build("occlusion", seed=2)  # the UAV flies at 10 m/s, 60 m up
    sim = Simulator(sc)
    tel = telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    full, rot = [], []
    for a in range(0, sc.n_frames - 5, 25):
        b = a + 5
        truth = sim.true_frame_homography(a, b)
        full.append(_err_px(homography_prior(sim.k, r_bc, tel[a], tel[b]), truth).mean())
        no_pos = [TelemetryPose(t.roll_rad, t.pitch_rad, t.yaw_rad) for t in (tel[a], tel[b])]
        rot.append(_err_px(homography_prior(sim.k, r_bc, *no_pos), truth).mean())
    assert np.mean(full) < 3.0
    assert np.mean(rot) > 3 * np.mean(full)  # 2 m of travel in 0.2 s shows at 60 m


@pytest.mark.parametrize("name", ["pan-convoy", "orbit"])
def test_the_prior_maps_the_frames_pixels_to_the_simulators_ground(name: str) -> None:
    sc = scenarios.build(name, seed=2, telemetry=TelemetryConfig.exact())
    sim = Simulator(sc)
    tel = telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    for k in (1, 150, sc.n_frames - 1):
        g = telemetry_prior(sim.k, r_bc, tel[k - 1], tel[k]).ground_from_image
        truth = np.linalg.inv(sim.ground_homography(sim.pose_at(sim.frame_time_s(k))))  # image -> ground
        q = np.column_stack([GRID, np.ones(len(GRID))]) @ g.T
        np.testing.assert_allclose(q[:, :2] / q[:, 2:], apply_homography(truth, GRID), atol=0.02)
        # Pixels on the ground in front of the camera keep a positive third coordinate.
        below = GRID[:, 1] >= 240
        assert np.all(q[below, 2] > 0), k


def test_the_prior_has_no_ground_without_a_position() -> None:
    k = np.array([[554.0, 0, 320], [0, 554.0, 240], [0, 0, 1]])
    from tracking.geometry import rotation_body_from_camera

    r_bc = rotation_body_from_camera(0.0, np.radians(-60), 0.0)
    a, b = TelemetryPose(0.01, -0.02, 0.3), TelemetryPose(0.03, 0.01, 0.45)
    p = telemetry_prior(k, r_bc, a, b)
    assert p.ground_from_image is None and p.confident
    np.testing.assert_allclose(p.H, homography_prior(k, r_bc, a, b))


def test_rotation_only_prior_is_exact_for_a_pure_rotation() -> None:
    k = np.array([[554.0, 0, 320], [0, 554.0, 240], [0, 0, 1]])
    from tracking.geometry import rotation_body_from_camera

    r_bc = rotation_body_from_camera(0.0, np.radians(-60), 0.0)
    a = TelemetryPose(0.01, -0.02, 0.3, 5.0, 7.0, 90.0)
    b = TelemetryPose(0.03, 0.01, 0.45, 5.0, 7.0, 90.0)
    full = homography_prior(k, r_bc, a, b)
    rot = homography_prior(k, r_bc, TelemetryPose(a.roll_rad, a.pitch_rad, a.yaw_rad), TelemetryPose(b.roll_rad, b.pitch_rad, b.yaw_rad))
    assert _err_px(full, rot).max() < 1e-6


@pytest.mark.parametrize(
    "kwargs,field",
    [
        (dict(roll_rad=float("nan"), pitch_rad=0.0, yaw_rad=0.0), "roll_rad"),
        (dict(roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, north_m=1.0), "together"),
        (dict(roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, north_m=1.0, east_m=2.0, alt_m=-3.0), "alt_m"),
    ],
)
def test_bad_telemetry_is_refused_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        TelemetryPose(**kwargs)


def test_pixels_above_the_horizon_do_not_map_to_the_ground() -> None:
    """A camera 50 m up looking 10 degrees below level: its horizon is image row 240 - 554 tan
    10 deg = 142. Rows under it land in front (the same points as ``apply_homography``), rows
    above it behind the camera: flagged, and NaN rather than a point on the ground."""
    from tracking.geometry import apply_homography_in_front, image_to_plane_homography, rotation_body_from_camera
    from tracking.prior import camera_pose

    k = np.array([[554.0, 0, 320], [0, 554.0, 240], [0, 0, 1]])
    pose = camera_pose(TelemetryPose(0.0, 0.0, 0.0, 0.0, 0.0, 50.0), rotation_body_from_camera(0.0, np.radians(-10), 0.0))
    g = image_to_plane_homography(k, pose)
    pts = np.array([[320.0, 400.0], [100.0, 150.0], [320.0, 135.0], [600.0, 20.0]])
    xy, front = apply_homography_in_front(g, pts)
    assert front.tolist() == [True, True, False, False]
    np.testing.assert_allclose(xy[front], apply_homography(g, pts[front]))
    assert np.isnan(xy[~front]).all()
    assert xy[0, 0] > 0 and xy[0, 0] < xy[1, 0]  # north of the camera, the farther row farther
