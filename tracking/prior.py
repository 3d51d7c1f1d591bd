"""The telemetry prior: the ground-plane homography between two frames from the autopilot's
attitude and position, before any pixel is looked at.

With positions: ``H = K (R + t n_aᵀ / d) K⁻¹`` (see :func:`tracking.geometry.plane_homography_between`),
exact for the flat ground the camera looks at. Without them (no GPS, stale position): the
rotation-only ``K R K⁻¹``, which ignores translation; good for the fast pans it is needed for,
where rotation dominates the image motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.geometry import (
    CameraPose,
    image_to_plane_homography,
    plane_homography_between,
    rotation_homography,
    rotation_ned_from_body,
)
from tracking.motion import HomographyPrior

__all__ = ["TelemetryPose", "camera_pose", "homography_prior", "interpolate_poses", "telemetry_prior"]


@dataclass(frozen=True, slots=True)
class TelemetryPose:
    """What the autopilot says at one frame's capture time.

    Attitude is MAVLink's (body FRD relative to NED); ``north_m``/``east_m`` are local
    flat-earth coordinates and ``alt_m`` the height above the ground plane. Positions may be
    None when unknown.
    """

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    north_m: float | None = None
    east_m: float | None = None
    alt_m: float | None = None

    def __post_init__(self) -> None:
        for name in ("roll_rad", "pitch_rad", "yaw_rad"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"TelemetryPose.{name} must be finite, got {getattr(self, name)!r}")
        known = [v is not None for v in (self.north_m, self.east_m, self.alt_m)]
        if any(known) and not all(known):
            raise ValueError("TelemetryPose: north_m, east_m and alt_m are given together or not at all")
        if all(known):
            for name in ("north_m", "east_m", "alt_m"):
                if not np.isfinite(getattr(self, name)):
                    raise ValueError(f"TelemetryPose.{name} must be finite, got {getattr(self, name)!r}")
            if self.alt_m <= 0:
                raise ValueError(f"TelemetryPose.alt_m must be > 0 (above the ground), got {self.alt_m!r}")

    @property
    def has_position(self) -> bool:
        return self.alt_m is not None


def camera_pose(p: TelemetryPose, r_body_from_cam: np.ndarray) -> CameraPose:
    """Camera pose of a fixed mount; the position is the origin when unknown."""
    r = rotation_ned_from_body(p.roll_rad, p.pitch_rad, p.yaw_rad) @ r_body_from_cam
    pos = np.array([p.north_m, p.east_m, -p.alt_m]) if p.has_position else np.zeros(3)
    return CameraPose(r, pos)


def homography_prior(k: np.ndarray, r_body_from_cam: np.ndarray, a: TelemetryPose, b: TelemetryPose) -> np.ndarray:
    """Image-a → image-b homography predicted from telemetry (normalised, ``H[2,2] = 1``)."""
    pa, pb = camera_pose(a, r_body_from_cam), camera_pose(b, r_body_from_cam)
    if a.has_position and b.has_position:
        return plane_homography_between(k, pa, pb, 0.0)
    return rotation_homography(k, pa.r_ned_from_cam, pb.r_ned_from_cam)


def telemetry_prior(k: np.ndarray, r_body_from_cam: np.ndarray, a: TelemetryPose, b: TelemetryPose,
                    confident: bool = True) -> HomographyPrior:
    """The prior the pipeline is given for frame b: :func:`homography_prior`, and frame b's
    image-to-ground homography when b's position is known (for dead reckoning lost targets)."""
    g = image_to_plane_homography(k, camera_pose(b, r_body_from_cam)) if b.has_position else None
    return HomographyPrior(homography_prior(k, r_body_from_cam, a, b), confident=confident, ground_from_image=g)


def interpolate_poses(
    t_s: np.ndarray,
    att_t_s: np.ndarray,
    roll_rad: np.ndarray,
    pitch_rad: np.ndarray,
    yaw_rad: np.ndarray,
    pos_t_s: np.ndarray | None = None,
    north_m: np.ndarray | None = None,
    east_m: np.ndarray | None = None,
    alt_m: np.ndarray | None = None,
) -> list[TelemetryPose]:
    """Telemetry at the requested times: linear in each angle (yaw unwrapped) and position.

    Between 50 Hz attitude samples the angles change by a fraction of a degree, where linear
    Euler interpolation and slerp agree to far below a pixel.
    """
    yaw = np.unwrap(np.asarray(yaw_rad, float))
    roll = np.interp(t_s, att_t_s, roll_rad)
    pitch = np.interp(t_s, att_t_s, pitch_rad)
    yaw_i = np.interp(t_s, att_t_s, yaw)
    if pos_t_s is None:
        return [TelemetryPose(float(r), float(p), float(y)) for r, p, y in zip(roll, pitch, yaw_i)]
    n = np.interp(t_s, pos_t_s, north_m)
    e = np.interp(t_s, pos_t_s, east_m)
    h = np.interp(t_s, pos_t_s, alt_m)
    return [TelemetryPose(float(r), float(p), float(y), float(a), float(b), float(c)) for r, p, y, a, b, c in zip(roll, pitch, yaw_i, n, e, h)]
