"""Multi-target tracking benchmark: ``python -m bench.track [--json] [--scenarios ...] [--frames N]``.

* Every simulated scenario: MOTA, IDF1, ID switches, fragmentations (py-motmetrics, IoU 0.5)
  of the confirmed tracks against the simulator's ground truth (rows with conf 1), with the
  telemetry prior. ``--seeds 0,1,2,3`` runs each scenario once per seed and reports the mean
  with the range of MOTA and IDF1 across seeds: one seed's figures move by up to 0.3 MOTA
  (orbit: 0.05 on seed 0, 0.33 on seed 1), more than most changes they are meant to judge.
* egtest01 (frames resized to 640x480, automatic initialisation) and truck4: the paper's recall
  and average overlap with the initialisation delay and mean IoU, beside the paper's MTD row and
  OpenCV's trackers initialised with the ground-truth box, run on the same frames in this run.

This configuration (no P-N learning) is the paper's MTD baseline. Tables go to
docs/benchmarks.md (section ``bench.track``) unless ``--frames`` shortens the runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from bench.datasets import DatasetError, data_root, read_uav123_groundtruth, read_vivid_groundtruth, require_sequence
from bench.report import BENCHMARKS_MD, provenance, sequence_arguments, write_section
from tracking.evaluation import mot_metrics, score_auto_initialised, score_single_target
from tracking.motion import HomographyPrior
from tracking.pipeline import Pipeline, PipelineConfig
from tracking.tracker import published
from sitl.scenarios import Scenario

__all__ = ["RunOutput", "SimClip", "render_scenario", "run_clip", "run_sim", "run_source", "score_peers",
           "parse_seeds", "summarise_seeds", "main"]

MTD = PipelineConfig(learning=None)
"""What this script measures: the paper's MTD baseline (``PipelineConfig()`` is now the full P-N system)."""

PUBLISHED = {"egtest01": {"name": "paper MTD (Eglin1)", "recall": 1.0, "overlap_pct": 83.8}}


@dataclass(frozen=True, slots=True)
class RunOutput:
    rows: np.ndarray  # (m, 6) frame (0-based), id, x, y, w, h of published tracks
    n_frames: int
    ms_per_frame: float
    # Per frame: each stage's CPU ms (StepResult.timings_ms keys) and the number of published tracks.
    timings_ms: dict[str, np.ndarray] = field(default_factory=dict)
    live_tracks: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))


@dataclass(frozen=True, slots=True)
class SimClip:
    """A scenario rendered once, so several trackers can be fed the very same pixels.

    ``frames_path`` is an ``.npy`` of shape (n, h, w, 3) uint8 (``bench._peer_worker`` reads it
    as ``{"kind": "npy"}``); ``priors[k]`` is the telemetry homography from frame k-1 to k
    (NaN for frame 0) and ``grounds[k]`` frame k's image-to-ground homography from the same
    telemetry; ``gt`` rows are frame, vehicle id, x, y, w, h, visibility of every vehicle in
    view with visibility > 0.
    """

    scenario: Scenario
    frames_path: Path
    t_ns: np.ndarray
    priors: np.ndarray
    gt: np.ndarray
    grounds: np.ndarray


class _Recorder:
    """Collects what run_* report: published rows, per-stage CPU ms, live tracks, step CPU ms."""

    def __init__(self) -> None:
        self.rows: list[list[float]] = []
        self.ms: list[float] = []
        self.stages: dict[str, list[float]] = {}
        self.live: list[int] = []

    def step(self, pipe: Pipeline, frame, prior=None):
        t0 = time.thread_time()
        res = pipe.step(frame, prior)
        self.ms.append((time.thread_time() - t0) * 1e3)  # CPU time: other load stays out
        shown = _published(res, frame.index)
        self.rows += shown
        self.live.append(len(shown))
        for key, v in res.timings_ms.items():
            self.stages.setdefault(key, []).append(v)
        return res

    def output(self, n_frames: int) -> RunOutput:
        return RunOutput(np.array(self.rows, float).reshape(-1, 6), n_frames,
                         float(np.median(self.ms)) if self.ms else float("nan"),
                         {k: np.array(v) for k, v in self.stages.items()}, np.array(self.live, dtype=int))


def _published(result, k: int) -> list[list[float]]:
    return [[k, t.id, *t.xywh_px] for t in published(result.tracks)]


