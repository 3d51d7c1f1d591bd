"""Real-time latency benchmark: ``python -m bench.latency [--scenarios busy pan-convoy] [--frames N] [--runs 3] [--no-write]``.

For each scenario, over real MAVLink on 127.0.0.1: the built-in simulated ArduPilot and a
pymavlink ground station run in a child process (so their Python threads do not share our
interpreter lock, as on a real aircraft they would not share the companion's CPU time either);
the companion runs here in real time, rendering the camera from the vehicle's telemetry. Once
tracks are confirmed the ground station draws a TRACK_RECTANGLE around a moving vehicle (from
the simulator's truth, as an operator would pick a car on screen), and again whenever the
target has been IDLE for 2 s. The ground station asks for CAMERA_TRACKING_IMAGE_STATUS at
50 Hz (the fastest the camera serves) and GEO_STATUS at 10 Hz.

Measured:

* **latency**: capture time of a frame (the instant of the pose it is rendered at, on
  CLOCK_MONOTONIC, shared by both processes) to the first IMAGE_STATUS describing it arriving
  at the ground station (matched by its rectangle); split into the pipeline's own time and the
  rest (rendering, hand-over, selection, the status stream's schedule, the sockets);
* **drops**: frames rendered but replaced before the loop took them (the latest-frame policy);
* **GEO error**: each GEO_STATUS received, matched to its frame, against the true position of
  the simulated vehicle under the tracked box at that frame.

Each scenario and camera flies ``--runs`` times (3) and the tables show the flight with the
median p99 latency, beside every flight's p99 and drops: a real-time tail on a shared machine
moves by half between identical flights. Tables go to docs/benchmarks.md (section
``bench.latency``) unless ``--frames`` or ``--no-write``.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from bench.report import BENCHMARKS_MD, provenance, write_section

__all__ = ["run_scenario", "median_flight", "spread_table", "main"]

IMAGE_HZ, GEO_HZ = 50.0, 10.0
STAGES = ("motion", "detect", "track", "learn")  # StepResult.timings_ms keys (learn: P-N learning and re-capture)
TARGETS = {"p99_ms": 50.0, "drop_pct": 0.0, "geo_m": 5.0}


# --------------------------------------------------------------------------- the child: vehicle + ground station


def _ground_side(name: str, seed: int, n_frames: int | None, conn) -> None:
    """Child process: the simulated vehicle (TCP for the camera, UDP for the GCS) and the GCS."""
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "tests"))
    from companion.mavlink.dialect import mavlink2 as M
    from mavlink_gcs import Gcs
    from sitl.scenarios import build
    from sitl.vehicle import SimVehicle, VehicleConfig

    sc = build(name, seed=seed, n_frames=n_frames)
    conn.recv()  # "go": the companion has built its world; start the flight now
    v = SimVehicle(sc, ["tcpin:127.0.0.1:0", "udpin:127.0.0.1:0"], VehicleConfig(loop=False)).start()
    gcs = Gcs(f"udpout:127.0.0.1:{v.local_addresses()[1][1]}")
    conn.send(("port", v.local_addresses()[0][1], v._t0_s))  # flight time 0 on CLOCK_MONOTONIC
    camera = (1, M.MAV_COMP_ID_CAMERA)
    try:
        while True:
            msg = conn.recv()
            if msg[0] == "ready?":
                hb = gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == camera, msg[1])
                ok = hb is not None
                for mid, hz in ((M.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS, IMAGE_HZ), (M.MAVLINK_MSG_ID_CAMERA_TRACKING_GEO_STATUS, GEO_HZ)):
                    ack = gcs.command(camera, M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz) if ok else None
                    ok = ok and ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
                conn.send(("ready", ok))
            elif msg[0] == "select":
                ack = gcs.command(camera, M.MAV_CMD_CAMERA_TRACK_RECTANGLE, *msg[1])
                conn.send(("ack", None if ack is None else int(ack.result)))
            elif msg[0] == "stop":
                break
        rows = []
        for t, m in gcs.since(0, src=camera):
            if m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS":
                rows.append(("image", t, int(m.tracking_status), (m.rec_top_x, m.rec_top_y, m.rec_bottom_x, m.rec_bottom_y)))
            elif m.get_type() == "CAMERA_TRACKING_GEO_STATUS":
                rows.append(("geo", t, int(m.tracking_status), (int(m.lat), int(m.lon))))
        conn.send(("rows", rows))
    finally:
        gcs.close()
        v.stop()


# --------------------------------------------------------------------------- the companion side


@dataclass
class _FrameRow:
    index: int
    capture_s: float
    received_s: float
    done_s: float
    pipeline_ms: float
    rect: tuple[float, float, float, float] | None
    latlon_e7: tuple[int, int] | None
    geo_err_m: float | None
    n_in_view: int
    stages_ms: tuple[float, float, float]  # motion, detect, track


@dataclass
class Result:
    scenario: str
    mode: str
    height_m: float
    frames_in: int
    frames_processed: int
    frames_dropped: int
    seconds: float
    targets_in_view_mean: float
    targets_in_view_max: int
    tracks_mean: float
    latency_ms: np.ndarray  # capture -> first IMAGE_STATUS at the GCS, per matched frame
    camera_ms: np.ndarray  # capture -> the frame reaches the loop (the simulated camera: pose lag + rendering)
    loop_ms: np.ndarray  # the frame reaches the loop -> its status is handed to the MAVLink camera
    pipeline_ms: np.ndarray  # of which Pipeline.track (learning runs after the status is out)
    send_ms: np.ndarray  # status handed over -> IMAGE_STATUS at the GCS (stream schedule, sockets, the vehicle's routing)
    geo_err_m: np.ndarray
    stages_ms: np.ndarray  # (n processed, len(STAGES)) per-stage ms
    selections: int
    statuses_matched: int
    statuses_active: int
    notes: list[str] = field(default_factory=list)

    @property
    def drop_pct(self) -> float:
        return 100.0 * self.frames_dropped / max(self.frames_in, 1)


def _f32(v: float) -> float:
    return float(np.float32(v))


def _prerender(sc, out) -> tuple[list[bytes], list]:
    """Every frame of the scenario as JPEG (quality 95) and its truth, before the flight."""
    import cv2

    from sitl.render import Simulator

    sim = Simulator(sc)
    jpgs, truths = [], []
    for k in range(sc.n_frames):
        f = sim.render(k)
        jpgs.append(cv2.imencode(".jpg", f.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
        truths.append(f.truth)
        if (k + 1) % 100 == 0:
            print(f"  pre-rendered {k + 1}/{sc.n_frames} frames", file=out, flush=True)
    return jpgs, truths


def _replay(sc, jpgs: list[bytes], t0_s: float, stop: threading.Event):
    """The pre-rendered frames released in real time against the vehicle's flight clock (frame k
    at flight time k/fps, as rendered), stamped with CLOCK_MONOTONIC at release: a 25 fps camera."""
    import cv2

    from tracking.types import Frame

    for k, jpg in enumerate(jpgs):
        img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
        wait = t0_s + k / sc.fps - time.monotonic()
        if wait < -1.0 / sc.fps:
            continue  # we are more than a frame late (start-up): a camera would not have it either
        if wait > 0 and stop.wait(wait):
            return
        yield Frame(k, time.monotonic_ns(), img)


def run_scenario(name: str, seed: int = 0, n_frames: int | None = None, mode: str = "replay", out=sys.stderr) -> Result:
    """``mode`` "replay": pre-rendered frames at the scenario's 25 fps; "render": frames rendered
    live from the vehicle's telemetry (as ``make demo``), as fast as the renderer manages."""
    from companion.app import App, AppConfig, FrameReport, SelectionPolicy, scenario_camera
    from companion.mavlink import CameraLinkConfig, TargetState
    from companion.sources import Source, SourceInfo
    from sitl.render import Simulator
    from sitl.scenarios import build
    from tracking.geometry import iou_matrix, ned_from_geodetic

    sc = build(name, seed=seed, n_frames=n_frames)
    if mode == "replay":
        jpgs, truths = _prerender(sc, out)
    else:
        Simulator(sc)  # build (and cache) the world before the flight
    ctx = mp.get_context("spawn")
    here, there = ctx.Pipe()
    child = ctx.Process(target=_ground_side, args=(name, seed, n_frames, there), daemon=True)
    child.start()
    here.send(("go",))
    kind, tcp_port, t0_vehicle_s = here.recv()
    stop = threading.Event()
    link = CameraLinkConfig(image_status_hz=0.0, geo_status_hz=0.0)
    if mode == "replay":
        cfg = AppConfig(source=f"replay:{name}", mavlink=(f"tcp:127.0.0.1:{tcp_port}",), camera=scenario_camera(sc),
                        selection=SelectionPolicy.NONE, progress_interval_s=0, link=link)
        source = Source(SourceInfo(cfg.source, "live", sc.fps, None, (sc.width_px, sc.height_px)), _replay(sc, jpgs, t0_vehicle_s, stop))
    else:
        cfg = AppConfig(source=f"sim:{name}?seed={seed}" + (f"&frames={n_frames}" if n_frames else ""), mavlink=(f"tcp:127.0.0.1:{tcp_port}",),
                        selection=SelectionPolicy.NONE, sim_loop=False, progress_interval_s=0, link=link)
        source = None
    rows: list[_FrameRow] = []
    tracks_n: list[int] = []
    box: list[App] = []
    latest: list = [None]

    def truth_of(app, index: int):
        if mode == "replay":
            return truths[index]
        got = app.sim_camera.truth(index) if app.sim_camera is not None else None
        return got[1] if got is not None else None

    def observe(r: FrameReport) -> None:
        done = r.processed_s
        app = box[0]
        truth = truth_of(app, r.frame.index)
        latest[0] = truth
        n_view = int(np.sum(truth.in_view & (truth.visibility > 0.2))) if truth is not None else 0  # type: ignore[attr-defined]
        tracks_n.append(sum(1 for t in r.result.tracks if t.state.name in ("CONFIRMED", "COASTING")))
        st = r.status
        rect = tuple(_f32(v) for v in st.rect_norm) if st.state is not TargetState.IDLE and st.rect_norm is not None else None
        latlon = geo = None
        if st.has_geo and r.selection.track is not None and truth is not None:
            latlon = (int(round(st.lat_deg * 1e7)), int(round(st.lon_deg * 1e7)))
            ious = iou_matrix(np.array([r.selection.track.xywh_px]), truth.xywh_px)[0]  # type: ignore[attr-defined]
            i = int(np.argmax(ious)) if len(ious) else -1
            if i >= 0 and ious[i] >= 0.1:
                n, e = ned_from_geodetic(st.lat_deg, st.lon_deg, sc.lat0_deg, sc.lon0_deg)
                tn, te = truth.centre_ne_m[i]  # type: ignore[attr-defined]
                geo = math.hypot(float(n) - tn, float(e) - te)
        tm = r.result.timings_ms
        rows.append(_FrameRow(r.frame.index, r.frame.t_ns / 1e9, r.received_s, done, float(tm.get("total", math.nan)) - float(tm.get("learn", 0.0)), rect, latlon, geo, n_view,
                              tuple(float(tm.get(k, math.nan)) for k in STAGES)))  # type: ignore[arg-type]

    app = App(cfg, out=out, scenario=sc if source is None else None, source=source, observer=observe, stop_event=stop)
    box.append(app)
    codes: list[int] = []
    th = threading.Thread(target=lambda: codes.append(app.run()), name="app", daemon=True)
    t0 = time.monotonic()
    th.start()
    here.send(("ready?", 15.0))
    kind, ready = here.recv()
    if not ready:
        app.stop()
        th.join(10)
        here.send(("stop",))
        raise RuntimeError(f"{name}: the ground station never heard the camera or could not set its streams")
    selections, idle_since = 0, None
    while th.is_alive():
        time.sleep(0.1)
        s = app.stats()
        if s.target_state is TargetState.IDLE and s.tracks_confirmed:
            idle_since = idle_since or time.monotonic()
            if selections == 0 or time.monotonic() - idle_since > 2.0:
                rect = _pick(latest[0], sc)
                if rect is not None:
                    here.send(("select", rect))
                    kind, result = here.recv()
                    selections += result == 0
                    idle_since = time.monotonic()
        else:
            idle_since = None
    th.join()
    dt = time.monotonic() - t0
    here.send(("stop",))
    kind, gcs_rows = here.recv()
    child.join(10)
    s = app.stats()
    parts, matched, active = _latencies(rows, [g for g in gcs_rows if g[0] == "image"])
    geo_by_latlon = {r.latlon_e7: r.geo_err_m for r in rows if r.latlon_e7 is not None and r.geo_err_m is not None}
    geo = np.array([geo_by_latlon[g[3]] for g in gcs_rows if g[0] == "geo" and g[3] in geo_by_latlon])
    n_view = np.array([r.n_in_view for r in rows]) if rows else np.zeros(1)
    height = float(sc.flight.alt_knots[0][1])
    notes = [] if codes == [0] else [f"app exit code {codes}"]
    return Result(name, mode, height, s.frames_in, s.frames_processed, s.frames_dropped, dt, float(n_view.mean()), int(n_view.max()),
                  float(np.mean(tracks_n)) if tracks_n else 0.0, *parts, geo, np.array([r.stages_ms for r in rows]).reshape(-1, len(STAGES)),
                  selections, matched, active, notes)


