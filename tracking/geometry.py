"""Boxes, overlap ratios, rotations and plane-induced homographies.

Conventions used across the project (the simulator, the telemetry prior and the tracker
all share them, so they live here, in the pure core):

* Boxes are ``xywh_px`` (top-left corner, width, height) or ``xyxy_px``; arrays of boxes are
  ``(n, 4)`` float arrays.
* The world frame is local NED (north, east, down) in metres; the ground is the plane
  ``down = 0`` and an elevated layer at height ``h`` is the plane ``down = -h``.
* Vehicle attitude is MAVLink's: roll, pitch, yaw (rad) of the FRD body relative to NED,
  ``R_ned_from_body = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
* The camera frame is OpenCV's: x right, y down, z along the optical axis. A camera mount is
  given as gimbal angles (roll, pitch, yaw) relative to the body, MAVLink gimbal style: all zero
  looks forward with the image top up, pitch = -90 deg looks straight down with the image top
  towards the nose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CameraPose",
    "moves_against",
    "xywh_to_xyxy",
    "xyxy_to_xywh",
    "box_area",
    "intersection_area",
    "iou_matrix",
    "overlap_ratios",
    "clip_xyxy",
    "inside_image",
    "shift_to_contain",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotation_ned_from_body",
    "euler_from_rotation",
    "rotation_body_from_camera",
    "intrinsic_matrix",
    "plane_to_image_homography",
    "image_to_plane_homography",
    "plane_homography_between",
    "rotation_homography",
    "apply_homography",
    "apply_homography_in_front",
    "EARTH_RADIUS_M",
    "geodetic_from_ned",
    "ned_from_geodetic",
]


# --------------------------------------------------------------------------- boxes


def xywh_to_xyxy(xywh: np.ndarray) -> np.ndarray:
    """(n,4) or (4,) top-left/size boxes -> corner boxes."""
    b = np.asarray(xywh, dtype=float)
    out = b.copy()
    out[..., 2] = b[..., 0] + b[..., 2]
    out[..., 3] = b[..., 1] + b[..., 3]
    return out


def xyxy_to_xywh(xyxy: np.ndarray) -> np.ndarray:
    """(n,4) or (4,) corner boxes -> top-left/size boxes."""
    b = np.asarray(xyxy, dtype=float)
    out = b.copy()
    out[..., 2] = b[..., 2] - b[..., 0]
    out[..., 3] = b[..., 3] - b[..., 1]
    return out


def box_area(xywh: np.ndarray) -> np.ndarray:
    """Area of boxes; degenerate (negative-size) boxes have area 0."""
    b = np.asarray(xywh, dtype=float)
    return np.clip(b[..., 2], 0, None) * np.clip(b[..., 3], 0, None)


def intersection_area(a_xywh: np.ndarray, b_xywh: np.ndarray) -> np.ndarray:
    """Pairwise intersection areas, shape (len(a), len(b))."""
    a = xywh_to_xyxy(np.atleast_2d(np.asarray(a_xywh, dtype=float)))
    b = xywh_to_xyxy(np.atleast_2d(np.asarray(b_xywh, dtype=float)))
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    return np.clip(iw, 0, None) * np.clip(ih, 0, None)


def iou_matrix(a_xywh: np.ndarray, b_xywh: np.ndarray) -> np.ndarray:
    """Pairwise intersection over union, shape (len(a), len(b)); 0 where both are empty."""
    a = np.atleast_2d(np.asarray(a_xywh, dtype=float)).reshape(-1, 4)
    b = np.atleast_2d(np.asarray(b_xywh, dtype=float)).reshape(-1, 4)
    inter = intersection_area(a, b)
    union = box_area(a)[:, None] + box_area(b)[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    return np.clip(iou, 0.0, 1.0)  # rounding can push identical boxes to 1 + 1e-16


def overlap_ratios(det_xywh: np.ndarray, trk_xywh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's overlap rates for every (track, detection) pair.

    Returns ``(r_d, r_t)``, each of shape (n_tracks, n_detections):
    ``r_d = |D ∩ T| / |D|`` and ``r_t = |D ∩ T| / |T|``; 0 for empty boxes.
    """
    d = np.atleast_2d(np.asarray(det_xywh, dtype=float)).reshape(-1, 4)
    t = np.atleast_2d(np.asarray(trk_xywh, dtype=float)).reshape(-1, 4)
    inter = intersection_area(t, d)
    area_d = box_area(d)[None, :]
    area_t = box_area(t)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        r_d = np.where(area_d > 0, inter / np.where(area_d > 0, area_d, 1.0), 0.0)
        r_t = np.where(area_t > 0, inter / np.where(area_t > 0, area_t, 1.0), 0.0)
    return np.clip(r_d, 0.0, 1.0), np.clip(r_t, 0.0, 1.0)