def _progress(label: str, k: int, n: int) -> None:
    if n and (k + 1) % max(1, n // 10) == 0 or k + 1 == n:
        print(f"{label}: {k + 1}/{n} frames", file=sys.stderr)


def render_scenario(scenario: Scenario, out_dir: Path, label: str = "bench render") -> SimClip:
    """Render every frame of ``scenario`` into ``out_dir/frames.npy`` with its ground truth and
    telemetry priors (the same noisy telemetry ``sitl.export`` writes to the tlog)."""
    from sitl.render import Simulator
    from sitl.telemetry import telemetry_at_frames
    from tracking.prior import telemetry_prior

    sc = scenario
    sim = Simulator(sc)
    tel = telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    path = Path(out_dir) / "frames.npy"
    frames = np.lib.format.open_memmap(path, mode="w+", dtype=np.uint8, shape=(sc.n_frames, sc.height_px, sc.width_px, 3))
    priors = np.full((sc.n_frames, 3, 3), np.nan)
    grounds = np.full((sc.n_frames, 3, 3), np.nan)
    t_ns = np.zeros(sc.n_frames, dtype=np.int64)
    gt = []
    for k in range(sc.n_frames):
        f = sim.render(k)
        frames[k] = f.image_bgr
        t_ns[k] = f.t_ns
        if k:
            p = telemetry_prior(sim.k, r_bc, tel[k - 1], tel[k])
            priors[k], grounds[k] = p.H, p.ground_from_image
        t = f.truth
        for vid, box, vis, iv in zip(t.ids, t.xywh_px, t.visibility, t.in_view):
            if iv and vis > 0:
                gt.append([k, vid, *box, vis])
        _progress(f"{label} {sc.name}", k, sc.n_frames)
    frames.flush()
    del frames
    return SimClip(sc, path, t_ns, priors, np.array(gt, float).reshape(-1, 7), grounds)


def run_clip(clip: SimClip, config: PipelineConfig | None = None, use_prior: bool = True,
             label: str = "bench.track") -> RunOutput:
    """Our tracker on a rendered clip, with the telemetry prior (``confident=True``) unless
    ``use_prior`` is False. Stage timings use the thread's CPU clock."""
    from tracking.types import Frame

    frames = np.load(clip.frames_path, mmap_mode="r")
    pipe = Pipeline(config, clock=time.thread_time)
    rec = _Recorder()
    n = len(frames)
    for k in range(n):
        g = clip.grounds[k] if np.all(np.isfinite(clip.grounds[k])) else None
        prior = HomographyPrior(clip.priors[k], confident=True, ground_from_image=g) if k and use_prior else None
        rec.step(pipe, Frame(k, int(clip.t_ns[k]), np.ascontiguousarray(frames[k])), prior)
        _progress(f"{label} {clip.scenario.name}", k, n)
    return rec.output(n)


def run_sim(name: str, seed: int, n_frames: int | None,
            config: PipelineConfig | None = None) -> tuple[RunOutput, np.ndarray]:
    """Our tracker on a simulated scenario; returns its rows and the ground-truth rows
    (frame, vehicle id, x, y, w, h, visibility) of every vehicle in view."""
    from sitl.scenarios import build

    with tempfile.TemporaryDirectory(prefix="bench-track-") as tmp:
        clip = render_scenario(build(name, seed=seed, n_frames=n_frames), Path(tmp), "bench.track render")
        return run_clip(clip, config), clip.gt


def run_source(uri: str, resize: tuple[int, int] | None, n_frames: int | None,
               config: PipelineConfig | None = None, label: str = "bench.track") -> RunOutput:
    from companion.sources import open_source

    pipe = Pipeline(config, clock=time.thread_time)
    rec = _Recorder()
    n = 0
    with open_source(uri, resize=resize) as src:
        total = src.info.n_frames if n_frames is None else min(n_frames, src.info.n_frames or n_frames)
        for frame in src:
            if n_frames is not None and frame.index >= n_frames:
                break
            rec.step(pipe, frame)
            n += 1
            _progress(f"{label} {uri}", frame.index, total or 0)
    return rec.output(n)


def score_peers(frames_spec: dict, gt_xywh: np.ndarray, init_frame: int = 0,
                trackers: tuple[str, ...] | None = None) -> dict[str, dict]:
    """OpenCV's trackers initialised with the ground-truth box on ``init_frame``, scored with
    the paper's metrics (``score_single_target``); each entry adds the peer's ``fps`` and
    ``error`` (a peer that raised)."""
    from bench.peers import PEERS, run_peers

    n = len(gt_xywh)
    out = {}
    spec = {**frames_spec, "max_frames": n}  # no frame past the ground truth is read
    for pname, res in run_peers(spec, gt_xywh[init_frame], init_frame, trackers or PEERS).items():
        boxes = res["boxes"][:n]
        boxes = np.vstack([boxes, np.full((n - len(boxes), 4), np.nan)])
        ps = score_single_target(gt_xywh, boxes, init_frame=init_frame).as_dict()
        ps["fps"] = res["fps"]
        ps["error"] = res["error"]
        out[pname] = ps
    return out


def _real_sequences(root: Path | None) -> list[dict]:
    """egtest01 at 640x480 (the paper's grid) and truck4 at its native 1280x720."""
    out = []
    try:
        seq = require_sequence("vivid/egtest01", root=root)
        out.append({"name": "egtest01", "uri": f"file:{seq.video_path}", "resize": (640, 480), "fps": 25.0,
                    "gt": read_vivid_groundtruth(seq.groundtruth_path),
                    "peer_frames": {"kind": "video", "path": str(seq.video_path), "resize": [640, 480]}})
    except DatasetError as e:
        print(f"bench.track: skipping egtest01: {e}", file=sys.stderr)
    try:
        seq = require_sequence("uav123/truck4", root=root)
        paths = sorted(str(p) for p in Path(seq.frames_dir).glob("*.jpg"))
        out.append({"name": "truck4", "uri": f"images:{seq.frames_dir}?fps=10", "resize": None, "fps": 10.0,
                    "gt": read_uav123_groundtruth(seq.groundtruth_path),
                    "peer_frames": {"kind": "images", "paths": paths, "resize": None}})
    except DatasetError as e:
        print(f"bench.track: skipping truck4: {e}", file=sys.stderr)
    return out


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` -> (0, 1, 2): distinct non-negative seeds, in the order given."""
    try:
        seeds = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct seeds >= 0, got {text!r}")
    return seeds


def summarise_seeds(per_seed: dict[int, dict]) -> dict:
    """One scenario's metrics over several seeds: the mean of each number over the seeds that
    have it (NaN where none has), the min and max of MOTA and IDF1, and the per-seed dicts
    under ``per_seed``."""
    first = next(iter(per_seed.values()))
    out: dict = {}
    for key, v in first.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            vals = np.array([float(m[key]) for m in per_seed.values()])
            out[key] = float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan")
    for key in ("mota", "idf1"):
        vals = np.array([float(m[key]) for m in per_seed.values()])
        vals = vals[np.isfinite(vals)]
        out[f"{key}_min"], out[f"{key}_max"] = (float(vals.min()), float(vals.max())) if len(vals) else (float("nan"),) * 2
    out["seeds"] = list(per_seed)
    out["per_seed"] = {str(k): v for k, v in per_seed.items()}
    return out


def _fmt(v, spec: str = ".2f") -> str:
    return "—" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)  # what the docs' provenance line names
    p = argparse.ArgumentParser(prog="python -m bench.track", description=__doc__.splitlines()[0])
    sequence_arguments(p, peers=True)
    p.add_argument("--seeds", type=parse_seeds, default=None,
                   help="comma-separated scenario seeds (overrides --seed): each scenario runs once per seed, "
                        "tables show the mean and the range of MOTA and IDF1")
    args = p.parse_args(argv)
    seeds = args.seeds or (args.seed,)
    cv2.setNumThreads(1)
    result: dict[str, dict] = {}
    several = len(seeds) > 1
    sim_lines = [
        "| scenario | frames | MOTA | IDF1 | ID switches | fragmentations | precision | recall | MOTA @0.3 | IDF1 @0.3 | ms/frame |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in [s for s in args.scenarios.split(",") if s]:
        per_seed = {}
        for seed in seeds:
            out, gt = run_sim(name, seed, args.frames, MTD)
            m = mot_metrics(gt, out.rows).as_dict()
            loose = mot_metrics(gt, out.rows, iou_threshold=0.3).as_dict()
            m.update(ms_per_frame=out.ms_per_frame, mota_iou03=loose["mota"], idf1_iou03=loose["idf1"])
            per_seed[seed] = m
        m = summarise_seeds(per_seed) if several else per_seed[seeds[0]]
        result[name] = m

        def ranged(key: str) -> str:
            return f"{_fmt(m[key])} ({_fmt(m[key + '_min'])} – {_fmt(m[key + '_max'])})" if several else _fmt(m[key])

        counts = (f"{m['id_switches']:.1f} | {m['fragmentations']:.1f}" if several
                  else f"{m['id_switches']} | {m['fragmentations']}")
        sim_lines.append(
            f"| {name} | {out.n_frames} | {ranged('mota')} | {ranged('idf1')} | {counts} | "
            f"{_fmt(m['precision'])} | {_fmt(m['recall'])} | {_fmt(m['mota_iou03'])} | {_fmt(m['idf1_iou03'])} | {m['ms_per_frame']:.1f} |"
        )
    real_lines = ["| sequence | tracker | recall | recall (all frames) | init frames | overlap % | mean IoU | fps |", "|---|---|---|---|---|---|---|---|"]
    if not args.no_real:
        for seq in _real_sequences(args.data or data_root()):
            gt = seq["gt"] if args.frames is None else seq["gt"][: args.frames]
            out = run_source(seq["uri"], seq["resize"], args.frames, MTD)
            s = score_auto_initialised(gt, out.rows).as_dict()
            s["fps"] = 1e3 / out.ms_per_frame
            entry = {"ours_mtd": s}
            real_lines.append(f"| {seq['name']} | ours, MTD configuration (auto-init) | {_fmt(s['recall'])} | {_fmt(s['recall_all'])} | {_fmt(s['init_frames'], 'd')} | {_fmt(s['overlap_pct'], '.1f')} | {_fmt(s['mean_iou'])} | {s['fps']:.0f} |")
            if seq["name"] in PUBLISHED:
                pub = PUBLISHED[seq["name"]]
                real_lines.append(f"| {seq['name']} | {pub['name']}, published | {pub['recall']:.2f} | — | — | {pub['overlap_pct']:.1f} | — | — |")
            if not args.no_peers:
                spec = dict(seq["peer_frames"])
                if args.frames is not None and spec["kind"] == "images":
                    spec["paths"] = spec["paths"][: args.frames]
                for pname, ps in score_peers(spec, gt).items():
                    ps.pop("error")
                    entry[pname] = ps
                    shown = ps if ps["tracked_frames"] > 1 else {**ps, "overlap_pct": None, "mean_iou": None}
                    real_lines.append(f"| {seq['name']} | OpenCV {pname} (GT-initialised) | {_fmt(ps['recall'])} | {_fmt(ps['recall_all'])} | 0 | {_fmt(shown['overlap_pct'], '.1f')} | {_fmt(shown['mean_iou'])} | {_fmt(ps['fps'], '.0f')} |")
            result[seq["name"]] = entry
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        print("\n".join(sim_lines))
        if len(real_lines) > 2:
            print()
            print("\n".join(real_lines))
    if args.frames is None:
        cmd = "python -m bench.track" + (" " + " ".join(argv) if argv else "")
        md = [
            "## Tracking: the MTD baseline (`python -m bench.track`)",
            "",
            provenance(cmd),
            "",
            "Simulated scenarios: the published tracks (what `--tracks-out` writes: confirmed, or coasting for at most 25 frames until the appearance model has looked and missed in more than 3 frames in a row) against every visible vehicle, "
            "telemetry prior on. CLEAR-MOT at the standard IoU >= 0.5, and at IoU >= 0.3 (the detection criterion) beside it: "
            "boxes grown from a blob's corners often cover a 20x12 px car with IoU 0.3-0.5, which the standard threshold counts as "
            "a miss plus a false positive. ms/frame is the pipeline thread's CPU time (motion, detection, tracking)."
            + (f" Seeds {', '.join(map(str, seeds))}: each figure is the mean over the seeds (ID switches and fragmentations "
               "per run), MOTA and IDF1 with their range across seeds in brackets." if several else f" Seed {seeds[0]}."),
            "",
            *sim_lines,
        ]
        if len(real_lines) > 2:
            md += [
                "",
                "Real sequences, the paper's metrics (recall before drift, average overlap |track ∩ gt| / |gt|) with mean IoU beside it. "
                "Ours is initialised automatically: the target is the first confirmed track with IoU >= 0.3, a change of ID is drift, "
                "`recall` counts from initialisation and `recall (all frames)` over the whole sequence. "
                "Peers are initialised with the ground-truth box on frame 0; '—' overlap means the peer lost the target at once.",
                "",
                *real_lines,
            ]
        write_section(BENCHMARKS_MD, "bench.track", "\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
