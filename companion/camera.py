"""The camera model: pixels to rays to ground points to latitude/longitude, and back. Pure.

Conventions are :mod:`tracking.geometry`'s: local NED, MAVLink Euler angles for the vehicle,
OpenCV camera axes (x right, y down, z along the optical axis), a mount given as gimbal angles
relative to the body (pitch -90 deg looks straight down, image top towards the nose).

Where the camera points comes from one of two places:

* a fixed mount: ``R_ned_from_cam = R_ned_from_body(attitude) @ R_body_from_cam(mount)``;
* a gimbal that reports GIMBAL_DEVICE_ATTITUDE_STATUS: its quaternion gives the gimbal's FRD
  axes in the earth frame (``YAW_IN_EARTH_FRAME`` / legacy ``YAW_LOCK``) or in the earth frame
  turned by the vehicle's yaw (``YAW_IN_VEHICLE_FRAME``, the default); roll and pitch are always
  relative to the horizon, so the vehicle's own roll and pitch do not enter.

The ground is flat at the height above ground the autopilot reports (``relative_alt``); a
target point is intersected with the plane ``plane_height_m`` above it (half a car's height
puts a box centre where the car is). Lat/lon come from the flat-earth tangent plane at the
camera (:func:`tracking.geometry.geodetic_from_ned`), centimetre-accurate over a few km.

Accuracy model (:func:`ground_accuracy_m`), one sigma, independent errors added in quadrature.
A ray at off-nadir angle ``θ`` from height ``h`` meets the ground at range ``h·tanθ`` and slant
distance ``L = h/cosθ``. An angular error ``σ_a`` (attitude, mount alignment and the target's
pixel error ``σ_px/f`` together) moves the point by ``L·σ_a`` across the line of sight and by
``L·σ_a/cosθ = h·σ_a/cos²θ`` along it (the ray grazes the ground); an altitude error ``σ_h``
moves it along the line of sight by ``σ_h·tanθ``; the autopilot's horizontal position error
``σ_p`` adds as is. ``h_acc = sqrt(along² + across² + σ_p²)``. Not modelled: terrain that is
not flat, lens calibration error, time misalignment (a moving camera's attitude at the wrong
instant); keep ``σ_a`` honest for them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from tracking.geometry import (
    CameraPose,
    geodetic_from_ned,
    intrinsic_matrix,
    rot_z,
    rotation_body_from_camera,
    rotation_ned_from_body,
)

__all__ = [
    "CameraConfig",
    "PoseUncertainty",
    "GimbalAttitude",
    "CameraView",
    "GroundProjection",
    "GroundFix",
    "rotation_from_quaternion",
    "camera_rotation",
    "rays_from_pixels",
    "pixels_from_rays",
    "ground_from_pixels",
    "pixels_from_ground",
    "ground_accuracy_m",
    "locate",
]

# Gimbal (FRD) axes → OpenCV camera axes: what rotation_body_from_camera(0, 0, 0) is.
_GIMBAL_FROM_CAM = rotation_body_from_camera(0.0, 0.0, 0.0)
_YAW_IN_VEHICLE_FRAME, _YAW_IN_EARTH_FRAME, _YAW_LOCK = 32, 64, 16  # GIMBAL_DEVICE_FLAGS
_DISTORTION_LENGTHS = (4, 5, 8, 12, 14)  # what OpenCV accepts
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)


def _finite(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _require(owner: str, name: str, value: object, ok: bool, allowed: str) -> None:
    if not ok:
        raise ValueError(f"{owner}.{name} must be {allowed}, got {value!r}")


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Intrinsics (pixels), OpenCV distortion and the mount; validated on construction.

    ``distortion`` is OpenCV's ``(k1, k2, p1, p2[, k3[, ...]])``; all zeros is a pinhole.
    The mount angles are used when no gimbal reports its attitude.
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    mount_roll_deg: float = 0.0
    mount_pitch_deg: float = -90.0
    mount_yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        o = "CameraConfig"
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            _require(o, name, v, isinstance(v, int) and 16 <= v <= 16384, "an int in [16, 16384]")
        for name in ("fx_px", "fy_px"):
            v = getattr(self, name)
            _require(o, name, v, _finite(v) and 1.0 <= v <= 1e6, "finite in [1, 1e6]")
        _require(o, "cx_px", self.cx_px, _finite(self.cx_px) and 0 < self.cx_px < self.width_px, f"inside (0, {self.width_px})")
        _require(o, "cy_px", self.cy_px, _finite(self.cy_px) and 0 < self.cy_px < self.height_px, f"inside (0, {self.height_px})")
        d = self.distortion
        _require(o, "distortion", d, isinstance(d, tuple) and len(d) in _DISTORTION_LENGTHS and all(_finite(x) and abs(x) <= 1e3 for x in d),
                 f"a tuple of {_DISTORTION_LENGTHS} finite coefficients (|c| <= 1000)")
        _require(o, "mount_pitch_deg", self.mount_pitch_deg, _finite(self.mount_pitch_deg) and -90.0 <= self.mount_pitch_deg <= 90.0, "in [-90, 90]")
        for name in ("mount_roll_deg", "mount_yaw_deg"):
            v = getattr(self, name)
            _require(o, name, v, _finite(v) and -180.0 <= v <= 180.0, "in [-180, 180]")

    @classmethod
    def from_hfov(cls, width_px: int, height_px: int, hfov_deg: float, **kw: object) -> "CameraConfig":
        """Square pixels, principal point at the centre, from the horizontal field of view."""
        if not (_finite(hfov_deg) and 1.0 <= hfov_deg <= 170.0):
            raise ValueError(f"CameraConfig.from_hfov: hfov_deg must be in [1, 170], got {hfov_deg!r}")
        k = intrinsic_matrix(width_px, height_px, hfov_deg)
        return cls(width_px, height_px, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), **kw)  # type: ignore[arg-type]

    def scaled(self, width_px: int, height_px: int) -> "CameraConfig":
        """The same lens on frames resized to ``width_px`` x ``height_px`` (distortion is unitless)."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        return CameraConfig(width_px, height_px, self.fx_px * sx, self.fy_px * sy, self.cx_px * sx, self.cy_px * sy,
                            self.distortion, self.mount_roll_deg, self.mount_pitch_deg, self.mount_yaw_deg)

    @property
    def k(self) -> np.ndarray:
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        return np.asarray(self.distortion, dtype=float)

    @property
    def has_distortion(self) -> bool:
        return any(c != 0.0 for c in self.distortion)

    def r_body_from_cam(self) -> np.ndarray:
        return rotation_body_from_camera(math.radians(self.mount_roll_deg), math.radians(self.mount_pitch_deg), math.radians(self.mount_yaw_deg))


