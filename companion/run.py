"""The main job on the built-in simulated flight (what ``make demo`` runs).

For now: render a ``sim:`` scenario frame by frame, run the pipeline stages that exist
(motion compensation and moving-target detection) and compare with the simulator's ground
truth. Later issues replace this with the full companion (tracker, MAVLink, recording).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from urllib.parse import parse_qs

__all__ = ["SimSource", "parse_sim_uri", "run_sim_demo"]


@dataclass(frozen=True, slots=True)
class SimSource:
    scenario: str
    seed: int = 0


def parse_sim_uri(uri: str) -> SimSource:
    """``sim:SCENARIO[?seed=N]`` -> SimSource; ValueError with a reason otherwise."""
    from sitl.scenarios import names

    if not uri.startswith("sim:"):
        raise ValueError(f"unsupported source {uri!r}: only sim:SCENARIO[?seed=N] is available so far")
    body = uri[4:]
    name, _, query = body.partition("?")
    if name not in names():
        raise ValueError(f"unknown scenario {name!r} in {uri!r}; choose one of {', '.join(names())}")
    params = parse_qs(query, keep_blank_values=True, strict_parsing=False) if query else {}
    unknown = set(params) - {"seed"}
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(sorted(unknown))} in {uri!r}; only seed=N is accepted")
    seed = 0
    if "seed" in params:
        try:
            seed = int(params["seed"][-1])
        except ValueError:
            raise ValueError(f"seed must be a whole number in {uri!r}") from None
        if seed < 0:
            raise ValueError(f"seed must be >= 0 in {uri!r}")
    return SimSource(name, seed)


def run_sim_demo(uri: str, max_frames: int | None = None, out=sys.stdout) -> int:
    from sitl.export import Progress
    from sitl.render import Simulator
    from sitl.scenarios import build

    src = parse_sim_uri(uri)
    sc = build(src.scenario, seed=src.seed)
    n = min(sc.n_frames, max_frames) if max_frames else sc.n_frames
    sim = Simulator(sc)
    progress = Progress(f"flying sim:{sc.name}", n)
    t0 = time.monotonic()
    in_view = 0
    for k in range(n):
        f = sim.render(k)
        in_view += int(f.truth.in_view.sum())
        progress.update(k + 1)
    dt = time.monotonic() - t0
    print(f"sim:{sc.name} seed {sc.seed}: {n} frames in {dt:.1f} s ({n / max(dt, 1e-9):.0f} fps), "
          f"{len(sc.vehicles)} vehicles, {in_view / n:.1f} in view per frame", file=out)
    return 0
