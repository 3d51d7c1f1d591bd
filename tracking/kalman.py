"""Constant-velocity Kalman filter on a target's centroid, built from the real dt (paper §4.2).

State ``x = (x, y, vx, vy)`` in px and px/s of the current image; measurement: a detection's
centroid, and (``KalmanConfig.flow_var``) its corners' mean residual flow over the frame
interval as the velocity: how the vehicle moves against the ground, which its blob's centroid
shows only while the same part of it is seen (not as it enters an occluder, splits into
fragments or merges with a neighbour). The filtering itself is filterpy's
(``predict``/``update``, ``KalmanFilter``); this module only builds the model and moves states
between images.

Process noise. The paper adds variance 0.5 per frame to every state component. To make that
independent of the frame rate, position and velocity each get continuous white noise whose
strength adds ``process_var`` per ``noise_period_s`` (px^2, and (px/period)^2 for velocity), and
the model is discretised exactly: ``Q(dt) = q_p·dt`` on position plus filterpy's
``Q_continuous_white_noise`` for the velocity noise (which also reaches position, ``dt^3/3`` and
cross terms ``dt^2/2``). Exact discretisation makes two half steps equal one full step; at
``dt = noise_period_s`` the velocity variance is the paper's 0.5 and the position's 0.5 + 0.5/3.

Initial covariance. The paper's P0 = 0 says "the initial velocity 0 is exact". Measured with
the default noise on a target at constant speed (``tests/test_kalman.py::test_p0_finding``):
the first correction still takes 57% of the position innovation (Q alone builds P) and starts
the velocity through Q's cross terms; velocity is within 10% after 3 corrections (2 with a large
P0), and the second prediction lags by 1.2 frames of motion instead of 0.5 (the first lags a
full frame in every case: the velocity starts at 0). So P0 = 0 is sensible for the slow
vehicles of VIVID; it lowers the fastest speed that stays "Object" at TH = 0.7 from 0.3 to
0.25 box widths per frame. Raise ``initial_var`` for fast movers.

Camera motion. Before predicting, a state is carried into the new image with the frame-to-frame
homography: the position through H; velocity and covariance through H's Jacobian ``J`` at the
position (``x' = H(p)``, ``v' = J v``, ``P' = T P Tᵀ`` with ``T = diag(J, J)``). This is the
first-order (EKF-style) transfer, exact for affine H and good to the size of a box otherwise;
the box size is scaled by the column norms of ``J``.
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update

from tracking.geometry import apply_homography, shift_to_contain
from tracking.track_config import KalmanConfig

__all__ = [
    "MEASUREMENT",
    "transition",
    "process_noise",
    "initial_covariance",
    "measurement_noise",
    "flow_noise",
    "joint_noise",
    "homography_jacobian",
    "carry_state",
    "carry_with_jacobian",
    "carry_size",
    "smooth_size",
    "predict",
    "correct",
    "BoxFilter",
]

MEASUREMENT = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])  # z = centroid
_JOINT_MEASUREMENT = np.eye(4)  # z = centroid and velocity


def transition(dt_s: float) -> np.ndarray:
    """Constant-velocity F for a step of ``dt_s`` seconds."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt_s
    return f


def process_noise(dt_s: float, config: KalmanConfig) -> np.ndarray:
    """Exactly discretised Q(dt) of white noise on position and velocity (see module doc)."""
    tau, q = config.noise_period_s, config.process_var
    q_pos, q_vel = q / tau, q / tau**3  # spectral densities: px^2/s and (px/s)^2/s
    qm = Q_continuous_white_noise(dim=2, dt=dt_s, spectral_density=q_vel, block_size=2, order_by_dim=False)
    return qm + np.diag([q_pos * dt_s, q_pos * dt_s, 0.0, 0.0])


def initial_covariance(config: KalmanConfig) -> np.ndarray:
    """P0 = ``initial_var`` in px^2 and (px/period)^2."""
    tau = config.noise_period_s
    return config.initial_var * np.diag([1.0, 1.0, tau**-2, tau**-2])