@dataclass(frozen=True, slots=True)
class PoseUncertainty:
    """One-sigma errors behind a ground fix (see the module docstring for how they combine).

    Defaults are a hobby-grade multirotor: EKF attitude plus mount alignment ~0.6 deg, barometric
    height over flat ground ~1 m, GNSS ~1.5 m, a tracker box centre ~3 px. Raising
    ``attitude_rad`` is the knob for an unstabilised or badly aligned camera.
    """

    attitude_rad: float = 0.01
    altitude_m: float = 1.0
    position_m: float = 1.5
    pixel_px: float = 3.0

    def __post_init__(self) -> None:
        for name, hi in (("attitude_rad", 0.5), ("altitude_m", 1000.0), ("position_m", 1000.0), ("pixel_px", 1000.0)):
            v = getattr(self, name)
            _require("PoseUncertainty", name, v, _finite(v) and 0.0 <= v <= hi, f"in [0, {hi}]")


@dataclass(frozen=True, slots=True)
class GimbalAttitude:
    """A gimbal's reported orientation: quaternion (w, x, y, z) and GIMBAL_DEVICE_FLAGS."""

    q_wxyz: tuple[float, float, float, float]
    flags: int = _YAW_IN_VEHICLE_FRAME

    def __post_init__(self) -> None:
        q = self.q_wxyz
        if len(q) != 4 or not all(_finite(float(x)) for x in q):
            raise ValueError(f"GimbalAttitude.q_wxyz must be 4 finite numbers, got {q!r}")
        n = math.sqrt(sum(float(x) ** 2 for x in q))
        if not 0.9 <= n <= 1.1:
            raise ValueError(f"GimbalAttitude.q_wxyz must be a unit quaternion, got norm {n:.3g}")

    @property
    def yaw_in_earth_frame(self) -> bool:
        if self.flags & _YAW_IN_EARTH_FRAME:
            return True
        if self.flags & _YAW_IN_VEHICLE_FRAME:
            return False
        return bool(self.flags & _YAW_LOCK)  # legacy rule of the message definition


