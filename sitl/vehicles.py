"""Ground vehicles: oriented textured boxes driving along roads with scripted speeds."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sitl.world import polyline_arc

__all__ = ["SpeedProfile", "VehicleSpec", "VehicleState", "vehicle_state", "box_corners_ned", "make_roof_sprite"]


@dataclass(frozen=True, slots=True)
class SpeedProfile:
    """Piecewise-linear speed over time: knots ``(t_s, speed_m_s)``; constant outside."""

    knots: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        if not self.knots:
            raise ValueError("SpeedProfile.knots: need at least one (t_s, speed_m_s) knot")
        ts = [k[0] for k in self.knots]
        if any(b <= a for a, b in zip(ts, ts[1:])):
            raise ValueError(f"SpeedProfile.knots: times must increase, got {ts}")
        if any(k[1] < 0 for k in self.knots):
            raise ValueError("SpeedProfile.knots: speeds must be >= 0")

    @classmethod
    def constant(cls, speed_m_s: float) -> "SpeedProfile":
        return cls(((0.0, float(speed_m_s)),))

    def speed(self, t_s: float) -> float:
        t, v = np.array(self.knots, dtype=float).T
        return float(np.interp(t_s, t, v))

    def distance(self, t_s: float) -> float:
        """Distance driven from t = 0 to ``t_s`` (exact for the piecewise-linear speed)."""
        t, v = np.array(self.knots, dtype=float).T
        grid = np.concatenate([[0.0], t[(t > 0) & (t < t_s)], [t_s]]) if t_s > 0 else np.array([0.0, 0.0])
        vg = np.interp(grid, t, v)
        return float(np.sum(np.diff(grid) * (vg[1:] + vg[:-1]) / 2.0))


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    """One vehicle: its size, look and route (road polyline, lane offset, start, speeds)."""

    vehicle_id: int
    route_ne_m: tuple[tuple[float, float], ...]
    speed: SpeedProfile
    start_m: float = 0.0
    lane_offset_m: float = 1.75
    length_m: float = 4.5
    width_m: float = 1.8
    height_m: float = 1.5
    colour_bgr: tuple[int, int, int] = (200, 200, 200)
    kind: str = "car"

    def __post_init__(self) -> None:
        if self.vehicle_id < 1:
            raise ValueError(f"VehicleSpec.vehicle_id must be >= 1 (MOTChallenge ids), got {self.vehicle_id}")
        if min(self.length_m, self.width_m, self.height_m) <= 0:
            raise ValueError("VehicleSpec: length_m, width_m and height_m must be > 0")
        if self.kind not in ("car", "van", "truck"):
            raise ValueError(f"VehicleSpec.kind must be car, van or truck, got {self.kind!r}")


@dataclass(frozen=True, slots=True)
class VehicleState:
    centre_ne_m: np.ndarray
    heading_rad: float
    speed_m_s: float


def vehicle_state(spec: VehicleSpec, t_s: float) -> VehicleState:
    """Where the vehicle is at ``t_s``: along its route, offset to the right into its lane.

    The route is followed by arc length, clamped at its ends (a vehicle at the end stops).
    """
    pts = np.asarray(spec.route_ne_m, dtype=float)
    s_v = polyline_arc(pts)
    s = float(np.clip(spec.start_m + spec.speed.distance(t_s), 0.0, s_v[-1]))
    i = int(np.clip(np.searchsorted(s_v, s, side="right") - 1, 0, len(pts) - 2))
    seg = pts[i + 1] - pts[i]
    seg_len = max(s_v[i + 1] - s_v[i], 1e-9)
    p = pts[i] + seg * (s - s_v[i]) / seg_len
    # Smooth the heading over +-2 m of road so vehicles turn rather than snap at vertices.
    a = _point_at(pts, s_v, s - 2.0)
    b = _point_at(pts, s_v, s + 2.0)
    d = b - a if np.linalg.norm(b - a) > 1e-6 else seg
    heading = float(np.arctan2(d[1], d[0]))
    right = np.array([-np.sin(heading), np.cos(heading)])
    speed = 0.0 if s >= s_v[-1] else spec.speed.speed(t_s)
    return VehicleState(p + spec.lane_offset_m * right, heading, speed)


def _point_at(pts: np.ndarray, s_v: np.ndarray, s: float) -> np.ndarray:
    s = float(np.clip(s, 0.0, s_v[-1]))
    return np.array([np.interp(s, s_v, pts[:, 0]), np.interp(s, s_v, pts[:, 1])])


def box_corners_ned(spec: VehicleSpec, state: VehicleState) -> np.ndarray:
    """The 8 corners (8,3) of the vehicle's box in NED: bottom four then top four.

    Each four run front-left, front-right, back-right, back-left.
    """
    f = np.array([np.cos(state.heading_rad), np.sin(state.heading_rad)])
    r = np.array([-np.sin(state.heading_rad), np.cos(state.heading_rad)])
    hl, hw = spec.length_m / 2, spec.width_m / 2
    c = state.centre_ne_m
    foot = np.array([c + hl * f - hw * r, c + hl * f + hw * r, c - hl * f + hw * r, c - hl * f - hw * r])
    bottom = np.column_stack([foot, np.zeros(4)])
    top = np.column_stack([foot, np.full(4, -spec.height_m)])
    return np.vstack([bottom, top])


def make_roof_sprite(spec: VehicleSpec, px_per_m: float, rng: np.random.Generator) -> np.ndarray:
    """Top view of the vehicle, nose to the right (+x = forward), as a BGR image.

    Look-alike vehicles share a colour; small per-vehicle noise keeps them as alike as real
    cars of one model, which is the point of the convoy scenarios.
    """
    w = max(8, int(round(spec.length_m * px_per_m)))
    h = max(4, int(round(spec.width_m * px_per_m)))
    base = np.array(spec.colour_bgr, dtype=np.float32)
    img = np.empty((h, w, 3), np.float32)
    img[:] = base
    dark = base * 0.25 + 15
    if spec.kind == "car":
        # Windscreen, roof panel, rear window.
        cv2.rectangle(img, (int(0.62 * w), int(0.12 * h)), (int(0.76 * w), int(0.88 * h)), dark.tolist(), -1)
        cv2.rectangle(img, (int(0.18 * w), int(0.15 * h)), (int(0.28 * w), int(0.85 * h)), dark.tolist(), -1)
        cv2.rectangle(img, (int(0.30 * w), int(0.18 * h)), (int(0.60 * w), int(0.82 * h)), (base * 0.9).tolist(), -1)
    elif spec.kind == "van":
        cv2.rectangle(img, (int(0.80 * w), int(0.10 * h)), (int(0.90 * w), int(0.90 * h)), dark.tolist(), -1)
        cv2.line(img, (int(0.1 * w), h // 2), (int(0.75 * w), h // 2), (base * 0.8).tolist(), max(1, h // 12))
    else:
        cv2.rectangle(img, (int(0.82 * w), 0), (w - 1, h - 1), (base * 0.7).tolist(), -1)
        cv2.rectangle(img, (int(0.92 * w), int(0.1 * h)), (w - 1, int(0.9 * h)), dark.tolist(), -1)
        for x in np.linspace(0.05, 0.78, 6):
            cv2.line(img, (int(x * w), 0), (int(x * w), h - 1), (base * 0.85).tolist(), 1)
    img *= rng.uniform(0.97, 1.03, size=(1, 1, 3)).astype(np.float32)
    img += rng.normal(0, 4.0, size=img.shape).astype(np.float32)
    # Darker rim: body sides seen at a grazing angle.
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), (base * 0.6).tolist(), max(1, h // 10))
    return np.clip(img, 0, 255).astype(np.uint8)
