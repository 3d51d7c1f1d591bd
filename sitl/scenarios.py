"""Named scenarios modelled on the paper's test conditions, seeded and deterministic.

| name | what it tests |
|---|---|
| ``out-of-view`` | the UAV follows two cars and pans away twice: the targets leave and return |
| ``pan-convoy`` | rapid pans while two convoys of look-alike cars pass each other |
| ``occlusion`` | a truck hides part of a look-alike car, trees and a bridge hide cars, light dims |
| ``orbit`` | a full orbit around an intersection: continuous viewpoint change, long shadows |
| ``busy`` | 32 vehicles on a street grid, with stops and starts, for load |

The seed changes textures and small offsets (start positions, speeds, wobble); the
structure of each scenario stays what its name promises.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import numpy as np

from sitl.effects import EffectsConfig
from sitl.flight import FlightScript, Mount, YawBump
from sitl.telemetry import TelemetryConfig
from sitl.vehicles import SpeedProfile, VehicleSpec
from sitl.world import Bridge, Road, TreeRow, WorldSpec
from tracking.geometry import intrinsic_matrix

__all__ = ["Scenario", "SCENARIOS", "build", "names"]


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    seed: int
    n_frames: int
    fps: float
    world: WorldSpec
    vehicles: tuple[VehicleSpec, ...]
    flight: FlightScript
    width_px: int = 640
    height_px: int = 480
    hfov_deg: float = 60.0
    effects: EffectsConfig = EffectsConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    lat0_deg: float = 30.4625  # near Eglin AFB, where VIVID was flown
    lon0_deg: float = -86.5495
    ground_amsl_m: float = 20.0
    start_unix_s: float = 1_765_000_000.0
    boot_ms_at_start: int = 120_000

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ValueError(f"Scenario.n_frames must be >= 1, got {self.n_frames}")
        if not 1 <= self.fps <= 240:
            raise ValueError(f"Scenario.fps must be in [1, 240], got {self.fps}")
        if not (16 <= self.width_px <= 4096 and 16 <= self.height_px <= 4096):
            raise ValueError(f"Scenario: image size must be in [16, 4096], got {self.width_px}x{self.height_px}")
        if not 10 <= self.hfov_deg <= 120:
            raise ValueError(f"Scenario.hfov_deg must be in [10, 120], got {self.hfov_deg}")
        ids = [v.vehicle_id for v in self.vehicles]
        if len(set(ids)) != len(ids):
            raise ValueError(f"Scenario.vehicles: ids must be unique, got {ids}")

    @property
    def duration_s(self) -> float:
        return (self.n_frames - 1) / self.fps

    def intrinsics(self) -> np.ndarray:
        return intrinsic_matrix(self.width_px, self.height_px, self.hfov_deg)

    def describe(self) -> dict:
        """What scenario.json holds: enough to interpret the video, gt.csv and the tlog."""
        k = self.intrinsics()
        m = self.flight.mount
        return {
            "scenario": self.name,
            "seed": self.seed,
            "n_frames": self.n_frames,
            "fps": self.fps,
            "width_px": self.width_px,
            "height_px": self.height_px,
            "hfov_deg": self.hfov_deg,
            "intrinsics": {"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2], "distortion": [0.0, 0.0, 0.0, 0.0, 0.0]},
            "camera_mount": {"roll_deg": m.roll_deg, "pitch_deg": m.pitch_deg, "yaw_deg": m.yaw_deg, "stabilised": m.stabilised},
            "start_time_unix_s": self.start_unix_s,
            "boot_ms_at_start": self.boot_ms_at_start,
            "frame_time": "frame k (1-based in gt.csv) is captured at start_time_unix_s + (k-1)/fps, time_boot_ms = boot_ms_at_start + 1000 (k-1)/fps",
            "origin": {"lat_deg": self.lat0_deg, "lon_deg": self.lon0_deg, "ground_amsl_m": self.ground_amsl_m},
            "telemetry": dataclasses.asdict(self.telemetry),
            "effects": dataclasses.asdict(self.effects),
            "vehicles": [{"id": v.vehicle_id, "kind": v.kind, "length_m": v.length_m, "width_m": v.width_m, "height_m": v.height_m} for v in self.vehicles],
        }


WHITE = (228, 228, 232)
SILVER = (175, 178, 182)
_COLOURS = [(40, 40, 170), (170, 90, 30), (30, 30, 30), (60, 150, 200), (90, 90, 90), (30, 120, 40), (200, 200, 60), WHITE, SILVER]


def _jit(rng: np.random.Generator, scale: float) -> float:
    return float(rng.uniform(-scale, scale))


def _out_of_view(seed: int, rng: np.random.Generator) -> Scenario:
    road = ((-400.0, 0.0), (400.0, 0.0))
    v = 10.0 * (1 + _jit(rng, 0.03))
    cars = (
        VehicleSpec(1, road, SpeedProfile.constant(v), start_m=250 + _jit(rng, 2), colour_bgr=WHITE),
        VehicleSpec(2, road, SpeedProfile.constant(v), start_m=236 + _jit(rng, 2), colour_bgr=(150, 60, 20)),
        VehicleSpec(3, tuple(reversed(road)), SpeedProfile.constant(8.0), start_m=330, kind="van", length_m=5.2, width_m=2.0, height_m=2.2, colour_bgr=(40, 40, 160)),
    )
    flight = FlightScript(
        waypoints=((0.0, -200.0, -3.0), (40.0, -200.0 + 40 * v, -3.0)),
        alt_knots=((0.0, 90.0),),
        yaw_mode="path",
        yaw_bumps=(YawBump(6.0, 1.5, 2.5, 100.0), YawBump(17.0, 1.5, 2.5, -100.0)),
        wobble_deg=1.0,
        wobble_phase=(_jit(rng, 3), _jit(rng, 3)),
        mount=Mount(pitch_deg=-60.0),
    )
    world = WorldSpec(n_min_m=-270, n_max_m=300, e_min_m=-160, e_max_m=160, roads=(Road(road),), n_buildings=14, n_tree_clusters=14)
    return Scenario("out-of-view", seed, 750, 25.0, world, cars, flight)


def _pan_convoy(seed: int, rng: np.random.Generator) -> Scenario:
    east = ((0.0, -300.0), (0.0, 300.0))
    west = tuple(reversed(east))
    va, vb = 13.0 * (1 + _jit(rng, 0.03)), 12.0 * (1 + _jit(rng, 0.03))
    a = tuple(VehicleSpec(1 + i, east, SpeedProfile.constant(va), start_m=205 - 12.0 * i + _jit(rng, 1), colour_bgr=WHITE) for i in range(4))
    b = tuple(VehicleSpec(5 + i, west, SpeedProfile.constant(vb), start_m=195 - 12.0 * i + _jit(rng, 1), colour_bgr=SILVER) for i in range(4))
    flight = FlightScript(
        waypoints=((0.0, -62.0, -20.0), (30.0, -62.0, 25.0)),
        alt_knots=((0.0, 100.0),),
        yaw_mode="fixed",
        yaw_deg=0.0,
        pan_amplitude_deg=15.0,
        pan_period_s=7.0,
        yaw_bumps=(YawBump(4.0, 0.6, 0.8, 35.0), YawBump(9.5, 0.5, 0.6, -40.0), YawBump(15.0, 0.6, 0.8, 35.0)),
        wobble_deg=1.2,
        wobble_phase=(_jit(rng, 3), _jit(rng, 3)),
        mount=Mount(pitch_deg=-58.0),
    )
    world = WorldSpec(n_min_m=-200, n_max_m=250, e_min_m=-250, e_max_m=250, roads=(Road(east),), n_buildings=25, n_tree_clusters=20)
    return Scenario("pan-convoy", seed, 600, 25.0, world, a + b, flight)


def _occlusion(seed: int, rng: np.random.Generator) -> Scenario:
    north = ((-300.0, 0.0), (300.0, 0.0))
    south = tuple(reversed(north))
    grey = (120, 122, 125)
    # The UAV flies up the east side looking west: the near (outer) northbound lane's
    # vehicles partly hide the far lane's look-alikes, and the roadside trees (at 8 m, between
    # the camera and the road) hide both in turn.
    cars = (
        VehicleSpec(1, north, SpeedProfile.constant(9.0), start_m=120 + _jit(rng, 1), lane_offset_m=1.75, colour_bgr=grey),
        VehicleSpec(2, north, SpeedProfile.constant(11.0), start_m=95 + _jit(rng, 1), lane_offset_m=5.25, colour_bgr=grey),
        VehicleSpec(3, north, SpeedProfile.constant(12.5), start_m=70 + _jit(rng, 1), lane_offset_m=5.25, kind="truck", length_m=9.0, width_m=2.5, height_m=3.5, colour_bgr=(210, 210, 215)),
        VehicleSpec(4, north, SpeedProfile(((0.0, 10.0), (12.0, 10.0), (14.0, 0.0), (17.0, 0.0), (19.0, 10.0))), start_m=104, lane_offset_m=1.75, colour_bgr=grey),
        VehicleSpec(5, south, SpeedProfile.constant(10.0), start_m=300, lane_offset_m=1.75, colour_bgr=(40, 40, 170)),
        VehicleSpec(6, south, SpeedProfile.constant(10.0), start_m=340, lane_offset_m=5.25, colour_bgr=(30, 30, 30)),
    )
    flight = FlightScript(
        waypoints=((0.0, -180.0, 45.0), (30.0, 120.0, 45.0)),
        alt_knots=((0.0, 60.0), (12.0, 60.0), (18.0, 75.0)),
        yaw_mode="fixed",
        yaw_deg=-90.0,
        wobble_deg=1.0,
        wobble_phase=(_jit(rng, 3), _jit(rng, 3)),
        mount=Mount(pitch_deg=-48.0),
    )
    world = WorldSpec(
        n_min_m=-260, n_max_m=260, e_min_m=-200, e_max_m=120,
        roads=(Road(north, lanes=2),),
        tree_rows=(TreeRow((-110.0, 9.5), (-80.0, 9.5), spacing_m=8.0, radius_m=4.0), TreeRow((10.0, 10.0), (30.0, 10.0), spacing_m=9.0)),
        bridges=(Bridge((60.0, 0.0), 30.0, 9.0, np.pi / 2, 6.0),),
        n_buildings=18, n_tree_clusters=14,
    )
    fx = EffectsConfig(exposure_knots=((0.0, 1.0), (9.0, 1.0), (13.0, 0.55), (19.0, 0.55), (23.0, 1.0)))
    return Scenario("occlusion", seed, 700, 25.0, world, cars, flight, effects=fx)


def _orbit(seed: int, rng: np.random.Generator) -> Scenario:
    ns = ((-300.0, 2.0), (300.0, 2.0))
    ew = ((-2.0, -300.0), (-2.0, 300.0))
    turn = ((-200.0, 0.25), (-4.0, 0.25), (-4.0, 200.0))
    stop_go = SpeedProfile(((0.0, 8.0), (6.0, 8.0), (8.0, 0.0), (12.0, 0.0), (14.0, 9.0)))
    cars = (
        VehicleSpec(1, ns, stop_go, start_m=235 + _jit(rng, 2), lane_offset_m=1.75, colour_bgr=(40, 40, 170)),
        VehicleSpec(2, tuple(reversed(ew)), SpeedProfile.constant(9.0), start_m=230 + _jit(rng, 2), lane_offset_m=1.75, colour_bgr=WHITE),
        VehicleSpec(3, turn, SpeedProfile.constant(7.0), start_m=150 + _jit(rng, 2), lane_offset_m=1.75, kind="van", length_m=5.2, width_m=2.0, height_m=2.2, colour_bgr=(60, 150, 200)),
        VehicleSpec(4, ew, SpeedProfile.constant(8.5), start_m=215 + _jit(rng, 2), lane_offset_m=1.75, colour_bgr=(30, 30, 30)),
    )
    flight = FlightScript(
        orbit_centre_ne_m=(0.0, 0.0),
        orbit_radius_m=80.0,
        orbit_rate_deg_s=8.0,
        orbit_phase_deg=200.0 + _jit(rng, 5),
        alt_knots=((0.0, 80.0),),
        yaw_mode="centre",
        wobble_deg=1.0,
        wobble_phase=(_jit(rng, 3), _jit(rng, 3)),
        mount=Mount(pitch_deg=-45.0),
    )
    world = WorldSpec(
        n_min_m=-260, n_max_m=260, e_min_m=-260, e_max_m=260, roads=(Road(ns), Road(ew)),
        sun_elevation_rad=np.radians(28.0), sun_azimuth_rad=np.radians(240.0), n_buildings=30, n_tree_clusters=22,
    )
    return Scenario("orbit", seed, 750, 25.0, world, cars, flight)


def _loop(corners: list[tuple[float, float]], start_corner: int, laps: int) -> tuple[tuple[float, float], ...]:
    """A closed circuit through ``corners``, started at one of them and driven ``laps`` times."""
    c = corners[start_corner:] + corners[:start_corner]
    return tuple(c * laps + [c[0]])


def _busy(seed: int, rng: np.random.Generator) -> Scenario:
    """Traffic circulating around the blocks of a street grid, so 20+ vehicles stay in view."""
    ns_e, ew_n = (-50.0, 0.0, 50.0), (-40.0, 0.0, 40.0)
    roads = tuple(Road(((-300.0, e), (300.0, e)), lanes=2) for e in ns_e) + tuple(Road(((n, -300.0), (n, 300.0)), lanes=2) for n in ew_n)
    outer = [(40.0, -50.0), (40.0, 50.0), (-40.0, 50.0), (-40.0, -50.0)]  # clockwise seen from above
    quarters = [
        [(40.0, -50.0), (40.0, 0.0), (0.0, 0.0), (0.0, -50.0)],
        [(40.0, 0.0), (40.0, 50.0), (0.0, 50.0), (0.0, 0.0)],
        [(0.0, 0.0), (0.0, 50.0), (-40.0, 50.0), (-40.0, 0.0)],
        [(0.0, -50.0), (0.0, 0.0), (-40.0, 0.0), (-40.0, -50.0)],
    ]
    loops: list[tuple[list, float, float, bool]] = [  # corners, speed, lane offset, stop-and-go
        (outer, 10.0, 5.25, False),
        (list(reversed(outer)), 8.0, 5.25, True),
    ] + [(q if i % 2 else list(reversed(q)), float(rng.uniform(6.0, 9.0)), 1.75, i == 2) for i, q in enumerate(quarters)]
    counts = (8, 8, 4, 4, 4, 4)
    vehicles = []
    for (corners, v, lane, stop_go), count in zip(loops, counts):
        route = _loop(corners, int(rng.integers(4)), laps=4)
        perimeter = sum(np.hypot(corners[i][0] - corners[i - 1][0], corners[i][1] - corners[i - 1][1]) for i in range(4))
        t0 = float(rng.uniform(4.0, 10.0))
        speed = SpeedProfile(((0.0, v), (t0, v), (t0 + 2.0, 0.0), (t0 + 5.0, 0.0), (t0 + 7.0, v))) if stop_go else SpeedProfile.constant(v)
        phase = float(rng.uniform(0, perimeter / count))
        for j in range(count):
            i = len(vehicles)
            kind = "truck" if i % 8 == 3 else ("van" if i % 6 == 1 else "car")
            dims = {"car": (4.5, 1.8, 1.5), "van": (5.2, 2.0, 2.2), "truck": (9.0, 2.5, 3.5)}[kind]
            vehicles.append(
                VehicleSpec(
                    i + 1, route, speed, start_m=phase + j * perimeter / count, lane_offset_m=lane,
                    length_m=dims[0], width_m=dims[1], height_m=dims[2],
                    colour_bgr=_COLOURS[int(rng.integers(len(_COLOURS)))], kind=kind,
                )
            )
    flight = FlightScript(
        waypoints=((0.0, -8.0, -6.0), (20.0, 8.0, 6.0)),
        alt_knots=((0.0, 150.0),),
        yaw_mode="fixed",
        yaw_deg=float(rng.uniform(-10, 10)),
        wobble_deg=1.0,
        wobble_phase=(_jit(rng, 3), _jit(rng, 3)),
        mount=Mount(pitch_deg=-90.0),
    )
    world = WorldSpec(n_min_m=-200, n_max_m=200, e_min_m=-200, e_max_m=200, roads=roads, n_buildings=30, n_tree_clusters=20)
    return Scenario("busy", seed, 500, 25.0, world, tuple(vehicles), flight)


SCENARIOS: dict[str, Callable[[int, np.random.Generator], Scenario]] = {
    "out-of-view": _out_of_view,
    "pan-convoy": _pan_convoy,
    "occlusion": _occlusion,
    "orbit": _orbit,
    "busy": _busy,
}


def names() -> list[str]:
    return list(SCENARIOS)


def build(name: str, seed: int = 0, n_frames: int | None = None, **overrides) -> Scenario:
    """The named scenario for ``seed``; ``n_frames`` shortens (or lengthens) it.

    ``overrides`` replace Scenario fields (e.g. ``effects=EffectsConfig.clean()``).
    """
    if name not in SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    sc = SCENARIOS[name](seed, np.random.default_rng([seed, 11]))
    if n_frames is not None:
        overrides["n_frames"] = n_frames
    return dataclasses.replace(sc, **overrides) if overrides else sc