def _pick(truth, sc) -> tuple[float, float, float, float] | None:
    """A TRACK_RECTANGLE (normalised) around the largest moving, well visible vehicle in the newest processed frame."""
    if truth is None:
        return None
    ok = truth.in_view & (truth.visibility > 0.8) & (truth.speed_m_s > 2.0)
    if not np.any(ok):
        return None
    xywh = truth.xywh_px[ok]
    x, y, w, h = xywh[int(np.argmax(xywh[:, 2] * xywh[:, 3]))]
    W, H = sc.width_px, sc.height_px
    m = 6.0
    return (max(0.0, (x - m) / W), max(0.0, (y - m) / H), min(1.0, (x + w + m) / W), min(1.0, (y + h + m) / H))


def _latencies(rows: list[_FrameRow], images: list) -> tuple[tuple[np.ndarray, ...], int, int]:
    """First arrival of each frame's status, split: ((total, camera, loop, pipeline, send) ms, matched, active statuses)."""
    by_rect: dict[tuple, list[_FrameRow]] = {}
    for r in rows:
        if r.rect is not None:
            by_rect.setdefault(r.rect, []).append(r)
    first: dict[int, float] = {}
    active = 0
    for _, t_rx, status, rect in images:
        if status == 0:  # IDLE
            continue
        active += 1
        cands = [r for r in by_rect.get(tuple(_f32(v) for v in rect), ()) if r.done_s <= t_rx + 1e-4]
        if not cands:
            continue
        r = max(cands, key=lambda r: r.done_s)
        first.setdefault(r.index, t_rx)
    idx = {r.index: r for r in rows}
    got = [(idx[i], t) for i, t in first.items()]
    ms = lambda xs: np.array(xs, dtype=float) * 1e3  # noqa: E731
    parts = (ms([t - r.capture_s for r, t in got]), ms([r.received_s - r.capture_s for r, _ in got]), ms([r.done_s - r.received_s for r, _ in got]),
             np.array([r.pipeline_ms for r, _ in got], dtype=float), ms([t - r.done_s for r, t in got]))
    return parts, len(first), active


