"""Many-seed A/B of tracker settings: ``python -m bench.ab run DIR [--set detect.pad_px=3 ...]``, then
``python -m bench.ab compare DIR_A DIR_B ...``.

One seed's MOTA moves by up to 0.3 with any change (see ``bench.pntrack --seeds``), so a
change to the tracker is judged on many rendered clips at once. ``run`` renders each clip once
into a cache (``--cache``, reused by every later run), runs our pipeline (full, or ``--mtd``)
with the telemetry prior and any ``--set`` overrides of ``PipelineConfig`` fields, and writes
one JSON per clip into DIR: MOTA, IDF1, ID switches (IoU 0.5), ID switches among look-alikes
and re-captures within 15 frames (as ``bench.pntrack`` scores them), with the settings and
commit that made it. A clip whose JSON was made with other settings is run again, never
mixed in. ``compare`` prints, per directory, the sums over the clips all of them hold, per
scenario and in all, and the clips where the first two differ.

The default clip set is the one the tracker's recent decisions were taken on: out-of-view
and orbit seeds 0-3, busy 0-7, occlusion 0-15, pan-convoy 0-11 (44 clips, ~25 000 frames;
about 20 minutes a run on one core once rendered, ~25 GB of cache). Two runs at once must
not render the same clip into one cache: let one run render it first (or split the clips
between the two processes, as a two-core A/B does).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import os
import sys
from pathlib import Path

import numpy as np

__all__ = ["DEFAULT_CLIPS", "parse_clips", "with_override", "configured", "run_clips", "load_results", "compare_table", "main"]

DEFAULT_CLIPS = "out-of-view:0-3,orbit:0-3,busy:0-7,occlusion:0-15,pan-convoy:0-11"
METRICS = ("mota", "idf1", "id_switches", "lookalike_switches", "recaptured_within_15", "returns")


def parse_clips(text: str) -> list[tuple[str, int]]:
    """``"busy:0-2,orbit:5"`` -> [("busy", 0), ("busy", 1), ("busy", 2), ("orbit", 5)]."""
    out: list[tuple[str, int]] = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        name, _, seeds = part.partition(":")
        lo, _, hi = seeds.partition("-")
        try:
            a, b = int(lo), int(hi or lo)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected SCENARIO:SEED or SCENARIO:FIRST-LAST, got {part!r}") from None
        if not name or a < 0 or b < a:
            raise argparse.ArgumentTypeError(f"expected SCENARIO:SEED or SCENARIO:FIRST-LAST, got {part!r}")
        out += [(name, s) for s in range(a, b + 1)]
    if not out:
        raise argparse.ArgumentTypeError("no clips given")
    return out


def with_override(config, path: str, value, _whole: str | None = None):
    """``config`` with the field at dotted ``path`` (e.g. ``learning.reacquire.claim_near_boxes``)
    replaced; the configs' own validation judges the value. ValueError naming the path otherwise."""
    head, _, rest = path.partition(".")
    if not dataclasses.is_dataclass(config) or head not in {f.name for f in dataclasses.fields(config)}:
        raise ValueError(f"--set {_whole or path}: {type(config).__name__} has no field {head!r}")
    inner = getattr(config, head)
    return dataclasses.replace(config, **{head: with_override(inner, rest, value, _whole or path) if rest else value})


def _parse_set(text: str) -> tuple[str, object]:
    path, eq, raw = text.partition("=")
    if not eq or not path:
        raise argparse.ArgumentTypeError(f"expected FIELD.PATH=VALUE, got {text!r}")
    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        raise argparse.ArgumentTypeError(f"{path}: {raw!r} is not a Python literal (3, 0.5, None, True, 'x')") from None
    return path, value


def _clip(name: str, seed: int, cache: Path, frames: int | None):
    """The rendered clip, from the cache or rendered into it (its metadata written last, so a
    render cut short is redone, not read)."""
    from bench.track import SimClip, render_scenario
    from sitl.scenarios import build

    sc = build(name, seed=seed, n_frames=frames)
    d = cache / f"{name}_{seed}_{sc.n_frames}"
    meta = d / "clip.npz"
    if not meta.exists():
        d.mkdir(parents=True, exist_ok=True)
        clip = render_scenario(sc, d, "bench.ab render")
        np.savez(d / "tmp.npz", t_ns=clip.t_ns, priors=clip.priors, gt=clip.gt, grounds=clip.grounds)
        os.replace(d / "tmp.npz", meta)
    m = np.load(meta)
    return SimClip(sc, d / "frames.npy", m["t_ns"], m["priors"], m["gt"], m["grounds"])


def _score(clip, rows: np.ndarray) -> dict:
    from bench.pntrack import RECAPTURE_FRAMES, _lookalike_switches, lookalike_ids, recapture_summary
    from tracking.evaluation import mot_metrics

    m = mot_metrics(clip.gt, rows)
    ids = lookalike_ids(clip.scenario)
    held = len(ids) > 1 and np.isin(clip.gt[:, 1], sorted(ids)).any()
    rc = recapture_summary(clip.gt, rows)
    return {"mota": m.mota, "idf1": m.idf1, "id_switches": m.id_switches,
            "lookalike_switches": _lookalike_switches(clip.gt, rows, ids)["id_switches"] if held else 0,
            "recaptured_within_15": sum(f is not None and f <= RECAPTURE_FRAMES for f in rc["frames"]),
            "returns": rc["events"]}