def rotation_from_quaternion(q_wxyz: tuple[float, float, float, float] | np.ndarray) -> np.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion (normalised first; Hamilton convention)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def camera_rotation(cam: CameraConfig, roll_rad: float, pitch_rad: float, yaw_rad: float, gimbal: GimbalAttitude | None = None) -> np.ndarray:
    """``R_ned_from_cam`` from the vehicle attitude and either the gimbal or the fixed mount."""
    if gimbal is None:
        return rotation_ned_from_body(roll_rad, pitch_rad, yaw_rad) @ cam.r_body_from_cam()
    r_frame_from_gimbal = rotation_from_quaternion(gimbal.q_wxyz)
    r_ned_from_gimbal = r_frame_from_gimbal if gimbal.yaw_in_earth_frame else rot_z(yaw_rad) @ r_frame_from_gimbal
    return r_ned_from_gimbal @ _GIMBAL_FROM_CAM


@dataclass(frozen=True, slots=True)
class CameraView:
    """Where the camera was at one frame's capture time: all ground projection needs.

    ``height_agl_m`` is the optical centre's height above the (flat) ground; ``ground_amsl_m``
    the ground's altitude above mean sea level when known (it gives targets an AMSL altitude).
    """

    r_ned_from_cam: np.ndarray
    lat_deg: float
    lon_deg: float
    height_agl_m: float
    ground_amsl_m: float | None = None

    def __post_init__(self) -> None:
        o = "CameraView"
        r = np.asarray(self.r_ned_from_cam, dtype=float)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)) or not np.allclose(r.T @ r, np.eye(3), atol=1e-6):
            raise ValueError(f"{o}.r_ned_from_cam must be a 3x3 rotation matrix, got shape {r.shape}")
        _require(o, "lat_deg", self.lat_deg, _finite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0, "in [-90, 90]")
        _require(o, "lon_deg", self.lon_deg, _finite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0, "in [-180, 180]")
        _require(o, "height_agl_m", self.height_agl_m, _finite(self.height_agl_m) and self.height_agl_m > 0, "finite and > 0")
        if self.ground_amsl_m is not None:
            _require(o, "ground_amsl_m", self.ground_amsl_m, _finite(self.ground_amsl_m), "finite or None")

    def pose(self) -> CameraPose:
        """The camera pose in NED centred under the camera (north = east = 0)."""
        return CameraPose(np.asarray(self.r_ned_from_cam, dtype=float), np.array([0.0, 0.0, -self.height_agl_m]))


@dataclass(frozen=True, slots=True)
class GroundProjection:
    """Ground points of pixels, structure of arrays; rows that miss the ground are NaN.

    ``north_m``/``east_m`` are offsets from the point under the camera; ``range_m`` is the slant
    distance from the camera; ``ray_ned`` the unit rays (n, 3); ``valid`` marks hits.
    """

    north_m: np.ndarray
    east_m: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    range_m: np.ndarray
    ray_ned: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True, slots=True)
