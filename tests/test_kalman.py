"""The constant-velocity model built from dt, its camera-motion carry, and the P0 finding."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking.geometry import apply_homography
from tracking.kalman import (BoxFilter, carry_size, carry_state, correct, flow_noise, homography_jacobian,
                             initial_covariance, predict, process_noise, smooth_size, transition)
from tracking.track_config import KalmanConfig

UNIT = KalmanConfig(process_var=0.5, measurement_var_px2=0.5, initial_var=1.0, noise_period_s=1.0)


def test_predict_and_correct_by_hand() -> None:
    x0, p0 = np.array([10.0, 20.0, 2.0, -1.0]), initial_covariance(UNIT)  # P0 = I
    x, p = predict(x0, p0, 1.0, UNIT)
    # x = F x0 = (12, 19, 2, -1). Per axis F P0 Fᵀ = [[2, 1], [1, 1]];
    # Q = [[q + q/3, q/2], [q/2, q]] = [[2/3, 1/4], [1/4, 1/2]]  ->  P⁻ = [[8/3, 5/4], [5/4, 3/2]].
    np.testing.assert_allclose(x, [12, 19, 2, -1])
    axis = np.array([[8 / 3, 5 / 4], [5 / 4, 3 / 2]])
    np.testing.assert_allclose(p[np.ix_([0, 2], [0, 2])], axis)
    np.testing.assert_allclose(p[np.ix_([1, 3], [1, 3])], axis)
    assert p[0, 1] == p[0, 3] == p[2, 1] == 0
    x, p = correct(x, p, np.array([13.0, 19.0]), UNIT)
    # Innovation (1, 0); S = 8/3 + 1/2 = 19/6; K = (8/3, 5/4) / S = (16/19, 15/38) on the x axis.
    np.testing.assert_allclose(x, [12 + 16 / 19, 19, 2 + 15 / 38, -1])
    # P⁺ = (I - K H) P⁻: 8/3·3/19 = 8/19, 5/4·3/19 = 15/76, 3/2 - 15/38·5/4 = 153/152.
    np.testing.assert_allclose(p[np.ix_([0, 2], [0, 2])], [[8 / 19, 15 / 76], [15 / 76, 153 / 152]])


def test_correct_with_a_measured_velocity_by_hand() -> None:
    cfg = KalmanConfig(process_var=0.5, measurement_var_px2=0.5, initial_var=1.0, noise_period_s=1.0, flow_var=0.25)
    x = np.array([10.0, 20.0, 2.0, -1.0])
    p = np.diag([2.0, 2.0, 1.0, 1.0])
    x1, p1 = correct(x, p, np.array([11.0, 20.0]), cfg, z_v_px_s=np.array([3.0, -1.0]))
    # P is diagonal and so are R and H: each component is a scalar update,
    # gain P / (P + R): position 2 / 2.5 = 0.8, velocity 1 / 1.25 = 0.8.
    np.testing.assert_allclose(x1, [10.8, 20.0, 2.8, -1.0])
    np.testing.assert_allclose(np.diag(p1), [0.4, 0.4, 0.2, 0.2])
    # Without it only the centroid is measured: the velocity is unchanged (no cross terms in P).
    x2, _ = correct(x, p, np.array([11.0, 20.0]), cfg)
    np.testing.assert_allclose(x2, [10.8, 20.0, 2.0, -1.0])
    # flow_var is per noise period, like the other variances: (px/frame)^2 -> (px/s)^2.
    np.testing.assert_allclose(flow_noise(KalmanConfig(flow_var=0.25, noise_period_s=0.1)), 25.0 * np.eye(2))
    with pytest.raises(ValueError, match="flow_var"):
        flow_noise(KalmanConfig(flow_var=None))


def _enter_occluder(flow_var: float | None) -> tuple[float, float]:
    """A car 40 px long at 3 px/frame drives under an occluder: its blob is the visible rear,
    whose centroid moves at half the car's speed while the front disappears, and its corners'
    flow says 3 px/frame throughout. Returns the velocity learnt (px/frame) as the car vanishes,
    and how far ahead of the car's centre the filter's prediction is 10 frames later (px)."""
    dt, speed = 1.0 / 30.0, 3.0
    f = BoxFilter(np.array([0.0, 90.0, 40.0, 20.0]), KalmanConfig(flow_var=flow_var))
    rear = 0.0
    for k in range(1, 40):
        rear += speed
        front = min(rear + 40.0, 100.0)  # the occluder starts at x = 100
        f.predict(dt)
        f.correct(np.array([rear, 90.0, front - rear, 20.0]), update_size=False,
                  velocity_px_s=np.array([speed / dt, 0.0]))
        if front - rear < 10.0:
            break
    v = f.kf.x[2] * dt
    for _ in range(10):
        rear += speed
        f.predict(dt)
    return v, f.kf.x[0] - (rear + 20.0)


def test_measured_flow_keeps_the_velocity_of_a_car_entering_an_occluder() -> None:
    v_flow, ahead_flow = _enter_occluder(0.25)
    v_centroid, ahead_centroid = _enter_occluder(None)
    assert v_flow == pytest.approx(3.0, rel=0.1)
    assert v_centroid < 2.0  # the centroid alone learns the shrinking blob's speed
    # Predicted where the car is going: behind its centre by the blob's offset (half the hidden
    # part), not 30 px behind as well.
    assert abs(ahead_flow) < 20.0 < abs(ahead_centroid)


def test_box_filter_agrees_with_the_pure_functions() -> None:
    cfg, h = KalmanConfig(initial_var=2.0), np.array([[1.01, 0.02, 3.0], [-0.01, 0.99, -2.0], [1e-5, 2e-5, 1.0]])
    f = BoxFilter(np.array([90.0, 40.0, 20.0, 10.0]), cfg)
    x, p = np.array([100.0, 45.0, 0.0, 0.0]), initial_covariance(cfg)
    for k, dt in enumerate([0.03, 0.05, 0.033, 0.1]):
        f.carry(h)
        x, p = carry_state(x, p, h)
        f.predict(dt)
        x, p = predict(x, p, dt, cfg)
        z = np.array([100.0 + 5 * k, 44.0 - k])
        v = None if k % 2 else np.array([150.0, -30.0])  # a blob's flow on every other frame
        f.correct(np.concatenate([z - 5, [10.0, 10.0]]), velocity_px_s=v)
        x, p = correct(x, p, z, cfg, z_v_px_s=v)
        np.testing.assert_allclose(f.kf.x, x, atol=1e-9)
        np.testing.assert_allclose(f.kf.P, p, atol=1e-9)
    assert abs(x[2]) > 1.0  # the measured velocities did move it


def test_two_half_steps_equal_one_step() -> None:
    cfg = KalmanConfig(initial_var=3.0)
    x0, p0 = np.array([5.0, 7.0, 30.0, -60.0]), initial_covariance(cfg)
    one = predict(x0, p0, 0.1, cfg)
    two = predict(*predict(x0, p0, 0.05, cfg), 0.05, cfg)
    np.testing.assert_allclose(one[0], [8.0, 1.0, 30.0, -60.0])
    np.testing.assert_allclose(two[0], one[0])
    np.testing.assert_allclose(two[1], one[1], rtol=1e-12)  # exact discretisation composes
    assert np.all(np.diag(process_noise(0.1, cfg)) > np.diag(process_noise(0.05, cfg)))
    np.testing.assert_allclose(transition(0.0), np.eye(4))
    np.testing.assert_allclose(process_noise(0.0, cfg), 0.0)


def test_paper_noise_at_the_paper_frame_rate() -> None:
    """At dt = one paper frame, in px/frame units, Q's velocity variance is exactly the paper's 0.5."""
    cfg = KalmanConfig()
    q = process_noise(cfg.noise_period_s, cfg)
    to_frames = np.diag([1, 1, cfg.noise_period_s, cfg.noise_period_s])
    np.testing.assert_allclose(np.diag(to_frames @ q @ to_frames), [0.5 + 0.5 / 3] * 2 + [0.5] * 2)


def test_carry_through_a_translation_shifts_position_and_keeps_velocity() -> None:
    h = np.array([[1.0, 0.0, -7.0], [0.0, 1.0, 4.0], [0.0, 0.0, 1.0]])
    x, p = np.array([50.0, 60.0, 12.0, -3.0]), initial_covariance(KalmanConfig(initial_var=1.0)) + 0.1
    x2, p2 = carry_state(x, p, h)
    np.testing.assert_allclose(x2, [43.0, 64.0, 12.0, -3.0])
    np.testing.assert_allclose(p2, p)
    np.testing.assert_allclose(carry_size([20.0, 10.0], h, x[:2]), [20.0, 10.0])
    f = BoxFilter(np.array([40.0, 55.0, 20.0, 10.0]), KalmanConfig())
    f.carry(h)
    np.testing.assert_allclose(f.xywh_px, [33.0, 59.0, 20.0, 10.0])
    assert carry_state(x, p, None)[0].tolist() == x.tolist()


def test_carry_through_a_zoom_scales_everything() -> None:
    h = np.diag([2.0, 2.0, 1.0])
    x, p = carry_state(np.array([10.0, 5.0, 1.0, 2.0]), np.eye(4), h)
    np.testing.assert_allclose(x, [20.0, 10.0, 2.0, 4.0])
    np.testing.assert_allclose(p, 4 * np.eye(4))
    np.testing.assert_allclose(carry_size([8.0, 6.0], h, [10.0, 5.0]), [16.0, 12.0])


def test_jacobian_matches_finite_differences() -> None:
    h = np.array([[0.9, 0.1, 5.0], [-0.05, 1.1, -3.0], [2e-4, -1e-4, 1.0]])
    p, eps = np.array([300.0, 200.0]), 1e-4
    num = np.column_stack([(apply_homography(h, [p + e]) - apply_homography(h, [p - e]))[0] / (2 * eps)
                           for e in (np.array([eps, 0.0]), np.array([0.0, eps]))])
    np.testing.assert_allclose(homography_jacobian(h, p), num, rtol=1e-6)


def test_size_smoothing() -> None:
    np.testing.assert_allclose(smooth_size([20.0, 10.0], [30.0, 10.0], 0.3), [23.0, 10.0])
    f = BoxFilter(np.array([0.0, 0.0, 20.0, 10.0]), KalmanConfig(size_alpha=0.5))
    f.correct(np.array([0.0, 0.0, 10.0, 10.0]), update_size=False)
    np.testing.assert_allclose(f.wh_px, [20.0, 10.0])
    f.correct(np.array([0.0, 0.0, 10.0, 20.0]))
    np.testing.assert_allclose(f.wh_px, [15.0, 15.0])


def _follow(initial_var: float, speed_px_frame: float = 3.0) -> tuple[int, list[float]]:
    """Corrections until the velocity is within 10%, and each prediction's lag in frames of motion."""
    cfg = KalmanConfig(initial_var=initial_var)
    dt, pos = cfg.noise_period_s, 100.0
    f = BoxFilter(np.array([pos - 10, 90.0, 20.0, 20.0]), cfg)
    lags, ratio = [], []
    for _ in range(12):
        f.predict(dt)
        pos += speed_px_frame
        lags.append((pos - f.kf.x[0]) / speed_px_frame)
        f.correct(np.array([pos - 10, 90.0, 20.0, 20.0]))
        ratio.append(f.kf.x[2] * dt / speed_px_frame)
    return next(k + 1 for k, r in enumerate(ratio) if abs(r - 1) < 0.1), lags


