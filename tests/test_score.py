"""The scoring CLI end to end: self-scores, hand-made tracks files, frame mapping, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.datasets import MotRows, read_vivid_groundtruth, require_sequence, write_mot_tracks
from bench.score import main, score_files

PROJECT = Path(__file__).resolve().parent.parent
SHARED = PROJECT.parent / "shared" / "data"
needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason=f"no shared data at {SHARED} (fresh clone)")


def _gt_file(path: Path, xywh: np.ndarray) -> Path:
    path.write_text("".join(",".join(f"{v:g}" for v in row) + "\n" for row in xywh))
    return path


def _tracks_from_gt(path: Path, xywh: np.ndarray, track_id: int = 5) -> Path:
    """GT line k as MOT frame k (the documented mapping)."""
    n = len(xywh)
    write_mot_tracks(path, MotRows.tracks(np.arange(1, n + 1), np.full(n, track_id), xywh))
    return path


def _run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_synthetic_vivid_against_itself(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The box moves 3 px a frame, so an off-by-one in the line <-> frame mapping would give
    # IoU 7/13 per frame, not 1.
    gt = np.column_stack([np.arange(40) * 3.0, np.full(40, 50.0), np.full(40, 10.0), np.full(40, 8.0)])
    g, t = _gt_file(tmp_path / "gt.txt", gt), _tracks_from_gt(tmp_path / "t.txt", gt)
    r = _run_json(capsys, "--gt", str(g), "--tracks", str(t))
    assert r["format"] == "vivid"
    assert (r["recall"], r["recall_all"], r["init_frames"], r["target_id"]) == (1.0, 1.0, 0, 5)
    assert r["overlap_pct"] == pytest.approx(100) and r["mean_iou"] == pytest.approx(1)
    shifted = MotRows.tracks(np.arange(2, 42), np.full(40, 5), gt)  # one frame late
    write_mot_tracks(t, shifted)
    assert score_files(g, t)["mean_iou"] == pytest.approx(7 / 13)


def test_hand_made_tracks_init_delay_and_id_change(tmp_path: Path) -> None:
    g = _gt_file(tmp_path / "gt.txt", np.array([[10, 10, 10, 10]] * 6))
    t = tmp_path / "t.txt"
    t.write_text(
        "1,7,16,10,10,10,1,-1,-1,-1\n"  # frame 1 (GT line 1): decoy, IoU 40/160 = .25 < .3
        "2,3,10,10,10,10,1,-1,-1,-1\n"  # frame 2: id 3 IoU 1 -> target, init_frames 1
        "3,3,10,10,10,10,1,-1,-1,-1\n"  # frame 3: ∩/|gt| 1
        "4,3,15,10,10,10,1,-1,-1,-1\n"  # frame 4: ∩/|gt| .5
        "5,8,10,10,10,10,1,-1,-1,-1\n"  # frame 5: only id 8 -> id change = drift
        "6,3,10,10,10,10,1,-1,-1,-1\n"  # frame 6: after drift
    )
    r = score_files(g, t)
    assert (r["target_id"], r["init_frames"], r["tracked_frames"]) == (3, 1, 3)
    assert r["recall"] == pytest.approx(3 / 5) and r["recall_all"] == pytest.approx(3 / 6)
    assert r["overlap_pct"] == pytest.approx(100 * 2.5 / 3)
    # --iou-threshold 0.2 takes the decoy on frame 1; it is never seen again: drift on frame 2
    r = score_files(g, t, iou_threshold=0.2)
    assert (r["target_id"], r["init_frames"], r["tracked_frames"]) == (7, 0, 1)
    assert r["recall"] == pytest.approx(1 / 6) and r["overlap_pct"] == pytest.approx(40)


def test_scale_maps_vivid_grid_to_mp4_pixels(tmp_path: Path) -> None:
    gt = np.array([[0, 0, 40, 40]] * 3, dtype=float)
    g = _gt_file(tmp_path / "gt.txt", gt)
    t = _tracks_from_gt(tmp_path / "t.txt", gt * 0.75)
    assert score_files(g, t, scale=0.75)["mean_iou"] == pytest.approx(1)
    # unscaled, the 30x30 track covers 900 of the 40x40 GT: ∩/|gt| = IoU = 900/1600
    r = score_files(g, t)
    assert r["overlap_pct"] == pytest.approx(100 * 900 / 1600) and r["mean_iou"] == pytest.approx(900 / 1600)


@needs_shared
def test_real_egtest01_against_itself_in_mp4_pixels(tmp_path: Path) -> None:
    seq = require_sequence("vivid/egtest01", root=SHARED)
    t = _tracks_from_gt(tmp_path / "t.txt", read_vivid_groundtruth(seq.groundtruth_path, scale=0.75))
    r = score_files(seq.groundtruth_path, t, fmt="vivid", scale=0.75)
    assert (r["recall"], r["init_frames"], r["tracked_frames"], r["n_frames"]) == (1.0, 0, 1821, 1821)
    assert r["overlap_pct"] == pytest.approx(100)


@needs_shared
def test_real_truck4_against_itself(tmp_path: Path) -> None:
    seq = require_sequence("uav123/truck4", root=SHARED)
    t = _tracks_from_gt(tmp_path / "t.txt", np.loadtxt(seq.groundtruth_path, delimiter=","))
    r = score_files(seq.groundtruth_path, t, fmt="uav123")
    assert (r["recall"], r["tracked_frames"]) == (1.0, 421) and r["overlap_pct"] == pytest.approx(100)


def _mot_gt(tmp_path: Path) -> Path:
    lines = [f"{f},{i},{40 * i + 2 * f},{30 + f},12,20,1,1,1" for f in range(1, 21) for i in (1, 2, 3)]
    lines.append("5,9,300,300,10,10,0,1,1")  # ignored box
    p = tmp_path / "gt_mot.txt"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_mot_against_itself(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    g = _mot_gt(tmp_path)
    r = _run_json(capsys, "--gt", str(g), "--tracks", str(g))  # GT rows are valid tracks rows
    assert r["format"] == "mot"
    assert (r["mota"], r["idf1"], r["id_switches"], r["num_gt_ids"], r["num_frames"]) == (1.0, 1.0, 0, 3, 20)


def test_mot_table_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    g = _mot_gt(tmp_path)
    t = tmp_path / "t.txt"
    t.write_text("".join(line + "\n" for line in g.read_text().splitlines() if not line.startswith("20,")))
    assert main(["--gt", str(g), "--tracks", str(t)]) == 0
    out = dict(line.split(None, 1) for line in capsys.readouterr().out.splitlines())
    assert out["mota"] == f"{1 - 3 / 60:.4f}" and out["id_switches"] == "0"  # frame 20: 3 misses


@pytest.mark.parametrize(
    ("gt_text", "tracks_text", "words"),
    [
        ("1,2,3,4\n5,6,seven,8\n", "1,1,1,2,3,4\n", "gt.txt:2: expected numbers"),
        ("1,2,3,4\n", "1,1,1,2,3\n", "tracks.txt:1: expected >= 6 fields"),
        ("1,2,3,4,5\n", "1,1,1,2,3,4\n", "gt.txt:1: cannot detect format"),
        (None, "1,1,1,2,3,4\n", "gt.txt: no such file"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path: Path, gt_text: str | None, tracks_text: str, words: str) -> None:
    g, t = tmp_path / "gt.txt", tmp_path / "tracks.txt"
    if gt_text is not None:
        g.write_text(gt_text)
    t.write_text(tracks_text)
    p = subprocess.run(
        [sys.executable, "-m", "bench.score", "--gt", str(g), "--tracks", str(t)],
        cwd=PROJECT, capture_output=True, text=True, timeout=60,
    )
    assert p.returncode == 2 and p.stdout == ""
    assert len(p.stderr.splitlines()) == 1 and words in p.stderr and "Traceback" not in p.stderr