class GroundFix:
    """One located target point: what CAMERA_TRACKING_GEO_STATUS carries."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float | None
    north_m: float  # offset from the point under the camera
    east_m: float
    range_m: float
    h_acc_m: float


def rays_from_pixels(cam: CameraConfig, pts_px: np.ndarray) -> np.ndarray:
    """Unit rays (n, 3) in the camera frame through (distorted) image points (n, 2)."""
    p = np.asarray(pts_px, dtype=float).reshape(-1, 2)
    if cam.has_distortion:
        # OpenCV's default stops after 5 iterations (~0.1 px off in the corners of a wide lens).
        und = cv2.undistortPoints(p.reshape(-1, 1, 2), cam.k, cam.dist, None, None, None, _UNDISTORT_CRITERIA).reshape(-1, 2)
    else:
        und = np.column_stack([(p[:, 0] - cam.cx_px) / cam.fx_px, (p[:, 1] - cam.cy_px) / cam.fy_px])
    rays = np.column_stack([und, np.ones(len(und))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def pixels_from_rays(cam: CameraConfig, rays_cam: np.ndarray) -> np.ndarray:
    """Image points (n, 2), distortion applied; NaN for rays at or behind the image plane."""
    r = np.asarray(rays_cam, dtype=float).reshape(-1, 3)
    ahead = r[:, 2] > 1e-9
    out = np.full((len(r), 2), np.nan)
    if ahead.any():
        pts, _ = cv2.projectPoints(r[ahead].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.k, cam.dist)
        out[ahead] = pts.reshape(-1, 2)
    return out


def ground_from_pixels(cam: CameraConfig, view: CameraView, pts_px: np.ndarray, plane_height_m: float = 0.0, max_range_m: float = 20_000.0) -> GroundProjection:
    """Intersect the pixels' rays with the plane ``plane_height_m`` above the flat ground.

    A ray that points at or above the horizon, or meets the plane farther than ``max_range_m``
    (grazing), misses: its row is NaN and ``valid`` False.
    """
    rays = rays_from_pixels(cam, pts_px) @ np.asarray(view.r_ned_from_cam, dtype=float).T
    depth_m = view.height_agl_m - plane_height_m  # how far the plane is below the camera
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(rays[:, 2] > 1e-9, depth_m / rays[:, 2], np.nan)
    valid = np.isfinite(s) & (s > 0) & (s <= max_range_m)
    s = np.where(valid, s, np.nan)
    north, east = s * rays[:, 0], s * rays[:, 1]
    lat, lon = geodetic_from_ned(np.nan_to_num(north), np.nan_to_num(east), view.lat_deg, view.lon_deg)
    lat, lon = np.where(valid, lat, np.nan), np.where(valid, lon, np.nan)
    return GroundProjection(north, east, lat, lon, s, rays, valid)


def pixels_from_ground(cam: CameraConfig, view: CameraView, north_m: np.ndarray, east_m: np.ndarray, plane_height_m: float = 0.0) -> np.ndarray:
    """Image points (n, 2) of ground offsets from the point under the camera; NaN if behind."""
    n = np.atleast_1d(np.asarray(north_m, dtype=float))
    e = np.atleast_1d(np.asarray(east_m, dtype=float))
    p_rel = np.column_stack([n, e, np.full(len(n), view.height_agl_m - plane_height_m)])  # point − camera, NED
    return pixels_from_rays(cam, p_rel @ np.asarray(view.r_ned_from_cam, dtype=float))


def ground_accuracy_m(cam: CameraConfig, view: CameraView, ray_ned: np.ndarray, uncertainty: PoseUncertainty, plane_height_m: float = 0.0) -> np.ndarray:
    """One-sigma horizontal error (m) of ground points along unit rays (n, 3); NaN if no hit."""
    r = np.asarray(ray_ned, dtype=float).reshape(-1, 3)
    cos_t = np.clip(r[:, 2], 0.0, 1.0)
    h = view.height_agl_m - plane_height_m
    sigma_a = math.hypot(uncertainty.attitude_rad, uncertainty.pixel_px / math.sqrt(cam.fx_px * cam.fy_px))
    with np.errstate(divide="ignore", invalid="ignore"):
        slant = h / cos_t
        tan_t = np.sqrt(np.clip(1.0 - cos_t**2, 0.0, None)) / cos_t
        along = np.hypot(slant * sigma_a / cos_t, uncertainty.altitude_m * tan_t)
        across = slant * sigma_a
        out = np.sqrt(along**2 + across**2 + uncertainty.position_m**2)
    return np.where(cos_t > 1e-9, out, np.nan)


def locate(cam: CameraConfig, view: CameraView, pt_px: tuple[float, float], uncertainty: PoseUncertainty = PoseUncertainty(), plane_height_m: float = 0.0) -> GroundFix | None:
    """Where one image point is on the ground, with its accuracy; None when its ray misses."""
    g = ground_from_pixels(cam, view, np.asarray(pt_px, dtype=float).reshape(1, 2), plane_height_m)
    if not g.valid[0]:
        return None
    acc = float(ground_accuracy_m(cam, view, g.ray_ned, uncertainty, plane_height_m)[0])
    alt = view.ground_amsl_m + plane_height_m if view.ground_amsl_m is not None else None
    return GroundFix(float(g.lat_deg[0]), float(g.lon_deg[0]), alt, float(g.north_m[0]), float(g.east_m[0]), float(g.range_m[0]), acc)