def test_p0_finding() -> None:
    """The numbers quoted in tracking/kalman.py: P0 = 0 learns velocity one correction later."""
    n_paper, lag_paper = _follow(0.0)
    n_wide, lag_wide = _follow(1e4)
    assert (n_paper, n_wide) == (3, 2)
    assert lag_paper[0] == pytest.approx(1.0) and lag_wide[0] == pytest.approx(1.0)
    assert lag_paper[1] == pytest.approx(1.21, abs=0.01) and lag_wide[1] == pytest.approx(0.5, abs=0.01)
    assert max(abs(v) for v in lag_paper[5:]) < 0.05  # both converge to no lag
    p = initial_covariance(KalmanConfig())
    _, p1 = predict(np.zeros(4), p, KalmanConfig().noise_period_s, KalmanConfig())
    gain = p1[0, 0] / (p1[0, 0] + 0.5)
    assert gain == pytest.approx(4 / 7)  # the first correction is not ignored: Q alone builds P


@pytest.mark.parametrize("field, value, allowed", [
    ("process_var", 0.0, "> 0"), ("measurement_var_px2", float("nan"), "> 0"),
    ("initial_var", -1.0, ">= 0"), ("noise_period_s", 0, "> 0"), ("size_alpha", 1.5, "(0, 1]"),
    ("flow_var", 0.0, "> 0"), ("flow_var", float("inf"), "> 0"),
])
def test_config_errors_name_the_field(field: str, value: float, allowed: str) -> None:
    with pytest.raises(ValueError, match=rf"KalmanConfig\.{field} must be .*{re.escape(allowed)}.*got"):
        KalmanConfig(**{field: value})