def shift_to_contain(box_xywh: np.ndarray, part_xywh: np.ndarray) -> np.ndarray:
    """``box_xywh`` moved as little as it must, its size kept, to hold ``part_xywh`` (per axis
    where the part is the smaller) or to lie within it (where the part is the larger): where
    a target of that size can be, given that this part of it, or a blob around it, was seen."""
    b = np.asarray(box_xywh, float).reshape(4)
    p = np.asarray(part_xywh, float).reshape(4)
    lo_gap, hi_gap = p[:2] - b[:2], (p[:2] + p[2:]) - (b[:2] + b[2:])
    shift = np.clip(0.0, np.minimum(lo_gap, hi_gap), np.maximum(lo_gap, hi_gap))
    return np.concatenate([b[:2] + shift, b[2:]])


def inside_image(xywh_px: np.ndarray, image_wh_px: tuple[int, int], margin_px: float) -> bool:
    """Is the whole box more than ``margin_px`` inside the image's border?"""
    x, y, w, h = (float(v) for v in np.asarray(xywh_px, float).reshape(4))
    return x > margin_px and y > margin_px and x + w < image_wh_px[0] - margin_px and y + h < image_wh_px[1] - margin_px


def clip_xyxy(xyxy: np.ndarray, width: int, height: int) -> np.ndarray:
    """Clip corner boxes to the image ``[0, width] x [0, height]``."""
    b = np.array(xyxy, dtype=float, copy=True)
    b[..., [0, 2]] = np.clip(b[..., [0, 2]], 0, width)
    b[..., [1, 3]] = np.clip(b[..., [1, 3]], 0, height)
    return b


# --------------------------------------------------------------------------- rotations


