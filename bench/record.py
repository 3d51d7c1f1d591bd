"""Flight-record benchmark: ``python -m bench.record [--frames N] [--json]``.

* **Overhead.** The pipeline over a simulated scenario's frames held in memory (with the
  telemetry prior), as fast as it goes, without and with recording at defaults (every frame's
  JPEG coded on a helper thread and decoded for the pipeline, every topic serialised and
  written on the writer thread): wall time per frame, best of ``--repeats`` alternating runs.
  Also the CPU time recording adds (all threads) and what JPEG coding would cost on the loop
  thread, and MOTA with and without (the pipeline sees the decoded JPEG's luma when recording).
* **Size.** Bytes per frame of the frame topics from that run, plus the per-second bytes of
  telemetry, raw MAVLink and diagnostics from a real-time flight of the built-in demo, scaled
  to 10 minutes at 25 fps: an extrapolation (a real 10-minute sim flight takes 10 minutes).
* **Replay.** ``logs.replay.replay`` of both records: identical or not.

Writes the ``bench.record`` section of docs/benchmarks.md unless ``--frames`` is given.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.report import BENCHMARKS_MD, provenance, write_section

__all__ = ["main"]


def _frames(name: str, n: int | None):
    from sitl.render import Simulator
    from sitl.scenarios import build
    from sitl.telemetry import telemetry_at_frames
    from tracking.prior import telemetry_prior

    sc = build(name, n_frames=n)
    sim = Simulator(sc)
    tel = telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    out = []
    for k in range(sc.n_frames):
        f = sim.render(k)
        prior = telemetry_prior(sim.k, r_bc, tel[k - 1], tel[k]) if k else None
        out.append((f, prior))
        if (k + 1) % 100 == 0:
            print(f"bench.record: rendered {k + 1}/{sc.n_frames} frames of {name}", file=sys.stderr)
    return sc, out


def _paced(frames, fps: float, due: dict):
    """The frames as a camera delivers them: frame k no earlier than start + k / fps."""
    from tracking.types import Frame

    t0 = time.perf_counter() + 0.05
    for f, _ in frames:
        t = t0 + f.index / fps
        wait = t - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        due[f.index] = t
        yield Frame(f.index, f.t_ns, f.image_bgr)


def _run(frames, recorder=None, fps: float | None = None):
    """One pass; returns (wall s, process CPU s, published rows, wall s inside Pipeline.step,
    per-frame latency s from delivery to tracks). ``fps`` paces delivery (None: as fast as it goes)."""
    from logs.recorder import CodedFrames, FrameRecord
    from companion.sources import SourceInfo
    from logs.recorder import flight_metadata
    from tracking.pipeline import Pipeline
    from tracking.tracker import published
    from tracking.types import Frame

    pipe = Pipeline()
    priors = {f.index: p for f, p in frames}
    truths = {f.index: f.truth for f, _ in frames}
    due: dict[int, float] = {}
    src = _paced(frames, fps, due) if fps else (Frame(f.index, f.t_ns, f.image_bgr) for f, _ in frames)
    rows = []
    latency = []
    c0, t0 = time.process_time(), time.perf_counter()
    if recorder is not None:
        info = SourceInfo("sim:bench", "sim", 25.0, len(frames), (frames[0][0].image_bgr.shape[1], frames[0][0].image_bgr.shape[0]))
        recorder.open(flight_metadata(info, pipe.config, recorder.config))
        it = CodedFrames(src, recorder.config.jpeg_quality)
    else:
        it = ((f, None) for f in src)
    step_s = 0.0
    for frame, jpeg in it:
        ts = time.perf_counter()
        res = pipe.step(frame, priors[frame.index])
        step_s += time.perf_counter() - ts
        if fps:
            latency.append(time.perf_counter() - due[frame.index])
        rows += [[frame.index, t.id, *t.xywh_px] for t in published(res.tracks)]
        if recorder is not None:
            recorder.record_frame(FrameRecord(frame.index, frame.t_ns, (frame.image_bgr.shape[1], frame.image_bgr.shape[0]), jpeg, res,
                                              priors[frame.index], latency_ms=res.timings_ms["total"], truth=truths[frame.index]))
    if recorder is not None:
        it.close()
        recorder.close()
    return time.perf_counter() - t0, time.process_time() - c0, np.array(rows, float).reshape(-1, 6), step_s, np.array(latency)


def _run_frames(frames, priors):
    from tracking.pipeline import Pipeline
    from tracking.tracker import published

    pipe = Pipeline()
    rows = []
    for f, p in zip(frames, priors):
        res = pipe.step(f, p)
        rows += [[f.index, t.id, *t.xywh_px] for t in published(res.tracks)]
    return np.array(rows, float).reshape(-1, 6)


def _topic_bytes(path: Path) -> tuple[dict[str, int], dict[str, int]]:
    from logs.reader import FlightReader

    r = FlightReader(path, decode=False)
    size: dict[str, int] = {}
    for topic, _, data in r:
        size[topic] = size.get(topic, 0) + len(data)
    return size, r.counts


def _stored_bytes(path: Path, keep) -> int:
    """Bytes the messages of the topics ``keep(topic)`` take in an MCAP written with the recorder's
    settings (zstd chunks of the default size): their share of a real file, compression included."""
    from mcap.writer import CompressionType, Writer

    from logs.reader import FlightReader
    from logs.recorder import RecorderConfig

    buf = io.BytesIO()
    w = Writer(buf, chunk_size=RecorderConfig().chunk_size_bytes, compression=CompressionType.ZSTD)
    w.start()
    ch: dict[str, int] = {}
    for topic, t, data in FlightReader(path, decode=False):
        if keep(topic):
            if topic not in ch:
                ch[topic] = w.register_channel(topic, "json", 0)
            w.add_message(ch[topic], t, data, t)
    w.finish()
    return len(buf.getvalue())


def _mota(frames, rows) -> float:
    from tracking.evaluation import mot_metrics

    gt = [[f.index, vid, *box] for f, _ in frames for vid, box, vis, iv in
          zip(f.truth.ids, f.truth.xywh_px, f.truth.visibility, f.truth.in_view) if iv and vis > 0]
    if not gt and not len(rows):
        return float("nan")  # a run too short to have anything to score
    return mot_metrics(np.array(gt, float).reshape(-1, 6), rows, 0.5).mota


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.record", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="pan-convoy")
    p.add_argument("--frames", type=int, default=None, help="shorter run (does not write docs/benchmarks.md)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--demo-frames", type=int, default=250, help="frames of the real-time demo flight for the telemetry/MAVLink rate")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    import cv2

    from companion.app import run_builtin_demo
    from logs.recorder import FlightRecorder, RecorderConfig, encode_jpeg, pipeline_image
    from logs.replay import replay
    from logs import schemas as S

    sc, frames = _frames(args.scenario, args.frames)
    n = len(frames)
    cfg = RecorderConfig()
    with tempfile.TemporaryDirectory() as d:
        base, rec = [], []
        rec_cpu, base_cpu = [], []
        base_step, rec_step = [], []
        load = [os.getloadavg()[0]]
        for i in range(args.repeats):
            w, c, base_rows, st, _ = _run(frames)
            base.append(w), base_cpu.append(c), base_step.append(st)
            r = FlightRecorder(cfg, path=Path(d) / f"offline{i}.mcap")
            w, c, rec_rows, st, _ = _run(frames, r)
            rec.append(w), rec_cpu.append(c), rec_step.append(st)
            load.append(os.getloadavg()[0])
            assert r.error is None and not r.stats().dropped, r.stats()
            print(f"bench.record: pass {i + 1}: {min(base) / n * 1e3:.2f} ms/frame without, {min(rec) / n * 1e3:.2f} with", file=sys.stderr)
        # at the camera's rate (25 fps), every frame recorded: what the pipeline and the latency pay
        paced: dict[str, dict[str, float]] = {}
        for i in range(max(1, (args.repeats + 1) // 2)):  # best of alternating runs, as above
            for mode in ("without", "with"):
                r = FlightRecorder(cfg, path=Path(d) / "paced.mcap") if mode == "with" else None
                _, c, _, st, lat = _run(frames, r, fps=sc.fps)
                got = {"step_ms": st / n * 1e3, "cpu_ms": c / n * 1e3, "latency_ms": float(np.median(lat)) * 1e3,
                       "latency_p95_ms": float(np.percentile(lat, 95)) * 1e3}
                if mode not in paced or got["step_ms"] < paced[mode]["step_ms"]:
                    paced[mode] = got
                print(f"bench.record: paced {mode} pass {i + 1}: {got}", file=sys.stderr)
            load.append(os.getloadavg()[0])
        path = Path(d) / "offline0.mcap"
        t0 = time.perf_counter()
        rep_offline = replay(path)
        replay_s = time.perf_counter() - t0
        sizes, counts = _topic_bytes(path)
        file_bytes = path.stat().st_size
        frame_stored = _stored_bytes(path, lambda t: t in S.FRAME_TOPICS)
        # JPEG coding on the loop thread (what the helper thread saves it)
        imgs = [f.image_bgr for f, _ in frames[:100]]
        t0 = time.perf_counter()
        for im in imgs:
            pipeline_image(encode_jpeg(im, cfg.jpeg_quality))
        code_ms = (time.perf_counter() - t0) / len(imgs) * 1e3
        # a real-time flight: telemetry, MAVLink and diagnostics per second
        demo = FlightRecorder(cfg, path=Path(d) / "demo.mcap")
        print("bench.record: flying the built-in demo (real time) ...", file=sys.stderr)
        run_builtin_demo(args.scenario, n_frames=args.demo_frames, out=io.StringIO(), install_signal_handlers=False, recorder=demo)
        dsz, dcnt = _topic_bytes(demo.path)
        other_stored = _stored_bytes(demo.path, lambda t: t not in S.FRAME_TOPICS)
        from logs.reader import read_flight

        df = read_flight(demo.path, [S.TRACKS])
        tr = df.topic(S.TRACKS)
        demo_s = (tr[-1][0] - tr[0][0]) / 1e9
        rep_demo = replay(demo.path)

    # image size by scenario (25 frames each, every 10th frame): the scene decides the JPEG size
    from sitl.render import Simulator
    from sitl.scenarios import build, names

    by_scene = {}
    for name in names():
        ssc = build(name)
        sim = Simulator(ssc)
        ks = range(0, ssc.n_frames, max(1, ssc.n_frames // 25))
        kb = float(np.mean([len(encode_jpeg(sim.render(k).image_bgr, cfg.jpeg_quality)) for k in ks])) / 1024
        by_scene[name] = round(kb, 1)
        print(f"bench.record: {name}: {kb:.1f} KB/frame", file=sys.stderr)

    # the two ways to give live and replay the same pixels: quality vs accuracy vs size
    import cv2

    from logs.recorder import code_frame

    sweep = []
    for q in (50, 75, 90):
        coded = [(code_frame(f, q), p) for f, p in frames]
        kb = float(np.mean([len(j) for (_, j), _ in coded])) / 1024
        pipe_rows = _run_frames([c for (c, _), _ in coded], [p for _, p in coded])
        sweep.append({"quality": q, "kb_per_frame": round(kb, 1), "mota": round(_mota(frames, pipe_rows), 4)})
        print(f"bench.record: quality {q}: {kb:.1f} KB/frame, MOTA {sweep[-1]['mota']:.3f}", file=sys.stderr)
    t0 = time.perf_counter()
    pngs = [cv2.imencode(".png", cv2.cvtColor(f.image_bgr, cv2.COLOR_BGR2GRAY), [cv2.IMWRITE_PNG_COMPRESSION, 1])[1] for f, _ in frames[::24]]
    png_ms = (time.perf_counter() - t0) / len(pngs) * 1e3
    png_kb = float(np.mean([len(b) for b in pngs])) / 1024

    frame_topics = set(S.FRAME_TOPICS)
    per_frame = sum(v for k, v in sizes.items() if k in frame_topics) / n
    image_per_frame = sizes.get(S.IMAGE, 0) / n
    other_topics = {k: v for k, v in dsz.items() if k not in frame_topics}
    per_s = sum(other_topics.values()) / demo_s
    stored_per_frame = frame_stored / n
    stored_per_s = other_stored / demo_s
    fps = sc.fps
    mb_10min = (stored_per_frame * fps * 600 + stored_per_s * 600) / 1e6
    b, r = min(base) / n * 1e3, min(rec) / n * 1e3
    loop_own = min(w - st for w, st in zip(rec, rec_step)) / n * 1e3  # hand-over and enqueue, on the loop thread
    step_b, step_r = min(base_step) / n * 1e3, min(rec_step) / n * 1e3
    overhead = (r - b) / b * 100
    cpu_extra = (min(rec_cpu) - min(base_cpu)) / n * 1e3
    mota_raw, mota_rec = _mota(frames, base_rows), _mota(frames, rec_rows)
    pw, pr = paced["without"], paced["with"]
    paced_overhead = (pr["step_ms"] - pw["step_ms"]) / pw["step_ms"] * 100
    result = {
        "scenario": args.scenario, "frames": n, "fps": fps, "ms_per_frame_without": round(b, 3), "ms_per_frame_with": round(r, 3),
        "overhead_pct": round(overhead, 1), "loop_thread_recording_ms": round(loop_own, 3), "step_ms_without": round(step_b, 3),
        "step_ms_with": round(step_r, 3), "load_avg_1min": [round(x, 2) for x in load],
        "paced": paced, "paced_overhead_pct": round(paced_overhead, 1), "extra_cpu_ms_per_frame": round(cpu_extra, 3), "jpeg_code_ms_on_loop_thread": round(code_ms, 3),
        "jpeg_quality": cfg.jpeg_quality, "image_kb_per_frame": round(image_per_frame / 1024, 2), "frame_topics_kb_per_frame": round(per_frame / 1024, 2),
        "other_kb_per_s": round(per_s / 1024, 2), "stored_kb_per_frame": round(stored_per_frame / 1024, 2),
        "stored_other_kb_per_s": round(stored_per_s / 1024, 2), "file_kb_per_frame": round(file_bytes / n / 1024, 2), "mb_per_10_min": round(mb_10min, 1),
        "mota_without": round(mota_raw, 4), "mota_with": round(mota_rec, 4), "replay_identical_offline": rep_offline.identical,
        "replay_identical_realtime": rep_demo.identical, "replay_ms_per_frame": round(replay_s / n * 1e3, 2),
        "demo_frames": len(tr), "demo_s": round(demo_s, 1), "other_topics_bytes": other_topics, "image_kb_by_scenario": by_scene,
        "quality_sweep": sweep, "lossless_luma_png_kb_per_frame": round(png_kb, 1), "lossless_luma_png_ms": round(png_ms, 2),
    }
    if args.json:
        print(json.dumps(result))
    rows = [
        "| measure | value | target |", "|---|---|---|",
        f"| **at the camera's rate ({sc.fps:g} fps), every frame recorded: Pipeline.step without / with** | "
        f"{pw['step_ms']:.2f} / {pr['step_ms']:.2f} ms/frame, **{paced_overhead:+.1f} %** | <= 10 % |",
        f"| at {sc.fps:g} fps: latency delivery to tracks, median (95 %) without / with | {pw['latency_ms']:.1f} ({pw['latency_p95_ms']:.1f}) / "
        f"{pr['latency_ms']:.1f} ({pr['latency_p95_ms']:.1f}) ms | |",
        f"| at {sc.fps:g} fps: process CPU per frame without / with | {pw['cpu_ms']:.2f} / {pr['cpu_ms']:.2f} ms | |",
        f"| as fast as possible: pipeline alone (wall, frames in memory) | {b:.2f} ms/frame | |",
        f"| as fast as possible: pipeline while recording at defaults | {r:.2f} ms/frame | |",
        f"| as fast as possible: recording overhead (worst case: both cores contended) | {overhead:+.1f} % of pipeline time | |",
        f"| of which on the loop thread (frame hand-over, enqueue) | {loop_own:.2f} ms/frame | |",
        f"| Pipeline.step alone, without / while recording (the rest: sharing 2 cores) | {step_b:.2f} / {step_r:.2f} ms/frame | |",
        f"| CPU recording adds (all threads) | {cpu_extra:.2f} ms/frame | |",
        f"| JPEG encode + luma decode, if it ran on the loop thread | {code_ms:.2f} ms/frame ({code_ms / b * 100:.0f} %) | |",
        f"| /camera/image at quality {cfg.jpeg_quality} | {image_per_frame / 1024:.1f} KB/frame | |",
        f"| all frame topics, as written / as stored (zstd chunks) | {per_frame / 1024:.1f} / {stored_per_frame / 1024:.1f} KB/frame | |",
        f"| telemetry + raw MAVLink + diagnostics (real-time demo), written / stored | {per_s / 1024:.1f} / {stored_per_s / 1024:.1f} KB/s | |",
        f"| **10-minute sim flight at 25 fps (extrapolated)** | **{mb_10min:.0f} MB** | <= 300 MB |",
        f"| **replay identical** | **{'yes' if rep_offline.identical else 'NO'}** offline ({n} frames), **{'yes' if rep_demo.identical else 'NO'}** real time ({len(tr)} frames) | yes |",
        f"| replay speed | {replay_s / n * 1e3:.1f} ms/frame | |",
        f"| MOTA without / with recording (pipeline sees the JPEG's luma) | {mota_raw:.3f} / {mota_rec:.3f} | |",
    ]
    non_image_mb = ((stored_per_frame - image_per_frame) * fps * 600 + stored_per_s * 600) / 1e6
    scene_rows = ["| scenario | JPEG KB/frame | 10 min at 25 fps (MB, with the other topics as above) |", "|---|---|---|"] + [
        f"| {k} | {v:.1f} | {v * 1024 * fps * 600 / 1e6 + non_image_mb:.0f} |" for k, v in by_scene.items()]
    md = [
        "## Flight record (`python -m bench.record`)", "",
        provenance("python -m bench.record"), "",
        f"1-minute load average before and after each pair of passes: {', '.join(f'{x:.1f}' for x in load)} (other work shared the "
        "2 cores when it is above ~1; the best pass of each kind is reported).", "",
        f"`sim:{args.scenario}`, {n} frames 640x480 rendered into memory first, telemetry prior; best of {args.repeats} alternating "
        "runs each way. Recording: JPEG coded on a helper thread and its luma decoded for the pipeline (so replay sees the "
        "same pixels), topics serialised, zstd-chunked and written on the writer thread, flushed and fsynced every 0.5 s. "
        f"The 10-minute size is extrapolated: {stored_per_frame / 1024:.1f} KB per frame as stored x {fps:g} fps x 600 s plus the "
        f"{stored_per_s / 1024:.1f} KB/s the non-frame topics take as stored, measured over a {demo_s:.0f} s real-time demo flight "
        f"({len(tr)} frames); the offline record itself is {file_bytes / n / 1024:.1f} KB per frame on disk.", "",
        *rows, "",
        f"The JPEG size depends on the scene (quality {cfg.jpeg_quality}, 25 frames spread over each scenario):", "",
        *scene_rows, "",
        "How the pipeline gets the recorded pixels. Chosen: it tracks the luma of the recorded JPEG (live and replay decode "
        "the same bytes). The alternative, recording its input losslessly (grey PNG, fastest level), would take "
        f"{png_kb:.0f} KB and {png_ms:.1f} ms a frame: {png_kb * 1024 * fps * 600 / 1e6:.0f} MB per 10 minutes on top of the "
        "JPEG. What the JPEG costs in accuracy (MOTA vs the simulator's truth, same frames and priors; unrecorded: "
        f"{mota_raw:.3f}):", "",
        "| JPEG quality | KB/frame | MOTA |", "|---|---|---|",
        *[f"| {x['quality']} | {x['kb_per_frame']:.1f} | {x['mota']:.3f} |" for x in sweep],
    ]
    text = "\n".join(md)
    print(text)
    if args.frames is None:
        write_section(BENCHMARKS_MD, "bench.record", text)
        print(f"wrote {BENCHMARKS_MD} (section bench.record)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