# --------------------------------------------------------------------------- report


def _pct(a: np.ndarray, q: float) -> str:
    return f"{np.percentile(a, q):.1f}" if len(a) else "-"


def table(results: list[Result]) -> str:
    head = ("| scenario | camera | height | frames rendered / processed | dropped | targets in view (mean / max) | capture → status at GCS p50 / p99 ms "
            "| camera: capture → frame in (sim: pose lag + render) | frame in → status out | of which Pipeline.track | status out → GCS | frames matched | GEO error median / p95 / max m (n) |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in results:
        geo = f"{np.median(r.geo_err_m):.2f} / {np.percentile(r.geo_err_m, 95):.2f} / {r.geo_err_m.max():.2f} ({len(r.geo_err_m)})" if len(r.geo_err_m) else "-"
        cam = "25 fps replay" if r.mode == "replay" else "rendered from telemetry"
        lines.append(f"| `sim:{r.scenario}` | {cam} | {r.height_m:.0f} m | {r.frames_in} / {r.frames_processed} | {r.frames_dropped} ({r.drop_pct:.1f}%) "
                     f"| {r.targets_in_view_mean:.1f} / {r.targets_in_view_max} | {_pct(r.latency_ms, 50)} / {_pct(r.latency_ms, 99)} "
                     + "".join(f"| {_pct(a, 50)} / {_pct(a, 99)} " for a in (r.camera_ms, r.loop_ms, r.pipeline_ms, r.send_ms))
                     + f"| {r.statuses_matched} | {geo} |")
    return head + "\n".join(lines) + "\n"


def stage_table(results: list[Result]) -> str:
    """Where the pipeline's time goes: each stage's p50 / p99, and its mean share in the slowest 5% of frames."""
    head = ("| scenario | camera | " + " | ".join(f"{s} p50 / p99 ms" for s in STAGES)
            + " | slowest 5% of frames: total, " + " / ".join(STAGES) + " mean ms |\n"
            + "|---|---|" + "---|" * len(STAGES) + "---|\n")
    lines = []
    for r in results:
        st = r.stages_ms
        if not len(st):
            continue
        tot = st.sum(axis=1)
        slow = st[tot >= np.percentile(tot, 95)]
        cam = "25 fps replay" if r.mode == "replay" else "rendered from telemetry"
        cells = " | ".join(f"{np.percentile(st[:, i], 50):.1f} / {np.percentile(st[:, i], 99):.1f}" for i in range(len(STAGES)))
        lines.append(f"| `sim:{r.scenario}` | {cam} | {cells} | >= {np.percentile(tot, 95):.1f}: "
                     f"{' / '.join(f'{v:.1f}' for v in slow.mean(axis=0))} |")
    return head + "\n".join(lines) + "\n"


def verdict(results: list[Result]) -> str:
    out = []
    for r in results:
        p99 = float(np.percentile(r.latency_ms, 99)) if len(r.latency_ms) else math.nan
        geo = float(np.max(r.geo_err_m)) if len(r.geo_err_m) else math.nan
        out.append(f"`{r.scenario}` ({r.mode}): p99 {p99:.1f} ms ({'meets' if p99 <= TARGETS['p99_ms'] else 'misses'} <= 50 ms); "
                   f"drops {r.drop_pct:.1f}% ({'meets' if r.frames_dropped == 0 else 'misses'} no drops); "
                   f"GEO max {geo:.2f} m ({'meets' if geo <= TARGETS['geo_m'] else 'misses'} <= 5 m)" + (f"; {'; '.join(r.notes)}" if r.notes else ""))
    return "\n".join(f"- {line}" for line in out) + "\n"


def _p99(r: Result) -> float:
    return float(np.percentile(r.latency_ms, 99)) if len(r.latency_ms) else math.inf


def median_flight(flights: list[Result]) -> Result:
    """The flight with the median p99 latency (the lower middle for an even count; a flight
    with no matched status counts as the slowest): one real-time flight's tail is mostly
    what else the machine did meanwhile, so a single flight can neither pass nor fail it."""
    if not flights:
        raise ValueError("median_flight: no flights")
    return sorted(flights, key=_p99)[(len(flights) - 1) // 2]


def spread_table(flights: list[list[Result]], shown: list[Result]) -> str:
    """Each flight's p99 latency and drops, per scenario and camera; the one shown in bold."""
    head = ("| scenario | camera | p99 ms of each flight | dropped % of each flight |\n|---|---|---|---|\n")
    lines = []
    for fl, pick in zip(flights, shown):
        cam = "25 fps replay" if pick.mode == "replay" else "rendered from telemetry"
        mark = lambda r, text: f"**{text}**" if r is pick else text  # noqa: E731
        lines.append(f"| `sim:{pick.scenario}` | {cam} | " + ", ".join(mark(r, f"{_p99(r):.1f}") for r in fl) + " | "
                     + ", ".join(mark(r, f"{r.drop_pct:.1f}") for r in fl) + " |")
    return head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.latency", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenarios", nargs="+", default=["busy", "pan-convoy"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--modes", nargs="+", choices=["replay", "render"], default=["replay", "render"],
                   help="replay: pre-rendered frames at 25 fps; render: rendered live from telemetry (render-limited)")
    p.add_argument("--frames", type=int, default=None, help="shorten each flight (then docs/benchmarks.md is not written)")
    p.add_argument("--no-write", action="store_true", help="print only")
    p.add_argument("--runs", type=int, default=3,
                   help="flights per scenario and camera; the tables show the flight with the median p99 latency")
    args = p.parse_args(argv)
    if args.runs < 1:
        print("bench.latency: --runs must be >= 1", file=sys.stderr)
        return 2
    results, flights = [], []
    load0 = os.getloadavg()[0]
    for mode in args.modes:
        for name in args.scenarios:
            fl = []
            for k in range(args.runs):
                print(f"bench.latency: flying sim:{name} in real time ({mode}), flight {k + 1} of {args.runs} ...",
                      file=sys.stderr, flush=True)
                fl.append(run_scenario(name, args.seed, args.frames, mode))
                print(table(fl[-1:]), file=sys.stderr, flush=True)
            flights.append(fl)
            results.append(median_flight(fl))
    load = (f"Load average (1 min) of the machine: {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end "
            f"({os.cpu_count()} CPUs); other work on the machine inflates the tails.\n\n")
    runs = (f"Each scenario and camera flew {args.runs} times, one after another; the tables show the flight with the "
            f"median p99 latency (in bold below).\n\n" + spread_table(flights, results) + "\n") if args.runs > 1 else ""
    text = (load + runs + table(results) + "\n" + verdict(results) + "\nWhere the pipeline's time goes (all processed frames "
            "of the flights shown):\n\n" + stage_table(results))
    print(text)
    if args.frames is None and not args.no_write:
        cmd = ("python -m bench.latency" + (f" --scenarios {' '.join(args.scenarios)}" if args.scenarios != ["busy", "pan-convoy"] else "")
               + (f" --runs {args.runs}" if args.runs != 3 else ""))
        section = ("## Real-time latency over MAVLink (`python -m bench.latency`)\n\n"
                   "Built-in simulated ArduPilot and a pymavlink ground station (in a child process) on 127.0.0.1, the companion "
                   "in real time at 640x480, 25 fps, the camera rendered from the vehicle's telemetry. The ground station selects a "
                   f"moving vehicle with TRACK_RECTANGLE and asks for IMAGE_STATUS at {IMAGE_HZ:g} Hz, GEO_STATUS at {GEO_HZ:g} Hz. "
                   "Latency: frame capture (the pose instant) to the first IMAGE_STATUS describing that frame at the ground station; "
                   "*rest* = latency minus the pipeline's own time (rendering the frame, hand-over, the stream schedule, sockets). The app reports each frame once `Pipeline.track` returns and learns from it afterwards (`Pipeline.learn`), so learning delays a frame only when the previous one's learning is still running as it arrives (in *frame in → status out*). "
                   "Targets: p99 <= 50 ms, no drops at 25 fps with up to 10 targets, GEO error <= 5 m at 100 m.\n\n"
                   + provenance(cmd) + "\n\n" + text)
        write_section(BENCHMARKS_MD, "bench.latency", section)
        print(f"wrote {BENCHMARKS_MD}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