def rot_x(a_rad: float) -> np.ndarray:
    c, s = np.cos(a_rad), np.sin(a_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a_rad: float) -> np.ndarray:
    c, s = np.cos(a_rad), np.sin(a_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a_rad: float) -> np.ndarray:
    c, s = np.cos(a_rad), np.sin(a_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_ned_from_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Body (FRD) to NED rotation from MAVLink Euler angles (ZYX order)."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def euler_from_rotation(r_ned_from_body: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_ned_from_body`: (roll, pitch, yaw) in rad."""
    r = np.asarray(r_ned_from_body, dtype=float)
    pitch = float(np.arcsin(np.clip(-r[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(r[2, 1], r[2, 2]))
    yaw = float(np.arctan2(r[1, 0], r[0, 0]))
    return roll, pitch, yaw


# Camera axes (x right, y down, z forward) expressed in body axes for zero gimbal angles.
_BODY_FROM_CAM_ZERO = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def rotation_body_from_camera(
    mount_roll_rad: float = 0.0, mount_pitch_rad: float = -np.pi / 2, mount_yaw_rad: float = 0.0
) -> np.ndarray:
    """Camera to body rotation for a camera on a mount with the given gimbal angles."""
    return rotation_ned_from_body(mount_roll_rad, mount_pitch_rad, mount_yaw_rad) @ _BODY_FROM_CAM_ZERO


def intrinsic_matrix(width_px: int, height_px: int, hfov_deg: float) -> np.ndarray:
    """Pinhole K with square pixels and the principal point at the image centre."""
    f = (width_px / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, width_px / 2.0], [0.0, f, height_px / 2.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- homographies


@dataclass(frozen=True, slots=True)
class CameraPose:
    """Where a camera is and how it is turned, in the local NED frame.

    ``r_ned_from_cam`` maps camera-frame vectors to NED; ``position_ned_m`` is the optical
    centre (``down`` is negative above the ground).
    """

    r_ned_from_cam: np.ndarray
    position_ned_m: np.ndarray

    @classmethod
    def from_attitude(
        cls,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
        position_ned_m: np.ndarray,
        r_body_from_cam: np.ndarray,
    ) -> "CameraPose":
        r = rotation_ned_from_body(roll_rad, pitch_rad, yaw_rad) @ r_body_from_cam
        return cls(r, np.asarray(position_ned_m, dtype=float))


def plane_to_image_homography(k: np.ndarray, pose: CameraPose, height_m: float = 0.0) -> np.ndarray:
    """Homography from (north, east) metres on the plane ``down = -height_m`` to image pixels."""
    r_cam_from_ned = pose.r_ned_from_cam.T
    c = np.asarray(pose.position_ned_m, dtype=float)
    # X_cam = R^T (p - C) with p = (n, e, -h): columns for n, e and the constant term.
    const = r_cam_from_ned @ (np.array([0.0, 0.0, -height_m]) - c)
    m = np.column_stack([r_cam_from_ned[:, 0], r_cam_from_ned[:, 1], const])
    return k @ m


def image_to_plane_homography(k: np.ndarray, pose: CameraPose, height_m: float = 0.0) -> np.ndarray:
    """Homography from image pixels to (north, east) metres on the plane ``down = -height_m``
    (the inverse of :func:`plane_to_image_homography`). Scaled by a positive factor only, so
    the third coordinate keeps its meaning: > 0 for pixels on the plane in front of the camera,
    < 0 for pixels above its horizon (mapped through the line at infinity)."""
    h = np.linalg.inv(plane_to_image_homography(k, pose, height_m))
    return h / np.linalg.norm(h)


def plane_homography_between(
    k: np.ndarray, pose_a: CameraPose, pose_b: CameraPose, height_m: float = 0.0
) -> np.ndarray:
    """Image-a to image-b homography induced by the plane ``down = -height_m``.

    ``H = K (R + t n_aᵀ / d) K⁻¹`` with ``R = R_bᵀ R_a``, ``t = R_bᵀ (C_a − C_b)``, ``n_a`` the
    plane normal (down) in camera a and ``d`` camera a's distance to the plane. Normalised so
    ``H[2, 2] = 1``. Raises ``ValueError`` when camera a is on or below the plane.
    """
    ra, rb = pose_a.r_ned_from_cam, pose_b.r_ned_from_cam
    ca = np.asarray(pose_a.position_ned_m, dtype=float)
    cb = np.asarray(pose_b.position_ned_m, dtype=float)
    d = -height_m - ca[2]
    if not d > 1e-6:
        raise ValueError(f"camera a must be above the plane: distance {d!r} m")
    r = rb.T @ ra
    t = rb.T @ (ca - cb)
    n_a = ra.T @ np.array([0.0, 0.0, 1.0])
    h = k @ (r + np.outer(t, n_a) / d) @ np.linalg.inv(k)
    return h / h[2, 2]


def rotation_homography(k: np.ndarray, r_a: np.ndarray, r_b: np.ndarray) -> np.ndarray:
    """Image-a to image-b homography of a pure rotation (used when position is unknown)."""
    h = k @ (r_b.T @ r_a) @ np.linalg.inv(k)
    return h / h[2, 2]


def apply_homography(h: np.ndarray, pts_xy: np.ndarray) -> np.ndarray:
    """Map (n,2) points through a 3x3 homography; points at infinity become NaN."""
    p = np.asarray(pts_xy, dtype=float).reshape(-1, 2)
    q = np.column_stack([p, np.ones(len(p))]) @ np.asarray(h, dtype=float).T
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(np.abs(q[:, 2]) > 1e-12, q[:, 2], np.nan)
        return q[:, :2] / w[:, None]


def apply_homography_in_front(h: np.ndarray, pts_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map (n,2) points through ``h`` and say which land in front (third coordinate > 0); those
    on or beyond its horizon map to NaN. For the camera-ground mappings, scaled by a positive
    factor only (:func:`image_to_plane_homography`), the sign says in front of the camera."""
    p = np.asarray(pts_xy, dtype=float).reshape(-1, 2)
    q = np.column_stack([p, np.ones(len(p))]) @ np.asarray(h, dtype=float).T
    front = q[:, 2] > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        return q[:, :2] / np.where(front, q[:, 2], np.nan)[:, None], front


# --------------------------------------------------------------------------- flat earth

EARTH_RADIUS_M = 6_378_137.0


def geodetic_from_ned(
    north_m: np.ndarray, east_m: np.ndarray, lat0_deg: float, lon0_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """Local tangent plane (flat earth around a reference) to latitude/longitude in degrees.

    Accurate to centimetres over the few kilometres a flight covers, and exactly inverted by
    :func:`ned_from_geodetic`, which is what the telemetry prior relies on.
    """
    lat = lat0_deg + np.degrees(np.asarray(north_m, dtype=float) / EARTH_RADIUS_M)
    lon = lon0_deg + np.degrees(
        np.asarray(east_m, dtype=float) / (EARTH_RADIUS_M * np.cos(np.radians(lat0_deg)))
    )
    return lat, lon


def ned_from_geodetic(
    lat_deg: np.ndarray, lon_deg: np.ndarray, lat0_deg: float, lon0_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`geodetic_from_ned`: (north_m, east_m)."""
    north = np.radians(np.asarray(lat_deg, dtype=float) - lat0_deg) * EARTH_RADIUS_M
    east = (
        np.radians(np.asarray(lon_deg, dtype=float) - lon0_deg)
        * EARTH_RADIUS_M
        * np.cos(np.radians(lat0_deg))
    )
    return north, east


def moves_against(a_px: np.ndarray | None, b_px: np.ndarray | None, max_angle_deg: float, min_speed_px: float) -> bool:
    """Do two image motions (px per frame) point more than ``max_angle_deg`` apart? Judged only
    when both are known (finite) and at least ``min_speed_px`` long: below that, a direction is
    noise (LK's error is ~0.3 px). What tells a look-alike driving the other way from a car."""
    if a_px is None or b_px is None:
        return False
    a, b = np.asarray(a_px, float).reshape(2), np.asarray(b_px, float).reshape(2)
    na, nb = float(np.hypot(a[0], a[1])), float(np.hypot(b[0], b[1]))
    if not (math.isfinite(na) and math.isfinite(nb)) or min(na, nb) < min_speed_px:
        return False
    return bool(a @ b < math.cos(math.radians(max_angle_deg)) * na * nb)