def configured(sets: list[tuple[str, object]], mtd: bool):
    """The full (or MTD) ``PipelineConfig`` with the overrides applied, validated."""
    from tracking.pipeline import PipelineConfig

    config = PipelineConfig(learning=None) if mtd else PipelineConfig()
    for path, value in sets:
        config = with_override(config, path, value)
    return config


def run_clips(out_dir: Path, clips: list[tuple[str, int]], sets: list[tuple[str, object]], mtd: bool,
              cache: Path, frames: int | None = None, say=print) -> None:
    """Score every clip into ``out_dir/SCENARIO_SEED.json`` (see the module docstring)."""
    from bench.report import _git_commit
    from bench.track import run_clip

    config = configured(sets, mtd)
    settings = {"mtd": mtd, "set": {p: repr(v) for p, v in sets}, "frames": frames}
    out_dir.mkdir(parents=True, exist_ok=True)
    commit = _git_commit(Path(__file__).resolve().parent.parent)
    for name, seed in clips:
        target = out_dir / f"{name}_{seed}.json"
        if target.exists() and json.loads(target.read_text()).get("settings") == settings:
            continue
        clip = _clip(name, seed, cache, frames)
        out = run_clip(clip, config, label=f"bench.ab {name}:{seed}")
        result = {"clip": f"{name}:{seed}", "settings": settings, "commit": commit, **_score(clip, out.rows)}
        target.write_text(json.dumps(result, indent=1))
        say(f"bench.ab: {name}:{seed} MOTA {result['mota']:.3f} IDF1 {result['idf1']:.3f} "
            f"ID switches {result['id_switches']} look-alike {result['lookalike_switches']}")


def load_results(d: Path) -> dict[str, dict]:
    return {r["clip"]: r for r in (json.loads(p.read_text()) for p in sorted(Path(d).glob("*.json")))}


def compare_table(dirs: list[Path]) -> str:
    """Markdown: per directory the sums over the clips all hold, in all and per scenario."""
    runs = [load_results(d) for d in dirs]
    common = sorted(set.intersection(*(set(r) for r in runs)), key=lambda c: (c.split(":")[0], int(c.split(":")[1])))
    if not common:
        return "no clip is in every directory"
    scenarios = list(dict.fromkeys(c.split(":")[0] for c in common))
    lines = [f"{len(common)} clips in common.", "",
             "| run | scope | MOTA summed | IDF1 summed | ID switches | look-alike switches | re-captured within 15 |",
             "|---|---|---|---|---|---|---|"]
    for d, r in zip(dirs, runs):
        for scope in ("all", *scenarios):
            cs = [c for c in common if scope == "all" or c.split(":")[0] == scope]
            tot = {k: sum(r[c][k] for c in cs) for k in METRICS}
            lines.append(f"| {Path(d).name} | {scope} ({len(cs)}) | {tot['mota']:.3f} | {tot['idf1']:.3f} | "
                         f"{tot['id_switches']} | {tot['lookalike_switches']} | "
                         f"{tot['recaptured_within_15']}/{tot['returns']} |")
    if len(runs) >= 2:
        a, b = runs[0], runs[1]
        diff = [c for c in common if any(a[c][k] != b[c][k] for k in METRICS)]
        lines += ["", f"Clips where {Path(dirs[0]).name} and {Path(dirs[1]).name} differ: {len(diff)}"
                  + (" (" + ", ".join(diff) + ")" if diff else "")]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.ab", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="score our pipeline on many rendered clips into DIR")
    r.add_argument("dir", type=Path)
    r.add_argument("--clips", type=parse_clips, default=parse_clips(DEFAULT_CLIPS),
                   help=f"SCENARIO:SEED or SCENARIO:FIRST-LAST, comma-separated (default {DEFAULT_CLIPS})")
    r.add_argument("--set", dest="sets", type=_parse_set, action="append", default=[],
                   help="override a PipelineConfig field, e.g. detect.pad_px=3 (repeatable)")
    r.add_argument("--mtd", action="store_true", help="the MTD configuration (learning=None) instead of the full one")
    r.add_argument("--cache", type=Path, default=Path("bench-out/clips"), help="rendered clips (default bench-out/clips)")
    r.add_argument("--frames", type=int, default=None, help="shorten every clip to its first N frames")
    c = sub.add_parser("compare", help="sum the runs' results over the clips they share")
    c.add_argument("dirs", type=Path, nargs="+")
    args = p.parse_args(argv)
    if args.cmd == "compare":
        missing = [d for d in args.dirs if not Path(d).is_dir()]
        if missing:
            p.error(f"no such results directory: {', '.join(map(str, missing))}")
        print(compare_table(args.dirs))
        return 0
    if args.frames is not None and args.frames < 2:
        p.error("--frames must be >= 2")
    from sitl.scenarios import names

    unknown = sorted({n for n, _ in args.clips} - set(names()))
    if unknown:
        p.error(f"unknown scenario(s) {', '.join(unknown)}; choose from {', '.join(names())}")
    try:
        configured(args.sets, args.mtd)
    except (ValueError, TypeError) as e:  # a --set the configs refuse
        p.error(str(e))
    run_clips(args.dir, args.clips, args.sets, args.mtd, args.cache, args.frames, say=lambda s: print(s, file=sys.stderr))
    return 0


if __name__ == "__main__":
    sys.exit(main())