def measurement_noise(config: KalmanConfig) -> np.ndarray:
    return config.measurement_var_px2 * np.eye(2)


def _map_and_jacobian(h: np.ndarray, p_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``H(p)`` and the 2x2 derivative of ``p -> H(p)`` at ``p``, from one mapping of ``p``."""
    h = np.asarray(h, float)
    p = np.asarray(p_xy, float).reshape(2)
    w = h[2, :2] @ p + h[2, 2]
    q = apply_homography(h, p[None])[0]
    return q, (h[:2, :2] - np.outer(q, h[2, :2])) / w


def homography_jacobian(h: np.ndarray, p_xy: np.ndarray) -> np.ndarray:
    """2x2 derivative of ``p -> H(p)`` at ``p``: ``(A - H(p) gᵀ) / w`` with ``H = [[A, t], [gᵀ, 1]]``."""
    return _map_and_jacobian(h, p_xy)[1]


def carry_with_jacobian(x: np.ndarray, p: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`carry_state` plus the derivative it used (a track's box size and other
    velocities are carried with the same one: mapping the centroid once serves them all)."""
    q, j = _map_and_jacobian(h, x[:2])
    t = np.zeros((4, 4))
    t[:2, :2] = t[2:, 2:] = j
    return np.concatenate([q, j @ x[2:]]), t @ p @ t.T, j


def carry_state(x: np.ndarray, p: np.ndarray, h: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """State and covariance in the previous image -> the same in the image ``h`` maps to."""
    x = np.asarray(x, float).reshape(4)
    p = np.asarray(p, float)
    if h is None:
        return x.copy(), p.copy()
    x_new, p_new, _ = carry_with_jacobian(x, p, h)
    return x_new, p_new


def carry_size(wh_px: np.ndarray, h: np.ndarray | None, p_xy: np.ndarray) -> np.ndarray:
    """Box size scaled by how much ``h`` stretches each image axis at ``p_xy``."""
    wh = np.asarray(wh_px, float).reshape(2)
    return wh.copy() if h is None else wh * np.linalg.norm(homography_jacobian(h, p_xy), axis=0)


def smooth_size(wh_px: np.ndarray, measured_wh_px: np.ndarray, alpha: float) -> np.ndarray:
    """Exponential smoothing: a DBSCAN box's size jumps with the corners that happen to be found."""
    return (1.0 - alpha) * np.asarray(wh_px, float) + alpha * np.asarray(measured_wh_px, float)


def predict(x: np.ndarray, p: np.ndarray, dt_s: float, config: KalmanConfig) -> tuple[np.ndarray, np.ndarray]:
    """Pure predict by ``dt_s`` seconds (filterpy's)."""
    return kf_predict(np.asarray(x, float), np.asarray(p, float), transition(dt_s), process_noise(dt_s, config))


def flow_noise(config: KalmanConfig) -> np.ndarray:
    """R of a velocity measured by residual flow, in (px/s)^2 (``flow_var`` is per period)."""
    if config.flow_var is None:
        raise ValueError("KalmanConfig.flow_var is None: velocity is not measured")
    return config.flow_var / config.noise_period_s**2 * np.eye(2)


def correct(x: np.ndarray, p: np.ndarray, z_xy: np.ndarray, config: KalmanConfig,
            z_v_px_s: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pure correction with a measured centroid, and the velocity too when ``z_v_px_s`` is
    given (filterpy's Joseph-form update)."""
    x, p = np.asarray(x, float), np.asarray(p, float)
    if z_v_px_s is None:
        return kf_update(x, p, np.asarray(z_xy, float).reshape(2), measurement_noise(config), MEASUREMENT)
    z = np.concatenate([np.asarray(z_xy, float).reshape(2), np.asarray(z_v_px_s, float).reshape(2)])
    return kf_update(x, p, z, joint_noise(config), _JOINT_MEASUREMENT)


def joint_noise(config: KalmanConfig) -> np.ndarray:
    """R of a centroid and a flow velocity measured together: their noises are independent."""
    r = np.zeros((4, 4))
    r[:2, :2], r[2:, 2:] = measurement_noise(config), flow_noise(config)
    return r


class BoxFilter:
    """One target: a filterpy ``KalmanFilter`` on the centroid plus the smoothed box size."""

    def __init__(self, xywh_px: np.ndarray, config: KalmanConfig) -> None:
        b = np.asarray(xywh_px, float).reshape(4)
        self.config = config
        self.kf = KalmanFilter(dim_x=4, dim_z=2)
        self.kf.x = np.array([b[0] + b[2] / 2, b[1] + b[3] / 2, 0.0, 0.0])
        self.kf.P = initial_covariance(config)
        self.kf.H = MEASUREMENT.copy()
        self.kf.R = measurement_noise(config)
        self._r_joint = None if config.flow_var is None else joint_noise(config)  # built once, not per frame
        self._step: tuple[float, np.ndarray, np.ndarray] | None = None  # (dt_s, F, Q) of the last predict
        self.wh_px = b[2:].copy()

    @property
    def xywh_px(self) -> np.ndarray:
        c = self.kf.x[:2]
        return np.concatenate([c - self.wh_px / 2, self.wh_px])

    @property
    def velocity_px_s(self) -> np.ndarray:
        return self.kf.x[2:].copy()

    def carry(self, h: np.ndarray | None) -> np.ndarray | None:
        """Move into the next image's coordinates (None: no motion estimate, stay put). Returns
        ``h``'s 2x2 derivative at the old centroid (None without ``h``): what carries any other
        image velocity of this target the same way."""
        if h is None:
            return None
        self.kf.x, self.kf.P, j = carry_with_jacobian(np.asarray(self.kf.x, float).reshape(4), np.asarray(self.kf.P, float), h)
        self.wh_px = self.wh_px * np.linalg.norm(j, axis=0)  # carry_size, with this derivative
        return j

    def predict(self, dt_s: float) -> None:
        # F and Q depend on dt alone, which a steady source repeats: built again only when it
        # changes (Q costs more than the prediction itself).
        if self._step is None or self._step[0] != dt_s:
            self._step = (dt_s, transition(dt_s), process_noise(dt_s, self.config))
        self.kf.predict(F=self._step[1], Q=self._step[2])

    def correct(self, xywh_px: np.ndarray, update_size: bool = True, velocity_px_s: np.ndarray | None = None) -> None:
        """Correct the centroid from a box; its size too unless it is only a fragment; and the
        velocity from a measured one (a blob's residual flow) when given, finite and
        ``flow_var`` is set."""
        b = np.asarray(xywh_px, float).reshape(4)
        c = b[:2] + b[2:] / 2
        if velocity_px_s is not None and self._r_joint is not None and np.isfinite(velocity_px_s).all():
            self.kf.update(np.concatenate([c, np.asarray(velocity_px_s, float).reshape(2)]), R=self._r_joint,
                           H=_JOINT_MEASUREMENT)
        else:
            self.kf.update(c)
        if update_size:
            self.wh_px = smooth_size(self.wh_px, b[2:], self.config.size_alpha)

    def correct_resized(self, blob_xywh_px: np.ndarray, velocity_px_s: np.ndarray | None = None) -> None:
        """Correct from a blob taken as the target resized: the size moves by ``size_alpha``
        toward the blob's, and the centroid is measured where a box of that new size, moved as
        little as it must, holds the blob or lies within it (not at the blob's centre, which a
        part of the car at one end, or the car with its shadow, would pull off it)."""
        b = np.asarray(blob_xywh_px, float).reshape(4)
        wh = smooth_size(self.wh_px, b[2:], self.config.size_alpha)
        c = self.xywh_px[:2] + self.wh_px / 2
        self.correct(shift_to_contain(np.concatenate([c - wh / 2, wh]), b), update_size=False, velocity_px_s=velocity_px_s)
        self.wh_px = wh
