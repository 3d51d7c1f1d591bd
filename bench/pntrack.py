"""P-N tracking benchmark: ``python -m bench.pntrack [--json] [--scenarios ...] [--frames N]``.

Our full system (P-N learning on, ``PipelineConfig()``) beside our MTD configuration
(``PipelineConfig(learning=None)``), the paper's published numbers and OpenCV's trackers:

* Tables 2-3 layout (recall, average overlap %, with mean IoU and init frames beside them) on
  egtest01 (640x480), truck4 and every simulated scenario. Ours is auto-initialised, the peers
  get the ground-truth box. On a simulated scenario the scenario is rendered once to an
  ``.npy`` that every tracker reads (the very same pixels); ours gets the telemetry prior.
  The single target is chosen by :func:`choose_target`.
* Multi-target rows (MOTA, IDF1, ID switches, fragmentations) on every simulated scenario,
  from the same runs.
* Re-capture on ``out-of-view`` (``tracking.evaluation.recapture_events``) and ID switches among
  look-alike vehicles (:func:`lookalike_ids`).
* Speed: per-stage CPU ms and fps of the full pipeline on clips with about 1, 5 and 10 tracks.
* ``--seeds 0,1,2,3``: the tables above come from the first seed; every seed (ours only, no
  peers) adds to one more table, the multi-target, look-alike and re-capture figures over the
  seeds: one seed's MOTA moves by up to 0.3, more than most changes they are meant to judge.

Tables go to docs/benchmarks.md (section ``bench.pntrack``) unless ``--frames`` shortens runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from bench.datasets import data_root
from bench.report import BENCHMARKS_MD, provenance, reference_ms, reference_note, sequence_arguments, write_section
from bench.track import (RunOutput, SimClip, _fmt, _real_sequences, parse_seeds, render_scenario, run_clip, run_source,
                         score_peers, summarise_seeds)
from tracking.evaluation import mot_metrics, recapture_events, score_auto_initialised
from tracking.pipeline import PipelineConfig

__all__ = ["CONFIGS", "PAPER_EGLIN1", "choose_target", "target_gt", "lookalike_ids", "evaluate_sim",
           "recapture_summary", "speed_row", "over_seeds", "tables", "main"]

CONFIGS = {"full": PipelineConfig(), "mtd": PipelineConfig(learning=None)}
LABELS = {"full": "ours, full (P-N)", "mtd": "ours, MTD"}
TARGET_VISIBILITY = 0.8
RECAPTURE_FRAMES = 15

# Paper Tables 2-3, Eglin1 (= VIVID egtest01): tracker -> (recall, average overlap %).
PAPER_EGLIN1 = {
    "Proposed": (1.0, 86.7), "MTD": (1.0, 83.8), "TLD": (1.0, 55.7), "MIL": (1.0, 47.5),
    "Meanshift": (0.19, 65.5), "SemiBoost": (0.55, 62.9), "VarRatio": (0.29, 76.87),
    "PeakDiff": (1.0, 61.76), "FragTrack": (1.0, 58.1), "Adaptive": (1.0, 61.62),
}
# Which column of our tables each published tracker sits in (the paper's SemiBoost beside
# OpenCV's Boosting, its mean-shift beside ours: same idea, different implementations).
PAPER_COLUMN = {"Proposed": "full", "MTD": "mtd", "TLD": "TLD", "MIL": "MIL", "Meanshift": "MeanShift",
                "SemiBoost": "Boosting"}

# Speed clips: (label, scenario, vehicles kept, frames). The busy grid shows a spurious track
# or so (shadows, parallax) besides its vehicles: 4 vehicles gave 4.6 live tracks and 10 gave
# 10.3 at 283dc1b (3 and 8, the clips until then, gave 3.0 and 8.6: short of their labels).
SPEED_CLIPS = (("~1 track", "out-of-view", 1, 140), ("~5 tracks", "busy", 4, 250), ("~10 tracks", "busy", 10, 250))


def choose_target(gt_rows: np.ndarray, min_visibility: float = TARGET_VISIBILITY) -> tuple[int, int] | None:
    """The single target of a simulated clip: ``(vehicle_id, first_frame)``.

    Rule: take the first frame in which some vehicle is at least ``min_visibility`` visible;
    among those vehicles, the one that stays at least that visible for the longest unbroken
    run of frames from there (ties: the lowest id). None when no vehicle ever qualifies.
    """
    gt = np.asarray(gt_rows, float).reshape(-1, 7)
    good = gt[gt[:, 6] >= min_visibility]
    if len(good) == 0:
        return None
    f0 = int(good[:, 0].min())
    best = None
    for vid in sorted(int(v) for v in good[good[:, 0] == f0, 1]):
        frames = set(good[good[:, 1] == vid, 0].astype(int).tolist())
        run = 0
        while f0 + run in frames:
            run += 1
        if best is None or run > best[1]:
            best = (vid, run)
    return best[0], f0


def target_gt(gt_rows: np.ndarray, vehicle_id: int, n_frames: int, first_frame: int = 0) -> np.ndarray:
    """``(n_frames, 4)`` boxes of one vehicle, NaN where it is out of view or fully hidden
    (and before ``first_frame``)."""
    gt = np.asarray(gt_rows, float).reshape(-1, 7)
    mine = gt[(gt[:, 1] == vehicle_id) & (gt[:, 0] >= first_frame) & (gt[:, 0] < n_frames)]
    out = np.full((n_frames, 4), np.nan)
    out[mine[:, 0].astype(int)] = mine[:, 2:6]
    return out


def lookalike_ids(scenario) -> set[int]:
    """Vehicles that share their kind and colour with at least one other vehicle."""
    keys = [(v.kind, tuple(v.colour_bgr)) for v in scenario.vehicles]
    return {v.vehicle_id for v, k in zip(scenario.vehicles, keys) if keys.count(k) > 1}


def _lookalike_switches(gt: np.ndarray, rows: np.ndarray, ids: set[int]) -> dict:
    """ID switches of the look-alike vehicles: the others become "ignore" rows (conf 0), so
    tracks on them are neither matches nor false positives."""
    g = np.array(gt, float).reshape(-1, 7)
    g[:, 6] = np.isin(g[:, 1], sorted(ids)).astype(float)
    strict, loose = mot_metrics(g, rows), mot_metrics(g, rows, iou_threshold=0.3)
    return {"vehicles": sorted(ids), "id_switches": strict.id_switches, "id_switches_iou03": loose.id_switches}


def recapture_summary(gt: np.ndarray, rows: np.ndarray) -> dict:
    """Returns of vehicles into view (``recapture_events``) and how many got their old ID back."""
    events = [e for e in recapture_events(gt, rows, min_visibility=TARGET_VISIBILITY) if e.old_id is not None]
    took = [e.frames for e in events if e.frames is not None]
    return {
        "events": len(events),
        "recaptured": len(took),
        "within_15": sum(t <= RECAPTURE_FRAMES for t in took),
        "fraction": len(took) / len(events) if events else None,
        "frames": [e.frames for e in events],
        "detail": [dataclasses.asdict(e) for e in events],
    }


def _single(gt_xywh: np.ndarray, out: RunOutput) -> dict:
    s = score_auto_initialised(gt_xywh, out.rows).as_dict()
    s["fps"] = 1e3 / out.ms_per_frame
    return s


def evaluate_sim(clip: SimClip, peers: tuple[str, ...] | None = (), label: str = "bench.pntrack") -> tuple[dict, dict]:
    """Every figure of one simulated clip, and the raw rows it was computed from.

    ``peers``: OpenCV trackers to run (None: all of them, ``()``: none). Returns
    ``(entry, raw)`` with ``raw = {"target": (vid, f0), "gt_xywh": ..., "runs": {cfg: RunOutput}}``.
    """
    n = clip.scenario.n_frames
    chosen = choose_target(clip.gt)
    entry: dict = {"frames": n}
    g = None if chosen is None else target_gt(clip.gt, chosen[0], n, chosen[1])
    with ThreadPoolExecutor(max_workers=1) as pool:
        # The peers run in their own process meanwhile (the thread only waits for it); our
        # timings are this thread's CPU time, so the overlap does not enter them.
        peer_job = None if g is None or peers == () else pool.submit(
            score_peers, {"kind": "npy", "path": str(clip.frames_path)}, g, chosen[1], peers)
        runs = {key: run_clip(clip, cfg, label=f"{label} {key}") for key, cfg in CONFIGS.items()}
        peer_scores = {} if peer_job is None else peer_job.result()
    raw: dict = {"target": chosen, "runs": runs, "gt_xywh": g}
    entry["mot"] = {}
    for key, out in runs.items():
        if len(clip.gt) == 0 and len(out.rows) == 0:
            continue  # a clip cut before any vehicle shows: nothing to score
        m = mot_metrics(clip.gt, out.rows).as_dict()
        loose = mot_metrics(clip.gt, out.rows, iou_threshold=0.3).as_dict()
        m.update(mota_iou03=loose["mota"], idf1_iou03=loose["idf1"], ms_per_frame=out.ms_per_frame,
                 mean_live_tracks=float(out.live_tracks.mean()))
        entry["mot"][key] = m
    ids = lookalike_ids(clip.scenario)
    if len(ids) > 1 and np.isin(clip.gt[:, 1], sorted(ids)).any():
        entry["lookalikes"] = {key: _lookalike_switches(clip.gt, out.rows, ids) for key, out in runs.items()}
    entry["recapture"] = {key: recapture_summary(clip.gt, out.rows) for key, out in runs.items()}
    if g is not None:
        entry["single"] = {**{key: _single(g, out) for key, out in runs.items()}, **peer_scores}
        entry["target"] = {"vehicle_id": chosen[0], "first_frame": chosen[1]}
    return entry, raw


def over_seeds(entries: dict[int, dict]) -> dict:
    """One scenario's :func:`evaluate_sim` entries for several seeds, per configuration: the
    multi-target figures' mean with the MOTA and IDF1 range (:func:`bench.track.summarise_seeds`),
    look-alike switches per seed, and re-captures summed over the seeds."""
    out: dict = {}
    for key in CONFIGS:
        mot = {seed: e["mot"][key] for seed, e in entries.items() if key in e.get("mot", {})}
        if not mot:
            continue
        r: dict = {"mot": summarise_seeds(mot)}
        lk = {seed: e["lookalikes"][key]["id_switches"] for seed, e in entries.items() if key in e.get("lookalikes", {})}
        if lk:
            r["lookalike_switches"] = {str(seed): n for seed, n in lk.items()}
        rc = [e["recapture"][key] for e in entries.values() if key in e.get("recapture", {})]
        if any(x["events"] for x in rc):
            r["recapture"] = {"events": sum(x["events"] for x in rc), "recaptured": sum(x["recaptured"] for x in rc),
                              "within_15": sum(x["within_15"] for x in rc)}
        out[key] = r
    return out


def speed_row(clip: SimClip, label: str = "bench.pntrack speed", repeats: int = 3) -> dict:
    """Per-stage CPU ms (median, p95) and fps of the full pipeline on one clip (frame 0, which
    has nothing to compare with, excluded), with the mean number of published tracks.

    The clip runs ``repeats`` times and each figure is the median over the runs of its per-run
    value: a shared machine slows whole runs, not single frames. ``total_ms_runs`` keeps each
    run's median total, to show the spread; the runs must publish the same tracks."""
    if repeats < 1:
        raise ValueError(f"speed_row: repeats must be >= 1, got {repeats}")
    runs = [run_clip(clip, CONFIGS["full"], label=f"{label} (run {k + 1} of {repeats})") for k in range(repeats)]
    if any(not np.array_equal(r.rows, runs[0].rows) for r in runs[1:]):
        raise RuntimeError(f"{label}: repeated runs of one clip published different tracks (not deterministic)")
    out = runs[0]
    row: dict = {"frames": out.n_frames, "mean_live_tracks": float(out.live_tracks[1:].mean()), "runs": repeats}
    for key in out.timings_ms:
        per_run = [np.asarray(r.timings_ms[key][1:]) for r in runs]
        row[f"{key}_ms"] = float(np.median([np.median(v) for v in per_run]))
        row[f"{key}_ms_p95"] = float(np.median([np.percentile(v, 95) for v in per_run]))
    row["total_ms_runs"] = [float(np.median(r.timings_ms["total"][1:])) for r in runs]
    row["fps"] = 1e3 / row["total_ms"]
    row["fps_mean"] = float(np.median([1e3 / np.mean(r.timings_ms["total"][1:]) for r in runs]))
    return row


