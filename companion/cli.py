"""The ``companion`` command line.

``companion`` runs the main job (with no ``--source``: the built-in simulated flight);
``companion sim export`` writes a simulated scenario to files; ``companion sim list`` names
the scenarios; ``companion review|replay|log`` work on flight records (``companion/cli_logs.py``). Errors in options or inputs are one clear line on stderr, never a traceback.

Exit codes: 0 success, 1 runtime failure, 2 bad usage or input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main", "EXIT_OK", "EXIT_FAILURE", "EXIT_USAGE", "EXIT_INTERRUPTED"]

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """A bad option or input, reported as one line with exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not argparse's usage dump
        raise UsageError(f"{self.prog}: {message} (see --help)")


def _int_at_least(lo: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    return parse


_positive_int, _nonneg_int = _int_at_least(1), _int_at_least(0)


def _build_parser() -> argparse.ArgumentParser:
    from companion import cli_logs
    from sitl.scenarios import names

    p = _Parser(
        prog="companion",
        description="UAV companion: detects and tracks moving ground targets from a moving camera. "
        "With no --source it starts the built-in simulated vehicle, flies sim:pan-convoy with it over "
        "MAVLink on 127.0.0.1 as a camera with tracking, and prints a summary; with --mavlink it runs in "
        "real time beside an autopilot; with only a --source it tracks offline, as fast as it can.",
        epilog="Exit codes: 0 success, 1 runtime failure, 2 bad option or input, 130 interrupted.",
    )
    p.add_argument(
        "--source",
        default=None,
        help="where frames come from: file:VIDEO, images:DIR or images:DIR/%%06d.jpg[?fps=N], sim:SCENARIO[?seed=N], "
        "a recorded flight mcap:FLIGHT.mcap (= companion replay FLIGHT.mcap), "
        "a camera v4l2:/dev/videoN[?size=WxH&fps=N&fourcc=MJPG] (or just /dev/videoN), or a stream rtsp://HOST[:PORT]/PATH; "
        "live sources reconnect when lost (default: the built-in simulated flight, sim:pan-convoy)",
    )
    p.add_argument(
        "--config", type=Path, default=None, metavar="FILE.toml",
        help="read settings from a TOML file: top-level keys and tables mirror the app's config (source, mavlink, "
        "[link], [camera], [telemetry], [live], [pipeline.motion], ...; see docs/companion.example.toml); "
        "options given on the command line override the file (with --source mcap: its [pipeline] tables are "
        "the replay's configuration)",
    )
    p.add_argument("--max-frames", type=_positive_int, default=None, metavar="N",
                   help="stop after N frames (offline the first N of the source; live N processed, dropped ones not counted)")
    p.add_argument(
        "--mavlink", action="append", default=[], metavar="URL",
        help="MAVLink endpoint as a pymavlink connection string (udpin:HOST:PORT, udpout:, tcp:, tcpin:, serial); "
        "repeat for more. With endpoints the companion runs in real time as a MAVLink camera with tracking",
    )
    p.add_argument(
        "--offline-demo", action="store_true",
        help="with no --source: render the simulated flight frame by frame without MAVLink (the scripted pose)",
    )
    p.add_argument("--resize", default=None, metavar="WxH", help="resize every frame to W x H pixels (e.g. 640x480) before tracking")
    timing = p.add_mutually_exclusive_group()
    timing.add_argument(
        "--realtime", dest="mode", action="store_const", const="realtime",
        help="take frames at their own pace on a capture thread and process the newest, dropping (and counting) those "
        "not processed in time; files are replayed at their frame rate. Default with --mavlink or a live source",
    )
    timing.add_argument(
        "--offline", dest="mode", action="store_const", const="offline",
        help="process every frame as fast as possible (files, image sequences, sim:; not for live sources). "
        "Default otherwise; with --mavlink a sim: source then follows its script instead of the telemetry",
    )
    p.add_argument(
        "--tracks-out", type=cli_logs.output_file, default=None, metavar="FILE",
        help="write confirmed tracks as MOTChallenge CSV (frame,id,x,y,w,h,conf,-1,-1,-1; frame 1-based in source order)",
    )
    cli_logs.add_log_options(p, _int_at_least)
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    cli_logs.add_commands(sub)

    sim = sub.add_parser("sim", help="simulated aerial world: list and export scenarios, run a simulated vehicle")
    simsub = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND", required=True)
    ex = simsub.add_parser(
        "export",
        help="render a scenario to DIR/video.mp4, gt.csv, telemetry.tlog and scenario.json",
        description="Render a scenario to DIR: video.mp4 (every frame), gt.csv (MOTChallenge ground truth), "
        "telemetry.tlog (MAVLink 2 ATTITUDE and GLOBAL_POSITION_INT aligned with the frames) and scenario.json.",
    )
    ex.add_argument("scenario", choices=names(), metavar="SCENARIO", help=f"one of: {', '.join(names())}")
    ex.add_argument("--seed", type=_nonneg_int, default=0, help="random seed: textures and small offsets (default 0)")
    ex.add_argument("--frames", type=_positive_int, default=None, help="number of frames (default: the scenario's own length)")
    ex.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
    simsub.add_parser("list", help="list the scenarios and their lengths")
    simsub.add_parser(
        "vehicle", add_help=False,
        help="a simulated ArduPilot vehicle flying a scenario over MAVLink (see companion sim vehicle --help)",
    )
    return p


def _cmd_sim_export(args: argparse.Namespace) -> int:
    from sitl.export import Progress, export_scenario
    from sitl.scenarios import build

    sc = build(args.scenario, seed=args.seed, n_frames=args.frames)
    progress = Progress(f"rendering {sc.name} (seed {sc.seed})", sc.n_frames)
    res = export_scenario(sc, args.out, progress)
    print(f"wrote {res.out_dir}: video.mp4 ({res.n_frames} frames), gt.csv ({res.n_gt_rows} rows), "
          f"telemetry.tlog ({res.n_tlog_messages} messages), scenario.json")
    return EXIT_OK


def _cmd_sim_list(_: argparse.Namespace) -> int:
    from sitl import scenarios

    for name in scenarios.names():
        sc = scenarios.build(name)
        print(f"{name:12s} {sc.n_frames:5d} frames at {sc.fps:g} fps, {len(sc.vehicles)} vehicles")
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    """No source: the built-in vehicle and flight over MAVLink on 127.0.0.1 (``--offline-demo``:
    the scripted flight without MAVLink); ``--mavlink``: the real-time companion; otherwise
    offline tracking of the source."""
    from companion import cli_logs
    from companion.run import run_offline, run_sim_demo
    from companion.sources import SourceError, parse_resize

    try:
        resize = parse_resize(args.resize)
        if args.source is not None and args.source.startswith("mcap:") and not args.mavlink and args.log is None:
            args.command, args.flight, args.json = "replay", Path(args.source[5:]), False
            return cli_logs.run_command(args)  # --config, if given, is laid over the recorded configuration
        live_source = args.source is not None and _is_live(args.source)
        if args.mode == "offline" and live_source:
            raise UsageError(f"companion: --offline: {args.source!r} is a live source, which runs in real time")
        recorder = cli_logs.make_recorder(args)
        if args.config is not None or args.mavlink or live_source or args.mode == "realtime":
            return _run_app(args, resize, recorder)
        if args.source is None and not args.offline_demo and args.tracks_out is None and resize is None and args.mode is None:
            from companion.app import run_builtin_demo

            n = args.max_frames
            return run_builtin_demo("pan-convoy", n_frames=n, recorder=recorder)
        if recorder is None and (args.source is None or (args.source.startswith("sim:") and args.tracks_out is None and resize is None)):
            return run_sim_demo(args.source or "sim:pan-convoy", max_frames=args.max_frames)
        return run_offline(args.source or "sim:pan-convoy", resize=resize, max_frames=args.max_frames, tracks_out=args.tracks_out,
                           recorder=recorder)
    except SourceError as e:
        raise UsageError(f"companion: {e}") from None


def _is_live(uri: str) -> bool:
    return uri.startswith(("/dev/", "v4l2:", "rtsp://", "rtsps://"))


def _run_app(args: argparse.Namespace, resize: tuple[int, int] | None, recorder=None) -> int:
    """The app loop with AppConfig from ``--config`` (if any) and the command line over it."""
    from companion.app import AppConfig, run_app
    from companion.config_file import ConfigError, load_config

    given = {"source": args.source, "mavlink": tuple(args.mavlink) or None, "resize": resize, "max_frames": args.max_frames, "mode": args.mode}
    overrides = {k: v for k, v in given.items() if v is not None}
    try:
        if args.config is not None:
            cfg = load_config(AppConfig, args.config, overrides)
        else:
            cfg = AppConfig(**{"source": "sim:pan-convoy", **overrides})
    except ConfigError as e:
        raise UsageError(f"companion: {e}") from None
    if args.tracks_out is None:
        return run_app(cfg, recorder=recorder)
    from logs.mot import MotTrackWriter, TracksWriteError
    from tracking.tracker import published

    writer = MotTrackWriter(args.tracks_out)

    def observe(r) -> None:
        try:
            writer.write_frame(r.frame.index + 1, [(t.id, t.xywh_px, t.confidence) for t in published(r.result.tracks)])
        except TracksWriteError as e:  # once: the flight goes on, only the file stops
            print(f"companion: {e}; the flight goes on without --tracks-out", file=sys.stderr)

    try:
        code = run_app(cfg, recorder=recorder, observer=observe)
    finally:
        writer.close()
    return EXIT_FAILURE if writer.error is not None and code == EXIT_OK else code


def cli_logs_commands() -> tuple[str, ...]:
    from companion.cli_logs import COMMANDS

    return COMMANDS


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:2] == ["sim", "vehicle"]:  # its own parser: it runs until interrupted
        from sitl.vehicle import main as vehicle_main

        return vehicle_main(argv[2:])
    try:
        args = _build_parser().parse_args(argv)
        if args.command == "sim":
            return {"export": _cmd_sim_export, "list": _cmd_sim_list}[args.sim_command](args)
        if args.command in cli_logs_commands():
            from companion.cli_logs import run_command

            return run_command(args)
        return _cmd_run(args)
    except UsageError as e:
        print(str(e), file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, KeyError) as e:
        print(f"companion: {e.args[0] if e.args else e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:
        print(f"companion: {e}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("companion: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
