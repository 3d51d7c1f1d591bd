"""Render frames of a scenario and their ground truth.

Every pixel comes from a plane-induced homography: the ground map through the ground plane's,
each elevated layer through its own, each vehicle's roof through the plane at its roof height,
and its sides as the rest of the box's convex silhouette. The renderer also draws an id buffer
(which vehicle owns each pixel after occlusion), from which the visible fraction is counted.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from sitl.effects import EffectsConfig, apply_effects, vignette_map
from sitl.flight import camera_pose, uav_state
from sitl.scenarios import Scenario
from sitl.vehicles import VehicleSpec, box_corners_ned, make_roof_sprite, vehicle_state
from sitl.world import World, WorldSpec, build_world
from tracking.geometry import (
    CameraPose,
    apply_homography,
    plane_homography_between,
    plane_to_image_homography,
)

__all__ = ["FrameTruth", "SimFrame", "Simulator"]

_PAD_PX = 160  # id-buffer margin, so vehicles partly outside the image still count whole
_SPRITE_PX_PER_M = 12.0


@dataclass(frozen=True, slots=True)
class FrameTruth:
    """Ground truth of one frame, one row per vehicle of the scenario (ids ascending).

    ``xywh_px`` is the box of the vehicle's silhouette clipped to the image (zeros when out of
    view); ``visibility`` is the fraction of the whole silhouette that is in the image and not
    hidden by layers or nearer vehicles; ``in_view`` says the clipped box is not empty.
    """

    ids: np.ndarray
    xywh_px: np.ndarray
    visibility: np.ndarray
    in_view: np.ndarray
    speed_m_s: np.ndarray
    centre_ne_m: np.ndarray

    @property
    def moving(self) -> np.ndarray:
        return self.speed_m_s > 0.1


@dataclass(frozen=True, slots=True)
class SimFrame:
    index: int
    t_ns: int
    image_bgr: np.ndarray
    truth: FrameTruth
    pose: CameraPose


@lru_cache(maxsize=4)
def _world(spec: WorldSpec, seed: int) -> World:
    return build_world(spec, seed)


class Simulator:
    """Renders a scenario; frames are a pure function of (scenario, index), in any order."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.world = _world(scenario.world, scenario.seed)
        self.k = scenario.intrinsics()
        rng = np.random.default_rng([scenario.seed, 202])
        self._sprites = {v.vehicle_id: make_roof_sprite(v, _SPRITE_PX_PER_M, rng) for v in scenario.vehicles}
        self._vignette = (
            vignette_map(scenario.width_px, scenario.height_px, scenario.effects.vignetting)
            if scenario.effects.vignetting > 0
            else None
        )

    # ----------------------------------------------------------------- poses and times

    def frame_time_s(self, index: int) -> float:
        return index / self.scenario.fps

    def pose_at(self, t_s: float) -> CameraPose:
        return camera_pose(self.scenario.flight, uav_state(self.scenario.flight, t_s))

    def ground_homography(self, pose: CameraPose) -> np.ndarray:
        """Ground (north, east) metres -> image pixels."""
        return plane_to_image_homography(self.k, pose, 0.0)

    def true_frame_homography(self, index_a: int, index_b: int) -> np.ndarray:
        """The ground plane's image-a -> image-b homography, exactly as rendered."""
        ha = self.ground_homography(self.pose_at(self.frame_time_s(index_a)))
        hb = self.ground_homography(self.pose_at(self.frame_time_s(index_b)))
        h = hb @ np.linalg.inv(ha)
        return h / h[2, 2]

    # ----------------------------------------------------------------- rendering

    def render(
        self, index: int, *, effects: bool = True, vehicles: bool = True, shadows: bool = True, layers: bool = True
    ) -> SimFrame:
        if not 0 <= index < self.scenario.n_frames:
            raise IndexError(f"frame {index} outside 0..{self.scenario.n_frames - 1}")
        t_s = self.frame_time_s(index)
        pose = self.pose_at(t_s)
        img, truth = self.render_view(t_s, pose, vehicles=vehicles, shadows=shadows, layers=layers)
        if effects:
            rng = np.random.default_rng([self.scenario.seed, index, 303])
            blur = self._motion_blur_px(t_s, pose)
            img = apply_effects(img, self.scenario.effects, t_s, rng, self._vignette, blur)
        return SimFrame(index, int(round(t_s * 1e9)), img, truth, pose)

    def render_view(
        self, t_s: float, pose: CameraPose, *, vehicles: bool = True, shadows: bool = True, layers: bool = True
    ) -> tuple[np.ndarray, FrameTruth]:
        """A clean render (no sensor effects) of the world at time ``t_s`` from ``pose``.

        Exposed separately so a live source can render the pose that MAVLink telemetry reports.
        """
        sc, w = self.scenario, self.world
        width, height = sc.width_px, sc.height_px
        h_ground = self.ground_homography(pose) @ w.a_ne_from_map
        img = cv2.warpPerspective(w.ground_bgr, h_ground, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        n = len(sc.vehicles)
        ids = np.array([v.vehicle_id for v in sc.vehicles], dtype=int)
        xywh = np.zeros((n, 4))
        vis = np.zeros(n)
        speeds = np.zeros(n)
        centres = np.zeros((n, 2))
        idbuf = np.zeros((height + 2 * _PAD_PX, width + 2 * _PAD_PX), np.int16)
        total_px = np.zeros(n)
        if vehicles and n:
            states = [vehicle_state(v, t_s) for v in sc.vehicles]
            speeds[:] = [s.speed_m_s for s in states]
            centres[:] = [s.centre_ne_m for s in states]
            if shadows:
                self._draw_shadows(img, pose, states)
            r_cn = pose.r_ned_from_cam.T
            c = np.asarray(pose.position_ned_m, dtype=float)
            dist = [float(np.linalg.norm(np.append(s.centre_ne_m, 0.0) - c)) for s in states]
            for i in np.argsort(dist)[::-1]:  # painter's order: far first
                corners = box_corners_ned(sc.vehicles[i], states[i])
                cam = (corners - c) @ r_cn.T
                if np.any(cam[:, 2] <= 0.5):
                    continue  # behind or at the camera: not drawable, not in view
                px = cam @ self.k.T
                px = px[:, :2] / px[:, 2:3]
                total_px[i], xywh[i] = self._draw_vehicle(img, idbuf, px, i, sc.vehicles[i])
        # Elevated layers hide what is below them.
        for layer in w.layers if layers else ():
            h_layer = plane_to_image_homography(self.k, pose, layer.height_m) @ w.a_ne_from_map
            tex = cv2.warpPerspective(layer.bgra, h_layer, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))
            alpha = tex[..., 3]
            covered = np.flatnonzero(alpha)  # canopy and roofs cover a small part of the view:
            if not len(covered):  # blend only there (elsewhere alpha 0 leaves the pixel as it is)
                continue
            a = alpha.reshape(-1)[covered].astype(np.float32)[:, None] * np.float32(1 / 255)
            flat = img.reshape(-1, 3)
            flat[covered] = (flat[covered] * (1 - a) + tex.reshape(-1, 4)[covered, :3] * a).astype(np.uint8)
            inner = idbuf[_PAD_PX:_PAD_PX + height, _PAD_PX:_PAD_PX + width]
            inner[alpha >= 128] = 0
        if vehicles and n:
            inner = idbuf[_PAD_PX:_PAD_PX + height, _PAD_PX:_PAD_PX + width]
            counts = np.bincount(inner.ravel(), minlength=n + 1)[1:]
            vis = np.where(total_px > 0, np.minimum(counts / np.maximum(total_px, 1), 1.0), 0.0)
        in_view = (xywh[:, 2] > 0) & (xywh[:, 3] > 0)
        return img, FrameTruth(ids, xywh, vis, in_view, speeds, centres)

    def _draw_shadows(self, img: np.ndarray, pose: CameraPose, states: list) -> None:
        sc = self.scenario
        h_ne = self.ground_homography(pose)
        mask = np.zeros(img.shape[:2], np.uint8)
        for v, s in zip(sc.vehicles, states):
            foot = box_corners_ned(v, s)[:4, :2]
            off = sc.world.shadow_offset_ne_m(v.height_m)
            pts = apply_homography(h_ne, np.vstack([foot, foot + off]))
            if not np.all(np.isfinite(pts)):
                continue
            hull = cv2.convexHull(np.round(pts * 16).astype(np.int32).reshape(-1, 1, 2))
            cv2.fillConvexPoly(mask, hull, 255, cv2.LINE_AA, 4)
        soft = cv2.GaussianBlur(mask, (3, 3), 0).reshape(-1)
        under = np.flatnonzero(soft)  # darken only under a shadow (elsewhere the factor is 1)
        if len(under):
            m = soft[under].astype(np.float32)[:, None] * np.float32(0.45 / 255)
            flat = img.reshape(-1, 3)
            flat[under] = (flat[under] * (1 - m)).astype(np.uint8)

    def _draw_vehicle(
        self, img: np.ndarray, idbuf: np.ndarray, px: np.ndarray, i: int, spec: VehicleSpec
    ) -> tuple[float, np.ndarray]:
        """Draw one box (sides, then the roof sprite).

        Returns the silhouette's pixel count (inside the padded id buffer) and its box
        clipped to the image (zeros when outside).
        """
        height, width = img.shape[:2]
        hull = cv2.convexHull(px.astype(np.float32)).reshape(-1, 2)
        x0, y0 = hull.min(axis=0)
        x1, y1 = hull.max(axis=0)
        if x1 < -_PAD_PX or y1 < -_PAD_PX or x0 > width + _PAD_PX or y0 > height + _PAD_PX:
            return 0.0, np.zeros(4)
        base = np.array(spec.colour_bgr, dtype=float)
        hull_i = np.round(hull * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillConvexPoly(img, hull_i, (base * 0.55).tolist(), cv2.LINE_AA, 4)
        pad_i = np.round((hull + _PAD_PX) * 16).astype(np.int32).reshape(-1, 1, 2)
        # Count the silhouette on its own before nearer vehicles paint over it.
        bx0, by0 = int(np.floor(x0)) + _PAD_PX, int(np.floor(y0)) + _PAD_PX
        bx1, by1 = int(np.ceil(x1)) + _PAD_PX + 1, int(np.ceil(y1)) + _PAD_PX + 1
        own = np.zeros((by1 - by0, bx1 - bx0), np.uint8)
        cv2.fillConvexPoly(own, np.round((hull + _PAD_PX - [bx0, by0]) * 16).astype(np.int32).reshape(-1, 1, 2), 1, cv2.LINE_8, 4)
        total = float(own.sum())
        cv2.fillConvexPoly(idbuf, pad_i, int(i + 1), cv2.LINE_8, 4)
        # Roof: sprite (nose to +x) onto the top face (corners 4..7 = FL, FR, BR, BL).
        sprite = self._sprites[spec.vehicle_id]
        sh, sw = sprite.shape[:2]
        src = np.float32([[sw, 0], [sw, sh], [0, sh], [0, 0]])
        dst = px[4:8].astype(np.float32)
        rx0, ry0 = max(int(np.floor(dst[:, 0].min())), 0), max(int(np.floor(dst[:, 1].min())), 0)
        rx1, ry1 = min(int(np.ceil(dst[:, 0].max())) + 1, width), min(int(np.ceil(dst[:, 1].max())) + 1, height)
        if rx1 > rx0 and ry1 > ry0:
            m = cv2.getPerspectiveTransform(src, dst - np.float32([rx0, ry0]))
            roi = img[ry0:ry1, rx0:rx1]
            cv2.warpPerspective(sprite, m, (rx1 - rx0, ry1 - ry0), dst=roi, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
        box = np.array([max(x0, 0.0), max(y0, 0.0), min(x1, width), min(y1, height)])
        if box[2] > box[0] and box[3] > box[1]:
            return total, np.array([box[0], box[1], box[2] - box[0], box[3] - box[1]])
        return total, np.zeros(4)

    def _motion_blur_px(self, t_s: float, pose: CameraPose) -> np.ndarray | None:
        e = self.scenario.effects.exposure_time_s
        if e <= 0:
            return None
        a = self.pose_at(t_s - e / 2)
        b = self.pose_at(t_s + e / 2)
        h = plane_homography_between(self.k, a, b)
        c = np.array([[self.scenario.width_px / 2, self.scenario.height_px / 2]])
        return (apply_homography(h, c) - c)[0]