step = st.tuples(
    st.floats(0.0, 0.5),  # dt_s
    st.tuples(st.floats(-20, 20), st.floats(-20, 20)),  # camera shift px
    st.floats(0.9, 1.1),  # zoom
    st.floats(-0.1, 0.1),  # rotation rad
    st.one_of(st.none(), st.tuples(st.floats(0, 640), st.floats(0, 480))),  # measurement or none
)


@settings(max_examples=100, deadline=None)
@given(st.lists(step, min_size=1, max_size=25), st.floats(0.0, 100.0))
def test_covariance_stays_symmetric_psd(steps: list, initial_var: float) -> None:
    cfg = KalmanConfig(initial_var=initial_var)
    f = BoxFilter(np.array([300.0, 200.0, 20.0, 20.0]), cfg)
    for dt, (tx, ty), s, a, z in steps:
        c, sn = s * np.cos(a), s * np.sin(a)
        f.carry(np.array([[c, -sn, tx], [sn, c, ty], [1e-5, -1e-5, 1.0]]))
        f.predict(dt)
        if z is not None:
            f.correct(np.array([z[0], z[1], 20.0, 20.0]))
        p = f.kf.P
        np.testing.assert_allclose(p, p.T, atol=1e-9 * max(1.0, np.abs(p).max()))
        assert np.linalg.eigvalsh((p + p.T) / 2).min() >= -1e-9 * max(1.0, np.abs(p).max())