# --------------------------------------------------------------------------- tables

_PEER_COLS = ("TLD", "MIL", "Boosting", "MedianFlow", "KCF", "CSRT", "MOSSE", "MeanShift")


def _cell(s: dict | None, key: str, spec: str) -> str:
    if s is None:
        return ""
    if s.get("error"):
        return "error"
    if key in ("overlap_pct", "mean_iou") and s.get("tracked_frames", 2) <= 1:
        return "—"  # lost at once: an "overlap" over the init frame alone says nothing
    return _fmt(s.get(key), spec)


_SPEED_EXTRAS = ("peers_fps", "reference_ms")


def _speed_clips(result: dict) -> dict[str, dict]:
    """The speed clips' rows of ``result["speed"]``, without the peers' fps and the machine reference."""
    return {k: v for k, v in result.get("speed", {}).items() if k not in _SPEED_EXTRAS}


def tables(result: dict) -> dict[str, list[str]]:
    """Markdown tables (lists of lines) from the result object; what the docs and stdout show."""
    singles = {name: e["single"] for name, e in result.items() if name != "speed" and "single" in e}
    cols = ["full", "mtd"] + [p for p in _PEER_COLS if any(p in s for s in singles.values())]
    head = {"full": LABELS["full"], "mtd": LABELS["mtd"], **{p: f"OpenCV {p}" for p in _PEER_COLS}}
    out: dict[str, list[str]] = {}
    for key, title, spec in (("recall", "recall", ".2f"), ("overlap_pct", "overlap %", ".1f"), ("mean_iou", "mean IoU", ".2f")):
        lines = [f"| {title} | " + " | ".join(head[c] for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
        for name, s in singles.items():
            lines.append(f"| {name} | " + " | ".join(_cell(s.get(c), key, spec) for c in cols) + " |")
            if name == "egtest01" and key in ("recall", "overlap_pct"):
                i = 0 if key == "recall" else 1
                pub = {c: PAPER_EGLIN1[p][i] for p, c in PAPER_COLUMN.items()}
                lines.append("| egtest01, paper (Eglin1) | " + " | ".join(_fmt(pub.get(c), spec) if c in pub else "" for c in cols) + " |")
        out[key] = lines
    lines = ["| sequence | configuration | target | init frames | recall | recall (all frames) | overlap % | mean IoU | success AUC | fps |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, s in singles.items():
        tgt = result[name].get("target")
        for c in ("full", "mtd"):
            r = s[c]
            what = f"vehicle {tgt['vehicle_id']} from frame {tgt['first_frame']}" if tgt else "annotated"
            lines.append(f"| {name} | {LABELS[c]} | {what} | {_fmt(r['init_frames'], 'd')} | {_fmt(r['recall'])} | {_fmt(r['recall_all'])} | "
                         f"{_fmt(r['overlap_pct'], '.1f')} | {_fmt(r['mean_iou'])} | {_fmt(r['success_auc'])} | {_fmt(r['fps'], '.0f')} |")
    out["ours"] = lines
    lines = ["| scenario | configuration | MOTA | IDF1 | ID switches | fragmentations | precision | recall | MOTA @0.3 | IDF1 @0.3 | live tracks | ms/frame |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, e in result.items():
        for c, m in e.get("mot", {}).items():
            lines.append(f"| {name} | {LABELS[c]} | {_fmt(m['mota'])} | {_fmt(m['idf1'])} | {m['id_switches']} | {m['fragmentations']} | "
                         f"{_fmt(m['precision'])} | {_fmt(m['recall'])} | {_fmt(m['mota_iou03'])} | {_fmt(m['idf1_iou03'])} | "
                         f"{m['mean_live_tracks']:.1f} | {m['ms_per_frame']:.1f} |")
    out["mot"] = lines
    lines = ["| scenario | configuration | returns | re-captured with old ID | within 15 frames | frames to re-capture (each return) |",
             "|---|---|---|---|---|---|"]
    for name, e in result.items():
        for c, r in e.get("recapture", {}).items():
            if r["events"]:
                frames = ", ".join("never" if f is None else str(f) for f in r["frames"])
                lines.append(f"| {name} | {LABELS[c]} | {r['events']} | {r['recaptured']} ({_fmt(r['fraction'])}) | {r['within_15']} | {frames} |")
    out["recapture"] = lines
    lines = ["| scenario | look-alike vehicles | configuration | ID switches (IoU 0.5) | ID switches (IoU 0.3) |", "|---|---|---|---|---|"]
    for name, e in result.items():
        for c, r in e.get("lookalikes", {}).items():
            lines.append(f"| {name} | {', '.join(map(str, r['vehicles']))} | {LABELS[c]} | {r['id_switches']} | {r['id_switches_iou03']} |")
    out["lookalikes"] = lines
    seeded = result.get("over_seeds")
    if seeded:
        lines = ["| scenario | configuration | MOTA (range) | IDF1 (range) | ID switches | MOTA @0.3 | look-alike switches per seed | "
                 "re-captured within 15 frames |", "|---|---|---|---|---|---|---|---|"]
        for name, per_cfg in seeded["scenarios"].items():
            for c, r in per_cfg.items():
                m = r["mot"]
                lk = ", ".join(str(v) for v in r["lookalike_switches"].values()) if "lookalike_switches" in r else "—"
                rc = (f"{r['recapture']['within_15']} of {r['recapture']['events']}" if "recapture" in r else "—")
                lines.append(f"| {name} | {LABELS[c]} | {_fmt(m['mota'])} ({_fmt(m['mota_min'])} – {_fmt(m['mota_max'])}) | "
                             f"{_fmt(m['idf1'])} ({_fmt(m['idf1_min'])} – {_fmt(m['idf1_max'])}) | {m['id_switches']:.1f} | "
                             f"{_fmt(m['mota_iou03'])} | {lk} | {rc} |")
        out["over_seeds"] = lines
    speed = result.get("speed", {})
    if speed:
        lines = ["| clip | frames | mean live tracks | motion ms | detect ms | track ms | learn ms | total ms (median / p95) | "
                 "fps (median / mean frame) | total ms of each run |", "|---|---|---|---|---|---|---|---|---|---|"]
        for label, r in _speed_clips(result).items():
            lines.append(f"| {label} | {r['frames']} | {r['mean_live_tracks']:.1f} | {r['motion_ms']:.1f} | {r['detect_ms']:.1f} | {r['track_ms']:.1f} | "
                         f"{r['learn_ms']:.1f} | {r['total_ms']:.1f} / {r['total_ms_p95']:.1f} | {r['fps']:.0f} / {r['fps_mean']:.0f} | "
                         f"{', '.join(f'{v:.1f}' for v in r.get('total_ms_runs', ()))} |")
        lines += ["", reference_note(result["speed"].get("reference_ms", ()), "the clips")]
        out["speed"] = lines
        pf = speed.get("peers_fps", {})
        if pf:
            lines = ["| OpenCV peer | fps, one target (median over the 640x480 sequences) | fps for 5 targets | fps for 10 targets |", "|---|---|---|---|"]
            for p, f in pf.items():
                lines.append(f"| {p} | {_fmt(f, '.0f')} | {_fmt(f / 5 if f else None, '.0f')} | {_fmt(f / 10 if f else None, '.0f')} |")
            out["peers_fps"] = lines
    return out


def targets(result: dict) -> list[str]:
    """The issue's benchmark targets, each met / not met with the figures."""
    lines = []

    def say(text: str, ok: bool | None, figures: str) -> None:
        lines.append(f"- {text}: **{'met' if ok else 'not met' if ok is not None else 'not measured'}** ({figures})")

    eg = result.get("egtest01", {}).get("single", {}).get("full")
    if eg:
        ok = eg["recall"] == 1.0 and (eg["overlap_pct"] or 0) > 86.7 and (eg["mean_iou"] or 0) >= 0.6
        say("egtest01: recall 1.0, overlap > 86.7 %, mean IoU >= 0.6 (full, auto-initialised)", ok,
            f"recall {_fmt(eg['recall'])}, overlap {_fmt(eg['overlap_pct'], '.1f')} %, mean IoU {_fmt(eg['mean_iou'])}, init frame {eg['init_frames']}")
    r = result.get("out-of-view", {}).get("recapture", {}).get("full")
    if r:
        say("out-of-view: every return re-captured with its old ID within 15 frames of being >= 80% visible (full)",
            r["events"] > 0 and r["within_15"] == r["events"],
            f"{r['within_15']} of {r['events']} within 15 frames; frames: {', '.join('never' if f is None else str(f) for f in r['frames'])}")
    seeded = result.get("over_seeds", {})
    for name in ("pan-convoy", "occlusion"):
        lk = result.get(name, {}).get("lookalikes", {}).get("full")
        if lk:
            per_seed = seeded.get("scenarios", {}).get(name, {}).get("full", {}).get("lookalike_switches")
            also = "" if not per_seed else "; seeds " + ", ".join(f"{k}: {v}" for k, v in per_seed.items())
            say(f"{name}: zero ID switches among look-alikes (full)", lk["id_switches"] == 0 and not any((per_seed or {}).values()),
                f"{lk['id_switches']} at IoU 0.5, {lk['id_switches_iou03']} at IoU 0.3{also}")
    speed = _speed_clips(result)
    if speed:
        worst = min(speed.values(), key=lambda r: r["fps"])
        say(">= 30 fps at 640x480 on one thread with up to 10 targets (median frame)", worst["fps"] >= 30,
            ", ".join(f"{k}: {v['fps']:.0f} fps with {v['mean_live_tracks']:.1f} tracks" for k, v in speed.items()))
    return lines


# --------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)  # what the docs' provenance line names
    from sitl.scenarios import build

    p = argparse.ArgumentParser(prog="python -m bench.pntrack", description=__doc__.splitlines()[0])
    sequence_arguments(p, peers=True)
    p.add_argument("--no-speed", action="store_true", help="skip the speed clips")
    p.add_argument("--speed-runs", type=int, default=3, help="runs of each speed clip; figures are the median over runs")
    p.add_argument("--seeds", type=parse_seeds, default=None,
                   help="comma-separated scenario seeds (overrides --seed): the first gives every table, all of them "
                        "(ours only) one more table over the seeds")
    args = p.parse_args(argv)
    seeds = args.seeds or (args.seed,)
    if args.speed_runs < 1:
        print("bench.pntrack: --speed-runs must be >= 1", file=sys.stderr)
        return 2
    if args.frames is not None and args.frames < 2:
        print("bench.pntrack: --frames must be >= 2", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)
    peers = () if args.no_peers else None
    result: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="bench-pntrack-") as tmp:
        seeded: dict[str, dict] = {}
        for name in [s for s in args.scenarios.split(",") if s]:
            entries = {}
            for seed in seeds:
                try:
                    sc = build(name, seed=seed, n_frames=args.frames)
                except KeyError as e:
                    print(f"bench.pntrack: {e.args[0]}", file=sys.stderr)
                    return 2
                clip = render_scenario(sc, Path(tmp), f"bench.pntrack render (seed {seed})")
                entries[seed], _ = evaluate_sim(clip, peers if seed == seeds[0] else ())
            result[name] = entries[seeds[0]]
            if len(seeds) > 1:
                seeded[name] = over_seeds(entries)
        if not args.no_real:
            for seq in _real_sequences(args.data or data_root()):
                gt = seq["gt"] if args.frames is None else seq["gt"][: args.frames]
                with ThreadPoolExecutor(max_workers=1) as pool:
                    peer_job = None if peers == () else pool.submit(score_peers, seq["peer_frames"], gt)
                    single = {key: _single(gt, run_source(seq["uri"], seq["resize"], args.frames, cfg, f"bench.pntrack {key}"))
                              for key, cfg in CONFIGS.items()}
                    if peer_job is not None:
                        single.update(peer_job.result())
                result[seq["name"]] = {"frames": len(gt), "single": single}
        if not args.no_speed:
            speed: dict = {"reference_ms": [reference_ms()]}
            for label, name, n_vehicles, n_frames in SPEED_CLIPS:
                sc = build(name, seed=seeds[0], n_frames=min(n_frames, args.frames or n_frames))
                sc = dataclasses.replace(sc, vehicles=sc.vehicles[:n_vehicles])
                clip = render_scenario(sc, Path(tmp), "bench.pntrack render")
                speed[f"{label} ({name}, {n_vehicles} vehicle{'s' if n_vehicles > 1 else ''})"] = speed_row(clip, repeats=args.speed_runs)
            speed["reference_ms"].append(reference_ms())
            fps = {}
            for pname in _PEER_COLS:
                vals = [e["single"][pname]["fps"] for n, e in result.items() if n != "truck4" and pname in e.get("single", {})
                        and e["single"][pname]["fps"]]
                if vals:
                    fps[pname] = float(np.median(vals))
            if fps:
                speed["peers_fps"] = fps
            result["speed"] = speed
        if seeded:
            result["over_seeds"] = {"seeds": list(seeds), "scenarios": seeded}
    t = tables(result)
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        print("\n\n".join("\n".join(v) for v in t.values()))
        print("\n".join(["", *targets(result)]))
    if args.frames is None:
        _write_docs(result, t, argv)
    return 0


def _write_docs(result: dict, t: dict[str, list[str]], argv: list[str] | None) -> None:
    cmd = "python -m bench.pntrack" + (" " + " ".join(argv) if argv else "")
    md = [
        "## P-N tracking: full system vs MTD, the paper and OpenCV (`python -m bench.pntrack`)",
        "",
        provenance(cmd),
        "",
        "*ours, full (P-N)* is `PipelineConfig()` (P-N learning, cascade search, re-capture); *ours, MTD* is "
        "`PipelineConfig(learning=None)`, the paper's baseline. Both are initialised automatically (the target is the "
        "first published track with IoU >= 0.3 with the ground truth; a change of ID is drift). OpenCV's trackers "
        "(opencv-contrib-python-headless in `.venv-peers`, `cv2.setNumThreads(1)`) are initialised with the ground-truth "
        "box. All trackers read the same frames in this run: egtest01 resized to 640x480, truck4 at 1280x720, and each "
        "simulated scenario rendered once to an `.npy` that ours and the peers read (lossless, so the very same pixels); "
        "ours gets the simulator's noisy telemetry as the homography prior (the telemetry `sitl.export` writes to the tlog).",
        "",
        f"Single target of a simulated scenario: the first frame with a vehicle at least {TARGET_VISIBILITY:.0%} visible "
        f"(the *target* column below; the peers are initialised there), and among those vehicles the one that stays at "
        f"least {TARGET_VISIBILITY:.0%} visible for the longest unbroken run from it (ties: lowest id). Its ground truth "
        "counts wherever it is in view and not fully hidden (from that frame on); elsewhere the frame is skipped.",
        "",
        "Paper's metrics: recall = frames tracked before drift (first frame with no overlap) / frames from "
        "initialisation on; average overlap = mean |track ∩ gt| / |gt| over those frames (it rewards oversized boxes, "
        "hence mean IoU beside it). '—': the tracker lost the target at once; 'error': the peer raised. The paper's row "
        "(Tables 2-3, Eglin1 = egtest01) sits under the column of the closest tracker: Proposed under full, MTD under MTD, "
        "SemiBoost under OpenCV's Boosting; its other trackers on Eglin1 (recall / overlap %): "
        + ", ".join(f"{k} {v[0]:g} / {v[1]:g}" for k, v in PAPER_EGLIN1.items() if k not in PAPER_COLUMN) + ".",
        "",
        "**Table 2 layout: recall**", "", *t["recall"], "",
        "**Table 3 layout: average overlap %**", "", *t["overlap_pct"], "",
        "**Mean IoU over the same frames**", "", *t["mean_iou"], "",
        "**Ours: initialisation and the rest** (fps = 1000 / median CPU ms per frame)", "", *t["ours"], "",
        "**Multi-target** (simulated scenarios, published tracks against every visible vehicle, telemetry prior; "
        "CLEAR-MOT via py-motmetrics at IoU 0.5 and 0.3; live tracks = mean published tracks per frame)", "", *t["mot"], "",
        f"**Re-capture** (`tracking.evaluation.recapture_events`: a return is a vehicle at least {TARGET_VISIBILITY:.0%} "
        "visible again after more than 10 frames below that; its old ID is the track that covered it most (IoU >= 0.3) "
        "in its last 10 frames; frames to re-capture count from the return to the first frame the old ID covers it). "
        "Returns of vehicles that were never tracked are not counted.", "", *t["recapture"], "",
        "**ID switches among look-alikes** (vehicles sharing kind and colour with another; the other vehicles' rows are "
        "'ignore' rows for py-motmetrics)", "", *t["lookalikes"], "",
    ]
    if "over_seeds" in t:
        seeds = result["over_seeds"]["seeds"]
        md += [
            f"**Over seeds {', '.join(map(str, seeds))}** (the tables above are seed {seeds[0]}'s; ours only, no peers): "
            "each scenario rendered and run once per seed, MOTA and IDF1 the mean with their range across the seeds, "
            "ID switches per run; look-alike switches and re-captures as above, per seed and summed.", "",
            *t["over_seeds"], "",
        ]
    if "speed" in t:
        md += [
            "**Speed** of the full pipeline at 640x480, one thread (`cv2.setNumThreads(1)`), per-stage CPU time of the "
            "pipeline thread (`StepResult.timings_ms` with `time.thread_time` as the pipeline clock; rendering excluded), "
            "median over the clip's frames after the first, then the median over the clip's runs (each clip runs "
            f"{max(r.get('runs', 1) for r in _speed_clips(result).values())} times in a row; the last column shows each run's median). The busy grid shows a spurious track or so besides its "
            "vehicles; *mean live tracks* is what was measured. "
            "The speed clips run last, after the peers; other work on the machine at the same time slows them: thread "
            "CPU time keeps the waiting out, not cache and frequency effects, nor the host's state: see the *machine "
            "reference* under the table.", "", *t["speed"], "",
        ]
        if "peers_fps" in t:
            md += ["OpenCV peers' speed in the same run (their own calls only; one tracker instance per target, "
                   "so N targets cost N times one):", "", *t["peers_fps"], ""]
    md += ["**Targets of the issue**", "", *targets(result)]
    write_section(BENCHMARKS_MD, "bench.pntrack", "\n".join(md))


if __name__ == "__main__":
    sys.exit(main())
