"""The flight record: round trip of every topic, cut files, recovery, replay, review, full disk.

Two real flights are recorded once per module: an offline simulated one (ground truth in the
record) and the built-in real-time demo over MAVLink on 127.0.0.1 (telemetry, raw MAVLink,
fixes). Everything is read back with the MCAP reader and checked against what produced it.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from companion.app import App, AppConfig, run_builtin_demo
from companion.cli import main
from companion.mavlink.dialect import new_mavlink
from companion.run import run_offline
from companion.sources import Source, SourceInfo, open_source
from logs import schemas as S
from logs.configio import from_dict, to_dict
from logs.reader import read_flight, recover
from logs.recorder import FlightRecorder, FrameRecord, RecorderConfig
from logs.replay import replay
from logs.review import review_flight
from tracking.pipeline import PipelineConfig
from tracking.tracker import Track, TrackState
from tracking.types import Frame

ROOT = Path(__file__).resolve().parent.parent
SIM_URI = "sim:pan-convoy?frames=100"


@pytest.fixture(scope="module")
def offline_flight(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("offline")
    rec = FlightRecorder(RecorderConfig(out_dir=d))
    assert run_offline(SIM_URI, recorder=rec, tracks_out=d / "live.csv", out=io.StringIO()) == 0
    assert rec.error is None and rec.path is not None and rec.path.parent == d
    return rec.path


@pytest.fixture(scope="module")
def live_flight(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("live")
    rec = FlightRecorder(RecorderConfig(out_dir=d))
    # out-of-view's first car is in view from frame 0 and confirmed by frame ~8 (pan-convoy's
    # convoy enters at ~47 and confirms at ~67: a real-time flight on a loaded machine, starting
    # late and dropping a fifth of its frames, twice confirmed nothing in CI, at 130 and 200 frames).
    assert run_builtin_demo("out-of-view", n_frames=200, out=io.StringIO(), install_signal_handlers=False, recorder=rec) == 0
    assert rec.error is None
    return rec.path


# --------------------------------------------------------------------------- configs


def test_configs_round_trip_through_dicts_generically() -> None:
    cfg = PipelineConfig()
    cfg2 = replace(cfg, detect=replace(cfg.detect, eps_px=25.0), tracker=replace(cfg.tracker, kalman=replace(cfg.tracker.kalman, size_alpha=0.5)))
    for c in (cfg, cfg2):
        assert from_dict(PipelineConfig, json.loads(json.dumps(to_dict(c)))) == c
    app = AppConfig(source="sim:orbit", mavlink=("udpin:127.0.0.1:0",), resize=(320, 240))
    assert from_dict(AppConfig, json.loads(json.dumps(to_dict(app)))) == app
    from companion.mavlink import CameraLinkConfig, SigningConfig

    key = bytes(range(32))
    signed = AppConfig(source="sim:orbit", link=CameraLinkConfig(signing=SigningConfig(key)))
    text = json.dumps(to_dict(signed))
    assert key.hex() not in text and str(list(key)) not in text and '"key": "<redacted>"' in text  # secrets never reach a record
    with pytest.raises(ValueError, match=r"PipelineConfig.detect: unknown field\(s\) bogus"):
        from_dict(PipelineConfig, {"detect": {"bogus": 1}})
    # the type rules are the config file's (one mapping, logs.configio.convert), and JSON's null is None
    with pytest.raises(ValueError, match=r"PipelineConfig.motion.max_features must be an integer, got 'many'"):
        from_dict(PipelineConfig, {"motion": {"max_features": "many"}})
    assert from_dict(PipelineConfig, {"learning": None}).learning is None
    with pytest.raises(ValueError, match="eps_px"):
        from_dict(PipelineConfig, {"detect": {"eps_px": "wide"}})


def test_recorder_config_names_the_bad_field() -> None:
    with pytest.raises(ValueError, match=r"RecorderConfig.flush_interval_s must be in \[0.01, 1\] s"):
        RecorderConfig(flush_interval_s=2.0)
    with pytest.raises(ValueError, match="RecorderConfig.jpeg_quality"):
        RecorderConfig(jpeg_quality=0)


# --------------------------------------------------------------------------- round trip


_box = st.tuples(*[st.floats(-1e4, 1e4, allow_nan=False, width=64)] * 4)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.lists(_box, max_size=4), min_size=1, max_size=6))
def test_track_boxes_read_back_bit_identical(frames_boxes) -> None:
    with tempfile.TemporaryDirectory() as d:
        rec = FlightRecorder(RecorderConfig(fsync=False), path=Path(d) / "f.mcap")
        assert rec.open({"source": {"uri": "test"}})
        for k, boxes in enumerate(frames_boxes):
            tracks = tuple(Track(i + 1, TrackState.CONFIRMED, b, (0.5, -0.25), 1.0, 3, 2, 0, 0.0) for i, b in enumerate(boxes))
            res = _result(k, tracks)
            assert rec.record_frame(FrameRecord(k, k * 40_000_000, (64, 48), None, res))
        rec.close()
        got = [m for _, m in read_flight(rec.path, [S.TRACKS]).topic(S.TRACKS)]
        assert [[tuple(t["xywh_px"]) for t in m["tracks"]] for m in got] == [list(b) for b in frames_boxes]


def _result(k: int, tracks):
    from tracking.pipeline import StepResult
    from tracking.types import Detections

    empty = Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=int))
    return StepResult(k, k * 40_000_000, None, empty, empty, tracks, {"total": 1.0})


def test_every_topic_of_a_simulated_flight_reads_back_as_produced(offline_flight: Path) -> None:
    from sitl.render import Simulator
    from sitl.scenarios import build

    f = read_flight(offline_flight)
    assert f.truncated is None and f.profile == "uav-companion"
    for topic in (S.IMAGE, S.ANNOTATIONS, S.TRACKS, S.DETECTIONS, S.MOTION, S.GROUND_TRUTH, S.DIAGNOSTICS):
        assert f.topic(topic), topic
    assert len(f.topic(S.IMAGE)) == len(f.topic(S.TRACKS)) == len(f.topic(S.MOTION)) == 100
    assert from_dict(PipelineConfig, f.meta("config", "pipeline")) == PipelineConfig()
    assert f.meta("source", "uri") == SIM_URI and f.meta("versions", "mcap")
    # images decode; annotations share the image's timestamp (and the frame's log time)
    for (ti, img), (ta, ann) in zip(f.topic(S.IMAGE), f.topic(S.ANNOTATIONS)):
        assert ti == ta and img.format == "jpeg"
        assert (img.timestamp.seconds, img.timestamp.nanos) == (ann.timestamp.seconds, ann.timestamp.nanos) == divmod(ti, 10**9)
    im0 = cv2.imdecode(np.frombuffer(f.topic(S.IMAGE)[0][1].data, np.uint8), cv2.IMREAD_COLOR)
    assert im0.shape == (480, 640, 3)
    # the ground truth is the simulator's for that frame
    sim = Simulator(build("pan-convoy", n_frames=100))
    for _, g in f.topic(S.GROUND_TRUTH)[::37]:
        truth = sim.render(g["frame_index"]).truth
        assert g["ids"] == truth.ids.tolist() and np.array_equal(np.array(g["xywh_px"]), truth.xywh_px)
    # detections carry their blobs' motion: one [dx, dy] per box, null only for a carried one
    docs = [m for _, m in f.topic(S.DETECTIONS)]
    for m in docs:
        for key in ("blobs", "detections"):
            assert len(m[key]["flow_px"]) == len(m[key]["xywh_px"])
        assert all(v is not None for v in m["blobs"]["flow_px"])
    moving = [v for m in docs for v in m["detections"]["flow_px"] if v is not None]
    assert len(moving) > 50 and np.median(np.hypot(*np.array(moving).T)) > 1.0  # the convoys drive at ~2.4 px/frame
    # the recorded published tracks are the run's --tracks-out, row for row
    from logs.review import published_rows

    assert published_rows(f) == (offline_flight.parent / "live.csv").read_text().splitlines()
    assert len(published_rows(f)) > 20


def test_real_time_flight_records_telemetry_mavlink_and_fixes(live_flight: Path) -> None:
    f = read_flight(live_flight)
    assert f.truncated is None
    for topic in (S.ATTITUDE, S.POSITION, S.VEHICLE_FIX, S.MAVLINK_IN, S.MAVLINK_OUT, S.TARGETS_FIX, S.DIAGNOSTICS):
        assert f.topic(topic), topic
    # every raw frame parses back (pymavlink) to the message it was recorded as
    for topic in (S.MAVLINK_IN, S.MAVLINK_OUT):
        parser = new_mavlink(1, 1)
        for _, m in f.topic(topic):
            msgs = parser.parse_buffer(S.mavlink_bytes(m)) or []
            assert len(msgs) == 1 and msgs[0].get_type() == m["name"], m
    names_in = {m["name"] for _, m in f.topic(S.MAVLINK_IN)}
    assert {"ATTITUDE", "GLOBAL_POSITION_INT", "HEARTBEAT"} <= names_in
    assert "CAMERA_TRACKING_IMAGE_STATUS" in {m["name"] for _, m in f.topic(S.MAVLINK_OUT)}
    # /vehicle/fix is the position telemetry, sample for sample
    pos, fix = f.topic(S.POSITION), f.topic(S.VEHICLE_FIX)
    assert [(t, p["lat_deg"], p["lon_deg"]) for t, p in pos] == [(t, x.latitude, x.longitude) for t, x in fix]
    # the telemetry prior each frame was tracked with is recorded (replay needs it)
    assert sum(m["prior"] is not None for _, m in f.topic(S.MOTION)) >= len(f.topic(S.MOTION)) - 2
    # with the frame's ground mapping, as the position telemetry gives it (lost targets are
    # dead-reckoned on it, so replay needs it too)
    grounds = [m["prior"]["ground_from_image"] for _, m in f.topic(S.MOTION) if m["prior"] is not None]
    assert sum(g is not None and len(g) == 9 for g in grounds) >= len(grounds) - 2
    d = f.topic(S.DIAGNOSTICS)[-1][1]
    assert d["frames_processed"] == len(f.topic(S.TRACKS)) and d["recorder"]["dropped"] == {}
    assert d["link_state"] == "ok" and d["links"][0]["messages_in"] > 0
    # per-stage timings: every frame counted once over the diagnostics messages
    diag = [m for _, m in f.topic(S.DIAGNOSTICS)]
    assert sum(m["timings_ms"]["total"]["n"] for m in diag if "total" in m.get("timings_ms", {})) == len(f.topic(S.TRACKS))
    assert {"motion", "detect", "track", "total"} <= set(diag[0]["timings_ms"])


def test_the_simulated_camera_films_at_its_own_rate_not_at_the_position_telemetrys(live_flight: Path) -> None:
    """A camera films on its clock: each frame's pose is telemetry's at that instant (position,
    at 10 Hz, extrapolated up to the buffer's bound), not the newest instant attitude and
    position both reached, which came in pairs a few ms apart once per position sample (the
    demo filmed at about 14 fps in bursts: a quarter of its frame intervals under 23 ms, half over 80)."""
    f = read_flight(live_flight, [S.IMAGE, S.POSITION, S.DIAGNOSTICS])
    t_img = np.array([t for t, _ in f.topic(S.IMAGE)], float) / 1e9
    t_pos = np.array([t for t, _ in f.topic(S.POSITION)], float) / 1e9
    period_s = 1 / 25.0  # out-of-view's fps
    dt = np.diff(t_img)
    assert len(t_pos) >= 30 and len(dt) >= 100, (len(t_pos), len(dt))
    # Dropped frames (the companion busy) leave longer gaps, never shorter ones: no bursts.
    assert np.mean(dt < 0.5 * period_s) <= 0.05, np.percentile(dt, [5, 25, 50, 75, 95]).round(4)
    # More frames than position samples came from the camera over the same time: it does not
    # wait for them. Counted as filmed (/diagnostics frames_in, dropped ones included), since
    # how many the loop then processes depends on the machine's load, not on the camera.
    diag = [(t / 1e9, d["frames_in"]) for t, d in f.topic(S.DIAGNOSTICS)]
    (t0, n0), (t1, n1) = diag[0], diag[-1]
    n_pos = int(((t_pos >= t0) & (t_pos <= t1)).sum())
    assert t1 - t0 >= 4.0 and n1 - n0 >= 1.5 * n_pos, (t1 - t0, n1 - n0, n_pos)


# --------------------------------------------------------------------------- cut files and recovery


def test_a_record_cut_anywhere_reads_up_to_the_cut_and_recovers(offline_flight: Path, tmp_path: Path) -> None:
    full = read_flight(offline_flight)
    full_tracks = full.topic(S.TRACKS)
    data = offline_flight.read_bytes()
    got_counts = []
    for frac in (0.02, 0.3, 0.55, 0.8, 0.97):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        f = read_flight(cut)
        assert f.truncated, frac
        n = len(f.topic(S.TRACKS))
        got_counts.append(n)
        assert f.topic(S.TRACKS) == full_tracks[:n]  # a prefix, unchanged
        assert f.meta("source", "uri") == SIM_URI
        out = recover(cut, tmp_path / f"rec{frac}.mcap")
        with open(out.out, "rb") as fh:  # the copy is finished: the seeking reader uses its summary
            reader = make_reader(fh)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics.message_count == out.messages
        assert read_flight(out.out).truncated is None and len(read_flight(out.out).topic(S.TRACKS)) == n
    assert got_counts == sorted(got_counts) and got_counts[-1] > got_counts[1] > 0
    # the shortest cut holds (almost) no frame, no vehicle in view and no track: review still summarises it
    short = tmp_path / "cut0.02.mcap"
    with contextlib.redirect_stdout(io.StringIO()) as out:
        assert main(["review", str(short)]) == 0
    assert "TRUNCATED" in out.getvalue()


def test_sigkill_mid_flight_leaves_a_readable_record(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, "-m", "companion.cli", "--source", "sim:busy", "--log", str(tmp_path)],
                         cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 40
        files: list[Path] = []
        while time.monotonic() < deadline:  # wait for ~25 frames to be on disk
            files = list(tmp_path.glob("*.mcap"))
            if files and files[0].stat().st_size > 500_000:
                break
            time.sleep(0.1)
        assert files, p.stderr.read().decode() if p.poll() is not None else "no flight file"
        p.kill()
        kill_unix_ns = time.time_ns()
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    path = files[0]
    f = read_flight(path)
    assert f.truncated and len(f.topic(S.TRACKS)) >= 10
    last_ns = max(t for msgs in f.messages.values() for t, _ in msgs)
    assert (kill_unix_ns - last_ns) / 1e9 <= 1.0  # at most one flush interval (0.5 s) plus a frame is lost
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["review", str(path)]) == 0
    assert "TRUNCATED" in out.getvalue() and f"{len(f.topic(S.TRACKS))} frames" in out.getvalue()
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["log", "recover", str(path)]) == 0
    clean = path.with_name(path.stem + "-recovered.mcap")
    g = read_flight(clean)
    assert g.truncated is None and g.topic(S.TRACKS) == f.topic(S.TRACKS)
    assert replay(clean).identical  # a cut flight still replays exactly, as far as it goes


# --------------------------------------------------------------------------- replay and review


def test_replay_reproduces_recorded_tracks_exactly(offline_flight: Path, live_flight: Path, tmp_path: Path) -> None:
    for path in (offline_flight, live_flight):
        r = replay(path)
        assert r.identical and r.frames > 50 and r.config_changes == [], r.as_dict()
        assert r.recorded_rows == r.replay_rows > 0
    # as a source: `--source mcap:` is replay
    out = tmp_path / "mcap.csv"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["--source", f"mcap:{offline_flight}", "--tracks-out", str(out)]) == 0
    assert out.read_text() == (offline_flight.parent / "live.csv").read_text()
    src = open_source(f"mcap:{offline_flight}")
    first = next(iter(src))
    assert first.image_bgr.ndim == 2 and first.image_bgr.shape == (480, 640)


def test_replay_with_another_config_reports_what_changed(offline_flight: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[detect]\nconfirm_hits = 6\nwindow_frames = 8\n")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["replay", str(offline_flight), "--config", str(cfg), "--json"]) == 0
    r = json.loads(out.getvalue())
    assert {c["field"] for c in r["config_changes"]} == {"detect.confirm_hits", "detect.window_frames"}
    assert not r["identical"] and r["frames_differing"] > 0 and r["replay_rows"] != r["recorded_rows"]
    _, summary = review_flight(offline_flight)  # the recorded side is scored exactly as review scores it
    assert r["metrics"]["recorded"] == summary["metrics"] and r["metrics"]["replay"] != summary["metrics"]
    cfg.write_text("[detect]\nconfirm_hits = 0\n")
    with contextlib.redirect_stderr(io.StringIO()) as err:
        assert main(["replay", str(offline_flight), "--config", str(cfg)]) == 2
    assert "confirm_hits" in err.getvalue() and "Traceback" not in err.getvalue()


def test_review_metrics_equal_bench_score_on_the_same_tracks(offline_flight: Path, tmp_path: Path) -> None:
    from bench.score import score_files
    from sitl.export import gt_rows
    from sitl.render import Simulator
    from sitl.scenarios import build

    sim = Simulator(build("pan-convoy", n_frames=100))  # the ground truth as `companion sim export` writes it
    gt = tmp_path / "gt.csv"
    gt.write_text("".join(line + "\n" for k in range(100) for line in gt_rows(k + 1, sim.render(k).truth)))
    tracks = tmp_path / "tracks.csv"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["review", str(offline_flight), "--json", "--tracks-out", str(tracks), "--plot", str(tmp_path / "p.png"),
                     "--video", str(tmp_path / "v.mp4")]) == 0
    s = json.loads(out.getvalue())
    assert s["metrics"] == score_files(gt, tracks, "mot")
    assert s["metrics"]["num_gt_ids"] > 0 and s["frames"] == 100 and s["truncated"] is None
    assert {e["id"] for e in s["targets"]} == {int(line.split(",")[1]) for line in tracks.read_text().splitlines()}
    assert (tmp_path / "p.png").stat().st_size > 10_000
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 100
    cap.release()


def test_review_of_a_real_time_flight_counts_mavlink_and_telemetry(live_flight: Path) -> None:
    flight, s = review_flight(live_flight)
    n_in = len(read_flight(live_flight, [S.MAVLINK_IN]).topic(S.MAVLINK_IN))
    assert sum(s["mavlink"]["in"].values()) == n_in and s["mavlink"]["in"]["ATTITUDE"] > 50
    assert s["telemetry"][S.ATTITUDE]["rate_hz"] > 20 and s["latency_ms"]["median"] > 0


def test_a_recorded_scan_restoration_on_probation_is_not_among_the_published() -> None:
    from logs.review import published_tracks
    from logs.schemas import tracks_doc
    from tracking.tracker import Track, TrackState

    shown = Track(1, TrackState.CONFIRMED, (10.0, 10.0, 20.0, 10.0), (0.0, 0.0), 1.0, 10, 10, 0, 0.0)
    candidate = Track(2, TrackState.CONFIRMED, (50.0, 10.0, 20.0, 10.0), (0.0, 0.0), 1.0, 1, 1, 0, 0.0, probation=True)
    doc = json.loads(json.dumps(tracks_doc(0, 0, (shown, candidate))))
    assert [t["probation"] for t in doc["tracks"]] == [False, True]
    assert [t["id"] for t in published_tracks(doc)] == [1]
    for t in doc["tracks"]:  # a record made before the field existed: nothing was on probation
        del t["probation"]
    assert [t["id"] for t in published_tracks(doc)] == [1, 2]


def test_a_recorded_coasting_track_its_model_missed_is_not_among_the_published() -> None:
    from logs.review import published_tracks
    from logs.schemas import tracks_doc
    from tracking.tracker import Track, TrackState, published

    guessed = Track(1, TrackState.COASTING, (10.0, 10.0, 20.0, 10.0), (0.0, 0.0), 0.8, 10, 10, 2, 0.1)
    missed = Track(2, TrackState.COASTING, (50.0, 10.0, 20.0, 10.0), (0.0, 0.0), 0.8, 10, 10, 2, 0.1, unseen=True)
    doc = json.loads(json.dumps(tracks_doc(0, 0, (guessed, missed))))
    assert [t["unseen"] for t in doc["tracks"]] == [False, True]
    assert [t["id"] for t in published_tracks(doc)] == [t.id for t in published((guessed, missed))] == [1]
    for t in doc["tracks"]:  # a record made before the field existed: no track was unseen
        del t["unseen"]
    assert [t["id"] for t in published_tracks(doc)] == [1, 2]


def test_bad_flight_files_are_one_line_errors(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    for argv in (["review", str(tmp_path / "missing.mcap")], ["review", str(junk)], ["replay", str(junk)], ["log", "recover", str(junk)]):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            assert main(argv) == 2, argv
        assert err.getvalue().count("\n") == 1 and "Traceback" not in err.getvalue()


def test_a_directory_given_as_the_flight_says_what_it_holds(tmp_path: Path) -> None:
    """``companion review flights`` (the --log directory, not a record in it) names the record
    to give instead, the last by name (names are UTC start times)."""
    one, two = "2026-01-01T10-00-00Z.mcap", "2026-01-02T09-00-00Z.mcap"
    for names, needle in [((), "it holds no .mcap file"), ((one,), f"it holds '{{d}}/{one}'"),
                          ((one, two), f"it holds 2 flight records, the last by name '{{d}}/{two}'")]:
        d = tmp_path / f"flights{len(names)}"
        d.mkdir()
        for n in names:
            (d / n).write_bytes(b"")
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            assert main(["review", str(d)]) == 2
        text = err.getvalue()
        assert text.count("\n") == 1 and "is a directory, not a flight record" in text, text
        assert needle.format(d=d) in text, text


# --------------------------------------------------------------------------- drops and full disks


def test_a_writer_that_falls_behind_drops_whole_frames_and_counts_them(tmp_path: Path) -> None:
    rec = FlightRecorder(RecorderConfig(max_queue_bytes=1 << 20, fsync=False), path=tmp_path / "f.mcap")
    assert rec.open({"source": {"uri": "test"}})
    gate = threading.Event()
    real = rec._write_frame

    def slow(t_ns, r):  # the disk stalls until the test lets it go
        gate.wait(10)
        real(t_ns, r)

    rec._write_frame = slow  # type: ignore[method-assign]
    jpeg = bytes(200_000)
    ok = [rec.record_frame(FrameRecord(k, k, (64, 48), jpeg, _result(k, ()))) for k in range(30)]
    gate.set()
    rec.record_diagnostics({"frames_processed": 30})
    st = rec.close()
    assert not all(ok) and any(ok) and st.dropped == {"frames": ok.count(False)}
    f = read_flight(rec.path)
    assert [m["frame_index"] for _, m in f.topic(S.TRACKS)] == [k for k in range(30) if ok[k]]
    assert f.topic(S.DIAGNOSTICS)[-1][1]["recorder"]["dropped"] == {"frames": ok.count(False)}


@contextlib.contextmanager
def _small_filesystem(path: Path, size: str):
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root to mount a size-limited tmpfs")
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def test_a_full_disk_stops_recording_while_tracking_and_mavlink_go_on(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    base = rng.integers(0, 255, (520, 700, 3), dtype=np.uint8)  # noise: ~150 KB a JPEG at quality 95

    def frames():
        for k in range(45):
            time.sleep(0.04)
            yield Frame(k, int(k * 4e7), np.ascontiguousarray(base[k % 30: k % 30 + 480, :640]))

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    heard: list[float] = []
    stop = threading.Event()

    def listen():
        while not stop.is_set():
            with contextlib.suppress(OSError):
                gcs.recvfrom(4096)
                heard.append(time.monotonic())

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    with _small_filesystem(tmp_path / "small", "2m") as small:
        rec = FlightRecorder(RecorderConfig(out_dir=small, jpeg_quality=95))
        out = io.StringIO()
        cfg = AppConfig(source="test:noise", mavlink=(f"udpout:127.0.0.1:{gcs.getsockname()[1]}",), progress_interval_s=0.0)
        app = App(cfg, out=out, source=Source(SourceInfo("test:noise", "images", 25.0, 45, (640, 480)), frames()), recorder=rec)
        t0 = time.monotonic()
        assert app.run() == 0
        stop.set()
        th.join(2)
        gcs.close()
        s = app.stats()
        assert s.frames_processed == 45  # tracking went on to the end
        assert rec.error is not None and "No space left" in rec.error
        assert out.getvalue().count("recording stopped") == 2  # the error once, and the closing summary
        assert heard and heard[-1] - t0 > 1.0  # the camera kept talking after the disk filled
        f = read_flight(rec.path)  # what made it to disk is readable
        assert f.truncated and 0 < len(f.topic(S.TRACKS)) < 45


def test_an_unwritable_log_folder_is_one_error_and_the_run_goes_on(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the folder should be")
    out = io.StringIO()
    rec = FlightRecorder(RecorderConfig(out_dir=blocker / "flights"), out=out)
    assert rec.open({"source": {"uri": "test"}}) is False
    assert out.getvalue().count("\n") == 1 and "cannot start recording" in out.getvalue()
    assert rec.record_frame(FrameRecord(0, 0, (64, 48), None, _result(0, ()))) is False
    assert rec.close().dropped == {"frames": 1}


def test_an_inexact_record_tracks_the_cameras_pixels_and_replay_says_it_approximates(tmp_path: Path) -> None:
    from logs.recorder import CodedFrames, code_frame

    rng = np.random.default_rng(5)
    img = rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
    f = Frame(0, 0, img)
    same, jpeg = code_frame(f, 50, exact=False)
    assert same is f and jpeg is not None
    coded, _ = code_frame(f, 50)
    assert coded.image_bgr.ndim == 2 and not np.array_equal(coded.image_bgr, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    frames = CodedFrames([Frame(k, k, img) for k in range(3)], 50, exact=False)
    assert all(fr.image_bgr is img for fr, _ in frames)
    frames.close()
    d = tmp_path / "imgs"
    d.mkdir()
    for k in range(8):
        cv2.imwrite(str(d / f"{k:03d}.png"), np.roll(img, 2 * k, axis=1))
    rec = FlightRecorder(RecorderConfig(out_dir=tmp_path, exact_replay=False))
    assert run_offline(f"images:{d}", recorder=rec, out=io.StringIO()) == 0
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(["replay", str(rec.path)]) == 0  # not exact, and it says so rather than failing
    assert "--log-inexact" in out.getvalue() and not replay(rec.path).identical


_FULL = Path("/dev/full")  # every write to it fails with ENOSPC: a full disk that needs no root


@pytest.mark.skipif(not _FULL.exists(), reason="needs /dev/full (Linux) to stand in for a full disk")
def test_a_full_disk_under_tracks_out_fails_the_offline_run_in_one_line_and_the_record_survives(tmp_path: Path,
                                                                                                capsys) -> None:
    """The first confirmed track cannot be written: one line naming the file and the frame,
    exit 1, no traceback; the --log record is finished and holds every frame before it."""
    log_dir = tmp_path / "flights"
    argv = ["--source", "sim:pan-convoy", "--max-frames", "120", "--tracks-out", str(_FULL), "--log", str(log_dir)]
    assert main(argv) == 1
    err = capsys.readouterr().err
    said = [ln for ln in err.splitlines() if ln.startswith("companion:")]
    assert "Traceback" not in err and len(said) == 1, err
    m = re.fullmatch(rf"companion: cannot write tracks to {_FULL} at frame (\d+) \(0 rows of earlier frames are on "
                     r"disk\): No space left on device", said[0])
    assert m, said[0]
    (record,) = log_dir.glob("*.mcap")
    flight = read_flight(record)
    assert flight.truncated is None and len(flight.topic(S.IMAGE)) == int(m.group(1)) - 1


@pytest.mark.skipif(not _FULL.exists(), reason="needs /dev/full (Linux) to stand in for a full disk")
def test_a_full_disk_under_tracks_out_does_not_stop_a_realtime_flight(capsys) -> None:
    """Live, the flight goes on: the failure is said once, every frame is still processed, and
    the exit code (1) says the file is incomplete."""
    assert main(["--source", "sim:pan-convoy", "--realtime", "--max-frames", "100", "--tracks-out", str(_FULL)]) == 1
    captured = capsys.readouterr()
    err = captured.err + captured.out
    assert "Traceback" not in err
    assert err.count(f"cannot write tracks to {_FULL} at frame") == 1
    assert "the flight goes on without --tracks-out" in err
    # Live, --max-frames counts frames processed (a slow moment of the host may drop some on
    # the way): all 100 are, though writing the file failed part-way.
    done = re.search(r"companion: (\d+) frames processed", err)
    assert done and int(done.group(1)) == 100, err
