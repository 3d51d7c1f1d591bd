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

__all__ = ["SimSource", "parse_sim_uri", "run_sim_demo", "run_offline"]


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
    """Fly a simulated scenario through the pipeline with the telemetry prior; print a summary."""
    import numpy as np

    from sitl.export import Progress
    from sitl.render import Simulator
    from sitl.scenarios import build
    from sitl.telemetry import telemetry_at_frames
    from tracking.geometry import iou_matrix
    from tracking.pipeline import Pipeline
    from tracking.prior import telemetry_prior
    from tracking.tracker import published
    from tracking.types import Frame

    src = parse_sim_uri(uri)
    sc = build(src.scenario, seed=src.seed)
    n = min(sc.n_frames, max_frames) if max_frames else sc.n_frames
    sim = Simulator(sc)
    tel = telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    pipeline = Pipeline()
    progress = Progress(f"flying sim:{sc.name}", n)
    t0 = time.monotonic()
    n_ok = n_det = n_hit = n_targets = 0
    track_ids: set[int] = set()
    ms = []
    for k in range(n):
        f = sim.render(k)
        prior = telemetry_prior(sim.k, r_bc, tel[k - 1], tel[k]) if k else None
        res = pipeline.step(Frame(k, f.t_ns, f.image_bgr), prior)
        ms.append(res.timings_ms["total"])
        n_ok += bool(res.motion is not None and res.motion.ok)
        t = f.truth
        targets = t.xywh_px[t.in_view & t.moving & (t.visibility >= 0.5)]
        n_targets += len(targets)
        n_det += len(res.detections)
        track_ids.update(tr.id for tr in published(res.tracks))
        if len(targets) and len(res.detections):
            n_hit += int(np.sum(iou_matrix(targets, res.detections.xywh_px).max(axis=1) >= 0.3))
        progress.update(k + 1)
    dt = time.monotonic() - t0
    print(
        f"sim:{sc.name} seed {sc.seed}: {n} frames in {dt:.1f} s including rendering; "
        f"pipeline {np.median(ms):.1f} ms/frame (median)\n"
        f"  motion estimated in {n_ok}/{max(n - 1, 1)} frame pairs; {n_det / n:.1f} detections per frame; "
        f"{n_hit}/{n_targets} visible moving vehicle-frames covered by a detection (IoU >= 0.3)\n"
        f"  {len(track_ids)} track IDs confirmed for {len(sc.vehicles)} simulated vehicles",
        file=out,
    )
    return 0


def run_offline(
    uri: str,
    *,
    resize: tuple[int, int] | None = None,
    max_frames: int | None = None,
    tracks_out=None,
    out=sys.stdout,
    recorder=None,
) -> int:
    """Run the pipeline over a source as fast as it goes; write confirmed tracks as MOTChallenge.

    Frame numbers are 1-based in source order and boxes are in the delivered (resized) frame's
    pixels. Tracks are written frame by frame, so an interrupted run keeps what it did. With a
    ``recorder`` (:class:`logs.recorder.FlightRecorder`) the flight is recorded and the pipeline
    sees each frame as the record holds it (see :func:`logs.recorder.pipeline_image`); a
    ``mcap:`` source replays with its recorded telemetry priors.
    """
    from companion.sources import open_source
    from logs.mot import MotTrackWriter
    from sitl.export import Progress
    from tracking.pipeline import Pipeline
    from tracking.tracker import published
    pipeline = Pipeline()
    writer = MotTrackWriter(tracks_out) if tracks_out is not None else None
    t0 = time.monotonic()
    n = 0
    ids: set[int] = set()
    coded = None
    notes: list[str] = []
    try:
        with open_source(uri, resize=resize) as src:
            total = src.info.n_frames or 0
            total = min(total, max_frames) if max_frames and total else (max_frames or total)
            progress = Progress(f"tracking {uri}", total) if total else None
            frames = iter(src)
            if recorder is not None:
                from logs.recorder import CodedFrames, flight_metadata

                if recorder.open(flight_metadata(src.info, pipeline.config, recorder.config)):
                    coded = frames = CodedFrames(src, recorder.config.jpeg_quality, exact=recorder.config.exact_replay)
            diag_at = time.monotonic()
            for item in frames:
                frame, jpeg = item if isinstance(item, tuple) else (item, None)
                if max_frames is not None and n >= max_frames:
                    break
                prior = src.prior(frame.index) if src.prior is not None else None
                res = pipeline.step(frame, prior)
                shown = [(t.id, t.xywh_px, t.confidence) for t in published(res.tracks)]
                ids.update(t[0] for t in shown)
                if writer is not None:
                    writer.write_frame(frame.index + 1, shown)
                if coded is not None:
                    from logs.recorder import FrameRecord

                    truth = src.truth(frame.index) if src.truth is not None else None
                    recorder.record_frame(FrameRecord(frame.index, frame.t_ns, src.info.size_px, jpeg, res, prior,
                                                      latency_ms=res.timings_ms["total"], truth=truth))
                    if time.monotonic() - diag_at >= 1.0:
                        diag_at = time.monotonic()
                        recorder.record_diagnostics({"frames_in": n + 1, "frames_processed": n + 1, "frames_dropped": 0,
                                                     "vision_errors": 0, "link_state": "off"})
                n += 1
                if progress is not None:
                    progress.update(n)
            notes = src.notes()
    finally:
        if coded is not None:
            coded.close()
        if writer is not None:
            writer.close()
        if recorder is not None and recorder.opened:
            recorder.record_diagnostics({"frames_in": n, "frames_processed": n, "frames_dropped": 0, "vision_errors": 0, "link_state": "off"})
            recorder.close()
    dt = time.monotonic() - t0
    where = f"; tracks written to {tracks_out} ({writer.rows} rows)" if writer is not None else ""
    if recorder is not None and recorder.path is not None:
        st = recorder.stats()
        where += f"; flight recorded to {st.path} ({st.bytes_written / 1e6:.1f} MB" + (f", {sum(st.dropped.values())} items dropped" if st.dropped else "") + ")"
        if st.error:
            where += f"; {st.error}"
    where += "".join(f"; {note}" for note in notes)
    print(f"{uri}: {n} frames in {dt:.1f} s ({n / max(dt, 1e-9):.0f} fps), {len(ids)} confirmed targets{where}", file=out)
    return 0
