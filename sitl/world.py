"""A procedurally textured flat world: ground map plus elevated layers (canopy, roofs, bridges).

The ground is one large texture in map pixels; each elevated layer is an RGBA texture of the
same size lying on the plane ``down = -height_m``. The renderer warps each through its own
plane-induced homography, which is what gives the scene real parallax: roof and canopy corners
move differently from the ground and come out as LMedS outliers, as they do in real video.

Map pixel (u, v) has its centre at east = ``e_min_m + u * res_m``, north = ``n_max_m - v * res_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = [
    "Road",
    "Bridge",
    "TreeRow",
    "WorldSpec",
    "Layer",
    "World",
    "build_world",
    "polyline_arc",
]


@dataclass(frozen=True, slots=True)
class Road:
    """A road as a polyline of (north_m, east_m) vertices, ``lanes`` lanes each way."""

    points_ne_m: tuple[tuple[float, float], ...]
    lane_width_m: float = 3.5
    lanes: int = 1

    def __post_init__(self) -> None:
        if len(self.points_ne_m) < 2:
            raise ValueError(f"Road.points_ne_m: need at least 2 points, got {len(self.points_ne_m)}")
        if not self.lane_width_m > 0 or self.lanes < 1:
            raise ValueError(f"Road: lane_width_m > 0 and lanes >= 1, got {self.lane_width_m}, {self.lanes}")

    @property
    def width_m(self) -> float:
        return 2 * self.lanes * self.lane_width_m + 1.0


@dataclass(frozen=True, slots=True)
class Bridge:
    """An overpass deck crossing a road: a rectangle centred at ``centre_ne_m``."""

    centre_ne_m: tuple[float, float]
    length_m: float
    width_m: float
    heading_rad: float
    height_m: float = 6.0


@dataclass(frozen=True, slots=True)
class TreeRow:
    """Trees planted along a segment, canopies overhanging whatever is below."""

    start_ne_m: tuple[float, float]
    end_ne_m: tuple[float, float]
    spacing_m: float = 7.0
    radius_m: float = 4.0


@dataclass(frozen=True, slots=True)
class WorldSpec:
    """What to put in the world; positions are local NED metres."""

    n_min_m: float = -300.0
    n_max_m: float = 300.0
    e_min_m: float = -300.0
    e_max_m: float = 300.0
    res_m: float = 0.15
    roads: tuple[Road, ...] = ()
    bridges: tuple[Bridge, ...] = ()
    tree_rows: tuple[TreeRow, ...] = ()
    n_buildings: int = 40
    n_tree_clusters: int = 25
    roof_height_m: float = 9.0
    canopy_height_m: float = 8.0
    sun_azimuth_rad: float = np.radians(135.0)
    sun_elevation_rad: float = np.radians(50.0)

    def __post_init__(self) -> None:
        if not (self.n_max_m > self.n_min_m and self.e_max_m > self.e_min_m):
            raise ValueError("WorldSpec: bounds must satisfy n_max_m > n_min_m and e_max_m > e_min_m")
        if not 0.02 <= self.res_m <= 1.0:
            raise ValueError(f"WorldSpec.res_m must be in [0.02, 1.0], got {self.res_m}")
        if not 0 < self.sun_elevation_rad <= np.pi / 2:
            raise ValueError(f"WorldSpec.sun_elevation_rad must be in (0, pi/2], got {self.sun_elevation_rad}")

    def shadow_offset_ne_m(self, height_m: float) -> np.ndarray:
        """Where the shadow of a point ``height_m`` up falls, relative to its foot."""
        length = height_m / np.tan(self.sun_elevation_rad)
        return -length * np.array([np.cos(self.sun_azimuth_rad), np.sin(self.sun_azimuth_rad)])


@dataclass(frozen=True, slots=True)
class Layer:
    """An elevated RGBA texture on the plane ``down = -height_m`` (alpha 0..255)."""

    height_m: float
    bgra: np.ndarray


@dataclass(frozen=True, slots=True)
class World:
    spec: WorldSpec
    ground_bgr: np.ndarray
    layers: tuple[Layer, ...]
    a_ne_from_map: np.ndarray = field(repr=False)

    def ne_to_map(self, ne_m: np.ndarray) -> np.ndarray:
        """(n,2) north/east metres -> (n,2) map pixel (u, v)."""
        p = np.asarray(ne_m, dtype=float).reshape(-1, 2)
        u = (p[:, 1] - self.spec.e_min_m) / self.spec.res_m
        v = (self.spec.n_max_m - p[:, 0]) / self.spec.res_m
        return np.column_stack([u, v])


# --------------------------------------------------------------------------- textures


def _noise(shape: tuple[int, int], cell_px: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth value noise in [-1, 1] with features about ``cell_px`` across."""
    h, w = shape
    gh, gw = max(2, int(h / cell_px) + 2), max(2, int(w / cell_px) + 2)
    grid = rng.uniform(-1.0, 1.0, size=(gh, gw)).astype(np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)


