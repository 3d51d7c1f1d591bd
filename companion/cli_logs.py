"""The flight-record side of the command line: ``--log``, ``companion review``, ``companion
replay`` and ``companion log recover`` (kept here so ``companion/cli.py`` only wires them in).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["add_log_options", "make_recorder", "add_commands", "run_command", "output_file", "COMMANDS"]

COMMANDS = ("review", "replay", "log")
EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


def output_file(text: str) -> Path:
    """An argparse type for a file the command will write: refused at once, naming the option,
    when its directory is missing or it names a directory, rather than after the work is done."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory; give a file name")
    parent = path.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: directory {str(parent)!r} does not exist")
    return path


def add_log_options(p: argparse.ArgumentParser, int_at_least) -> None:
    p.add_argument(
        "--log", nargs="?", const=Path("flights"), default=None, type=Path, metavar="DIR",
        help="record the flight to DIR/<UTC start time>.mcap (default DIR: ./flights); every frame's JPEG, tracks, "
        "detections, motion, telemetry, raw MAVLink in and out, diagnostics and (simulated) ground truth. The pipeline "
        "then tracks the decoded JPEG, so `companion replay` reproduces the tracks exactly",
    )
    p.add_argument("--log-jpeg-quality", type=int_at_least(1), default=None, metavar="Q",
                   help="JPEG quality 1-100 of recorded images (default 50: ~19 KB a 640x480 frame, ~290 MB per 10 min at 25 fps)")
    p.add_argument("--log-image-every", type=int_at_least(1), default=None, metavar="N",
                   help="record every Nth image only (default 1; >1 makes smaller files but replay cannot be exact)")
    p.add_argument("--log-inexact", action="store_true",
                   help="track the camera's own pixels rather than the recorded JPEG's (tracking as without --log; replay then "
                   "only approximates the recorded tracks)")


def make_recorder(args: argparse.Namespace):
    """A FlightRecorder for ``--log`` (None without it); ValueError for bad settings."""
    if args.log is None:
        if args.log_jpeg_quality is not None or args.log_image_every is not None or args.log_inexact:
            raise ValueError("--log-jpeg-quality, --log-image-every and --log-inexact need --log")
        return None
    from logs.recorder import FlightRecorder, RecorderConfig

    kw = {"out_dir": args.log, "exact_replay": not args.log_inexact}
    if args.log_jpeg_quality is not None:
        kw["jpeg_quality"] = args.log_jpeg_quality
    if args.log_image_every is not None:
        kw["image_every"] = args.log_image_every
    return FlightRecorder(RecorderConfig(**kw))


def add_commands(sub) -> None:
    rv = sub.add_parser(
        "review", help="summarise a recorded flight (plots, annotated video, MOT tracks, metrics vs simulated truth)",
        description="Summarise FLIGHT.mcap: duration, frames, fps, drops, targets with lifetimes and re-captures, MAVLink "
        "traffic by message, telemetry gaps, latency; a cut (killed) record is read up to its last flush and reported "
        "as truncated. Simulated flights are scored against /sim/ground_truth with bench.score's metrics.")
    rv.add_argument("flight", type=Path, metavar="FLIGHT.mcap")
    rv.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    rv.add_argument("--tracks-out", type=output_file, default=None, metavar="FILE", help="write the published tracks as MOTChallenge CSV")
    rv.add_argument("--plot", type=output_file, default=None, metavar="OUT.png",
                    help="target tracks over time, latency histogram, ground track with target positions (matplotlib)")
    rv.add_argument("--video", type=output_file, default=None, metavar="OUT.mp4", help="the recorded images with tracks and detections drawn")

    rp = sub.add_parser(
        "replay", help="re-run the pipeline on a recorded flight; same config must give the same tracks",
        description="Re-run the pipeline on FLIGHT.mcap's recorded frames (the decoded JPEGs the live pipeline saw), "
        "capture times and telemetry priors, with the recorded configuration or --config laid over it, and compare "
        "with the recorded tracks (IDs, states, boxes). Exit 1 when the recorded configuration does not reproduce them.")
    rp.add_argument("flight", type=Path, metavar="FLIGHT.mcap")
    rp.add_argument("--config", type=Path, default=None, metavar="FILE",
                    help="pipeline settings over the recorded ones: TOML tables [motion], [detect], [tracker], ... (or JSON)")
    rp.add_argument("--tracks-out", type=output_file, default=None, metavar="FILE", help="write the replayed published tracks as MOTChallenge CSV")
    rp.add_argument("--json", action="store_true", help="print the comparison as one JSON object")

    lg = sub.add_parser("log", help="flight-record maintenance (recover a cut file)")
    lgsub = lg.add_subparsers(dest="log_command", metavar="LOG_COMMAND", required=True)
    rc = lgsub.add_parser("recover", help="write a clean, finished copy of a cut (e.g. killed) flight record",
                          description="Copy every readable record of FILE (everything up to the recorder's last flush) "
                          "into a new MCAP with summary, indexes and footer.")
    rc.add_argument("file", type=Path, metavar="FILE")
    rc.add_argument("--out", type=output_file, default=None, metavar="OUT", help="output file (default: FILE with -recovered.mcap)")