def _fbm(shape: tuple[int, int], cells_px: tuple[float, ...], rng: np.random.Generator) -> np.ndarray:
    out = np.zeros(shape, np.float32)
    total = 0.0
    for i, c in enumerate(cells_px):
        wgt = 0.6**i
        out += wgt * _noise(shape, c, rng)
        total += wgt
    return out / total


def _shade(img: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """Multiply every channel by a per-pixel gain, saturating (cv2 is ~5x faster than numpy here)."""
    g = gain.astype(np.float32, copy=False)
    return cv2.multiply(img, cv2.merge([g] * img.shape[2]), dtype=cv2.CV_8U)


def polyline_arc(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex of a polyline."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _dashes(points_ne: np.ndarray, dash_m: float, gap_m: float) -> list[np.ndarray]:
    """Split a polyline into dash segments (for lane marks)."""
    s = polyline_arc(points_ne)
    out = []
    t = 0.0
    while t < s[-1]:
        a, b = t, min(t + dash_m, s[-1])
        ts = np.linspace(a, b, 3)
        pts = np.column_stack([np.interp(ts, s, points_ne[:, 0]), np.interp(ts, s, points_ne[:, 1])])
        out.append(pts)
        t += dash_m + gap_m
    return out


def _offset_polyline(points_ne: np.ndarray, offset_m: float) -> np.ndarray:
    """Polyline shifted sideways (positive = right of the direction of travel)."""
    d = np.gradient(points_ne, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-12
    right = np.column_stack([-d[:, 1], d[:, 0]])  # heading yaw + 90 deg: (dn, de) -> (-de, dn)
    return points_ne + offset_m * right


def build_world(spec: WorldSpec, seed: int) -> World:
    """Render the ground map and its layers, deterministically from ``seed``."""
    rng = np.random.default_rng([seed, 101])
    res = spec.res_m
    w = int(round((spec.e_max_m - spec.e_min_m) / res))
    h = int(round((spec.n_max_m - spec.n_min_m) / res))
    a = np.array([[0.0, -res, spec.n_max_m], [res, 0.0, spec.e_min_m], [0.0, 0.0, 1.0]])

    def to_px(ne: np.ndarray) -> np.ndarray:
        p = np.asarray(ne, dtype=float).reshape(-1, 2)
        return np.column_stack([(p[:, 1] - spec.e_min_m) / res, (spec.n_max_m - p[:, 0]) / res])

    def ipts(ne: np.ndarray) -> np.ndarray:
        return np.round(to_px(ne) * 16).astype(np.int32)  # 4 fractional bits for shift=4

    # Fields: a jittered grid of parcels, each its own crop colour and row direction.
    ground = np.zeros((h, w, 3), np.uint8)
    palette = np.array(
        [[60, 110, 80], [50, 130, 110], [70, 120, 140], [40, 90, 60], [90, 140, 150], [80, 100, 90]],
        np.float32,
    )
    parcel_m = 45.0
    ny, nx = int(np.ceil(h * res / parcel_m)) + 1, int(np.ceil(w * res / parcel_m)) + 1
    yy, xx = np.meshgrid(np.arange(ny) * parcel_m / res, np.arange(nx) * parcel_m / res, indexing="ij")
    jit = rng.uniform(-0.3, 0.3, size=(2, ny, nx)) * parcel_m / res
    gx, gy = xx + jit[0], yy + jit[1]
    for i in range(ny - 1):
        for j in range(nx - 1):
            quad = np.array(
                [[gx[i, j], gy[i, j]], [gx[i, j + 1], gy[i, j + 1]], [gx[i + 1, j + 1], gy[i + 1, j + 1]], [gx[i + 1, j], gy[i + 1, j]]]
            )
            col = palette[rng.integers(len(palette))] * rng.uniform(0.85, 1.15)
            cv2.fillConvexPoly(ground, np.round(quad * 16).astype(np.int32), col.tolist(), cv2.LINE_AA, 4)
    # Crop rows: oriented stripes modulate brightness.
    ang = rng.uniform(0, np.pi)
    k_rows = np.float32(2 * np.pi * res / 1.6)
    phase = np.arange(w, dtype=np.float32)[None, :] * np.float32(np.cos(ang)) + np.arange(h, dtype=np.float32)[:, None] * np.float32(np.sin(ang))
    rows = np.sin(phase * k_rows)
    del phase
    rows_mask = (_noise((h, w), 120.0 / res, rng) > 0.1).astype(np.float32)
    rows_mask = cv2.GaussianBlur(rows_mask, (0, 0), 3)
    gain = 1.0 + 0.22 * _fbm((h, w), (60.0 / res, 12.0 / res, 3.0 / res, 0.8 / res), rng) + 0.08 * rows * rows_mask
    ground = _shade(ground, gain)
    # Speckle: bushes and stones, the small high-contrast texture FAST corners live on.
    n_spk = int(w * h * res * res / 12.0)
    spk = to_px(np.column_stack([rng.uniform(spec.n_min_m, spec.n_max_m, n_spk), rng.uniform(spec.e_min_m, spec.e_max_m, n_spk)]))
    spk_r = np.round(rng.uniform(0.15, 0.6, n_spk) / res * 16).astype(int)
    spk_c = rng.uniform(0.55, 1.35, n_spk)
    ui, vi = np.clip(spk.astype(int), 0, [w - 1, h - 1]).T
    cols = np.clip(ground[vi, ui].astype(float) * spk_c[:, None], 0, 255).tolist()
    for u, v, r, col in zip((spk[:, 0] * 16).astype(int).tolist(), (spk[:, 1] * 16).astype(int).tolist(), spk_r.tolist(), cols):
        cv2.circle(ground, (u, v), r, col, -1, cv2.LINE_AA, 4)

    # Roads: asphalt, edge lines, dashed centre line.
    road_mask = np.zeros((h, w), np.uint8)
    for road in spec.roads:
        pts = np.asarray(road.points_ne_m, dtype=float)
        wid = int(round(road.width_m / res))
        cv2.polylines(road_mask, [ipts(pts)], False, 255, wid, cv2.LINE_8, 4)
    asphalt = np.clip(95 + 18 * _fbm((h, w), (8.0 / res, 1.5 / res, 0.4 / res), rng), 0, 255).astype(np.uint8)
    m = road_mask > 0
    ground[m] = np.repeat(asphalt[m][:, None], 3, axis=1)
    for road in spec.roads:
        pts = np.asarray(road.points_ne_m, dtype=float)
        dense = _densify(pts, 2.0)
        lw = max(1, int(round(0.15 / res)))
        for side in (-1, 1):
            edge = _offset_polyline(dense, side * (road.width_m / 2 - 0.4))
            cv2.polylines(ground, [ipts(edge)], False, (225, 225, 225), lw, cv2.LINE_AA, 4)
        for dash in _dashes(dense, 3.0, 6.0):
            cv2.polylines(ground, [ipts(dash)], False, (235, 235, 235), lw, cv2.LINE_AA, 4)
        for k in range(1, road.lanes):
            for side in (-1, 1):
                lane = _offset_polyline(dense, side * k * road.lane_width_m)
                for dash in _dashes(lane, 3.0, 6.0):
                    cv2.polylines(ground, [ipts(dash)], False, (230, 230, 230), lw, cv2.LINE_AA, 4)
    keep_out = cv2.dilate(road_mask, np.ones((3, 3), np.uint8), iterations=max(1, int(6 / res / 1.5)))

    # Elevated layers.
    roofs = np.zeros((h, w, 4), np.uint8)
    canopy = np.zeros((h, w, 4), np.uint8)
    bridges = np.zeros((h, w, 4), np.uint8)
    shadow = np.zeros((h, w), np.uint8)

    # Buildings: dark footprint on the ground (walls seen from above), textured roof on top.
    roof_cols = [(70, 70, 150), (110, 110, 120), (150, 150, 160), (60, 80, 110), (170, 160, 140)]
    for _ in range(spec.n_buildings):
        for _try in range(20):
            cn, ce = rng.uniform(spec.n_min_m + 20, spec.n_max_m - 20), rng.uniform(spec.e_min_m + 20, spec.e_max_m - 20)
            ln, wd = rng.uniform(8, 24), rng.uniform(7, 16)
            hd = rng.uniform(0, np.pi)
            quad = _rect_ne((cn, ce), ln, wd, hd)
            px = to_px(quad).astype(int)
            if px.min() < 0 or px[:, 0].max() >= w or px[:, 1].max() >= h:
                continue
            if keep_out[np.clip(px[:, 1], 0, h - 1), np.clip(px[:, 0], 0, w - 1)].any() or keep_out[to_px([(cn, ce)])[0, 1].astype(int), to_px([(cn, ce)])[0, 0].astype(int)]:
                continue
            cv2.fillConvexPoly(ground, ipts(quad), (45, 45, 50), cv2.LINE_AA, 4)
            off = spec.shadow_offset_ne_m(spec.roof_height_m)
            hull = cv2.convexHull(ipts(np.vstack([quad, quad + off])).reshape(-1, 1, 2))
            cv2.fillConvexPoly(shadow, hull, 255, cv2.LINE_AA, 4)
            col = np.array(roof_cols[rng.integers(len(roof_cols))], float)
            cv2.fillConvexPoly(roofs, ipts(quad), (*col.tolist(), 255), cv2.LINE_AA, 4)
            # A ridge and a few roof fixtures (AC units) for texture.
            mid_a, mid_b = (quad[0] + quad[3]) / 2, (quad[1] + quad[2]) / 2
            cv2.line(roofs, tuple(ipts(mid_a)[0]), tuple(ipts(mid_b)[0]), (*(col * 0.7).tolist(), 255), max(1, int(0.3 / res)), cv2.LINE_AA, 4)
            for _f in range(int(rng.integers(1, 4))):
                fx = quad[0] + rng.uniform(0.2, 0.8) * (quad[1] - quad[0]) + rng.uniform(0.2, 0.8) * (quad[3] - quad[0])
                cv2.fillConvexPoly(roofs, ipts(_rect_ne(tuple(fx), 1.6, 1.2, hd)), (200, 200, 205, 255), cv2.LINE_AA, 4)
            keep_out = cv2.fillConvexPoly(keep_out, ipts(quad), 255, cv2.LINE_8, 4)
            break

    # Trees: clusters in the fields and rows along roads; canopies overhang the road.
    def plant(cn: float, ce: float, r: float) -> None:
        c = to_px([(cn, ce)])[0]
        rp = r / res
        base = np.array([40, 95, 55], float) * rng.uniform(0.8, 1.2)
        cv2.circle(canopy, (int(c[0] * 16), int(c[1] * 16)), int(rp * 16), (*base.tolist(), 255), -1, cv2.LINE_AA, 4)
        for _b in range(6):
            o = rng.normal(0, rp * 0.35, 2)
            cv2.circle(canopy, (int((c[0] + o[0]) * 16), int((c[1] + o[1]) * 16)), int(rp * rng.uniform(0.3, 0.6) * 16), (*(base * rng.uniform(0.7, 1.3)).tolist(), 255), -1, cv2.LINE_AA, 4)
        s = to_px([np.array([cn, ce]) + spec.shadow_offset_ne_m(spec.canopy_height_m)])[0]
        cv2.circle(shadow, (int(s[0] * 16), int(s[1] * 16)), int(rp * 16), 255, -1, cv2.LINE_AA, 4)

    for _ in range(spec.n_tree_clusters):
        cn, ce = rng.uniform(spec.n_min_m, spec.n_max_m), rng.uniform(spec.e_min_m, spec.e_max_m)
        for _t in range(int(rng.integers(3, 9))):
            tn, te = cn + rng.normal(0, 8), ce + rng.normal(0, 8)
            p = to_px([(tn, te)])[0].astype(int)
            if 0 <= p[0] < w and 0 <= p[1] < h and not keep_out[p[1], p[0]]:
                plant(tn, te, rng.uniform(2.5, 4.5))
    for row in spec.tree_rows:
        a0, b0 = np.asarray(row.start_ne_m, float), np.asarray(row.end_ne_m, float)
        n = max(1, int(np.linalg.norm(b0 - a0) / row.spacing_m))
        for t in np.linspace(0, 1, n + 1):
            p = a0 + t * (b0 - a0) + rng.normal(0, 0.8, 2)
            plant(p[0], p[1], row.radius_m * rng.uniform(0.85, 1.15))

    for br in spec.bridges:
        quad = _rect_ne(br.centre_ne_m, br.length_m, br.width_m, br.heading_rad)
        cv2.fillConvexPoly(bridges, ipts(quad), (150, 150, 150, 255), cv2.LINE_AA, 4)
        for side in (0, 2):
            a0, b0 = quad[side], quad[(side + 1) % 4]
            cv2.line(bridges, tuple(ipts(a0)[0]), tuple(ipts(b0)[0]), (210, 210, 215, 255), max(1, int(0.4 / res)), cv2.LINE_AA, 4)
        off = spec.shadow_offset_ne_m(br.height_m)
        cv2.fillConvexPoly(shadow, ipts(quad + off), 255, cv2.LINE_AA, 4)

    # Shadows darken the ground (cast by everything elevated).
    sh = cv2.GaussianBlur(shadow, (0, 0), max(0.5, 0.3 / res)).astype(np.float32) / 255.0
    ground = _shade(ground, 1.0 - 0.45 * sh)

    layers = []
    for height, tex, cells in (
        (spec.roof_height_m, roofs, (4.0 / res, 0.5 / res)),
        (spec.canopy_height_m, canopy, (2.0 / res, 0.5 / res)),
    ):
        if tex[..., 3].any():
            g = 1.0 + 0.25 * _fbm((h, w), cells, rng)
            tex[..., :3] = _shade(tex[..., :3], g)
            layers.append(Layer(float(height), tex))
    for br in spec.bridges:
        if bridges[..., 3].any():
            bridges[..., :3] = _shade(bridges[..., :3], 1.0 + 0.12 * _fbm((h, w), (1.0 / res,), rng))
            layers.append(Layer(float(br.height_m), bridges))
            break
    return World(spec, ground, tuple(layers), a)


def _rect_ne(centre: tuple[float, float], length_m: float, width_m: float, heading_rad: float) -> np.ndarray:
    """Corners (4,2) of a rectangle: front-left, front-right, back-right, back-left."""
    f = np.array([np.cos(heading_rad), np.sin(heading_rad)])
    r = np.array([-np.sin(heading_rad), np.cos(heading_rad)])
    c = np.asarray(centre, dtype=float)
    hl, hw = length_m / 2, width_m / 2
    return np.array([c + hl * f - hw * r, c + hl * f + hw * r, c - hl * f + hw * r, c - hl * f - hw * r])


def _densify(points: np.ndarray, step_m: float) -> np.ndarray:
    s = polyline_arc(points)
    ts = np.linspace(0, s[-1], max(2, int(s[-1] / step_m) + 1))
    return np.column_stack([np.interp(ts, s, points[:, 0]), np.interp(ts, s, points[:, 1])])