def _review(args: argparse.Namespace) -> int:
    from logs.review import format_summary, review_flight, write_plot, write_tracks, write_video

    flight, summary = review_flight(args.flight)
    extra = []
    if args.tracks_out is not None:
        extra.append(f"tracks: {write_tracks(flight, args.tracks_out)} rows to {args.tracks_out}")
    if args.plot is not None:
        write_plot(flight, args.plot)
        extra.append(f"plot: {args.plot}")
    if args.video is not None:
        extra.append(f"video: {write_video(args.flight, args.video)} frames to {args.video}")
    if args.json:
        print(json.dumps(summary, allow_nan=False))
    else:
        print(format_summary(summary))
    for line in extra:
        print(line, file=sys.stderr if args.json else sys.stdout)
    return EXIT_OK


def _replay(args: argparse.Namespace) -> int:
    from logs.replay import load_config_file, replay

    override = load_config_file(args.config) if args.config is not None else None

    def progress(n: int) -> None:  # the frame count is not known before the end of the file
        if n % 250 == 0:
            print(f"replaying {args.flight.name}: {n} frames", file=sys.stderr, flush=True)

    res = replay(args.flight, override, on_frame=progress)
    if args.tracks_out is not None:
        args.tracks_out.write_text("".join(r + "\n" for r in res.tracks_rows), encoding="utf-8")
    scores = res.metrics() if res.config_changes else None
    if args.json:
        print(json.dumps({**res.as_dict(), "metrics": scores}, allow_nan=False, default=str))
    else:
        head = "identical to the record" if res.identical else f"{res.frames_differing} of {res.frames} frames differ from the record"
        if not res.exact_record:
            head += " (recorded with --log-inexact: the live pipeline saw the camera's pixels, replay the JPEG's, so it approximates)"
        print(f"replay of {args.flight}: {res.frames} frames; tracks {head}"
              + (f"; {res.frames_without_image} frames have no recorded image (recorded with image_every > 1)" if res.frames_without_image else "")
              + (f"; record truncated ({res.truncated})" if res.truncated else ""))
        if res.config_changes:
            print("  configuration changed: " + ", ".join(f"{p} {a!r} -> {b!r}" for p, a, b in res.config_changes))
        print(f"  published: recorded {res.recorded_rows} rows / {len(res.recorded_ids)} IDs, replay {res.replay_rows} rows / {len(res.replay_ids)} IDs")
        for d in res.first_differences:
            print(f"  {d}")
        if scores:
            keys = ("mota", "idf1", "id_switches", "recall", "precision")
            fmt = lambda m: ", ".join(f"{k} {m[k]:.4f}" if isinstance(m[k], float) else f"{k} {m[k]}" for k in keys)  # noqa: E731
            print(f"  vs /sim/ground_truth: recorded {fmt(scores['recorded'])}")
            print(f"                        replay   {fmt(scores['replay'])}")
        if args.tracks_out is not None:
            print(f"  tracks: {len(res.tracks_rows)} rows to {args.tracks_out}")
    return EXIT_FAILURE if res.exact_record and not res.config_changes and not res.identical else EXIT_OK


def _recover(args: argparse.Namespace) -> int:
    from logs.reader import recover

    out = args.out or args.file.with_name(args.file.stem + "-recovered.mcap")
    r = recover(args.file, out)
    state = f"the source was cut ({r.truncated})" if r.truncated else "the source was complete"
    print(f"recovered {r.messages} messages and {r.metadata} metadata records to {r.out}; {state}")
    return EXIT_OK


def run_command(args: argparse.Namespace) -> int:
    """Dispatch review/replay/log; a bad or missing file is one line and exit 2."""
    from logs.reader import FlightError

    try:
        if args.command == "review":
            return _review(args)
        if args.command == "replay":
            return _replay(args)
        return _recover(args)
    except FlightError as e:
        print(f"companion: {e}", file=sys.stderr)
        return EXIT_USAGE
