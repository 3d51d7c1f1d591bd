"""bench.ab: clip lists, config overrides, a short run scored against the simulator's truth,
results redone when the settings change, and the comparison of two runs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from bench.ab import compare_table, configured, main, parse_clips, with_override
from tracking.pipeline import PipelineConfig


def test_clip_lists_expand_ranges_and_refuse_bad_ones() -> None:
    assert parse_clips("busy:0-2, orbit:5") == [("busy", 0), ("busy", 1), ("busy", 2), ("orbit", 5)]
    for bad in ("", "busy", "busy:3-1", "busy:x", ":1", "busy:-1"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_clips(bad)


def test_overrides_reach_nested_fields_and_are_validated_by_the_configs() -> None:
    c = with_override(PipelineConfig(), "learning.reacquire.claim_near_boxes", 2.5)
    assert c.learning.reacquire.claim_near_boxes == 2.5
    assert c.detect == PipelineConfig().detect and PipelineConfig().learning.reacquire.claim_near_boxes != 2.5
    with pytest.raises(ValueError, match="--set detect.nope: DetectConfig has no field 'nope'"):
        with_override(PipelineConfig(), "detect.nope", 1)
    with pytest.raises(ValueError, match="DetectConfig.pad_px"):
        configured([("detect.pad_px", -1.0)], mtd=False)
    with pytest.raises(ValueError, match="learning.nn.threshold"):  # MTD has no learning to set
        configured([("learning.nn.threshold", 0.5)], mtd=True)


def test_a_short_run_is_scored_redone_for_new_settings_and_compared(tmp_path: Path, capsys) -> None:
    """occlusion seed 0's first 60 frames: cars in view from the start, so the default run tracks
    them (MOTA > 0.5 against the simulator's truth); a run whose detector can form no cluster
    (min_points 500) tracks nothing. A result made with other settings is run again."""
    cache, base, blind = tmp_path / "cache", tmp_path / "base", tmp_path / "blind"
    common = ["--clips", "occlusion:0", "--frames", "60", "--cache", str(cache)]
    assert main(["run", str(base), *common]) == 0
    r = json.loads((base / "occlusion_0.json").read_text())
    assert r["clip"] == "occlusion:0" and r["settings"] == {"mtd": False, "set": {}, "frames": 60}
    assert r["mota"] > 0.5 and r["idf1"] > 0.5 and r["id_switches"] >= 0 and r["returns"] >= 0
    assert main(["run", str(blind), *common, "--set", "detect.min_points=500"]) == 0
    b = json.loads((blind / "occlusion_0.json").read_text())
    assert b["mota"] <= 0.0 and b["settings"]["set"] == {"detect.min_points": "500"}
    assert len(list(cache.iterdir())) == 1  # rendered once, for both runs
    # The same directory with other settings: the clip is run again, not reused.
    assert main(["run", str(blind), *common]) == 0
    assert json.loads((blind / "occlusion_0.json").read_text()) == r
    assert main(["compare", str(base), str(blind)]) == 0
    out = capsys.readouterr().out
    assert "1 clips in common" in out and "differ: 0" in out


def test_compare_sums_the_shared_clips_and_lists_the_differing_ones(tmp_path: Path) -> None:
    def put(d: Path, clip: str, mota: float, sw: int) -> None:
        d.mkdir(exist_ok=True)
        (d / f"{clip.replace(':', '_')}.json").write_text(json.dumps(
            {"clip": clip, "mota": mota, "idf1": 0.5, "id_switches": sw, "lookalike_switches": sw,
             "recaptured_within_15": 1, "returns": 2}))

    a, b = tmp_path / "a", tmp_path / "b"
    put(a, "busy:0", 0.25, 3), put(a, "busy:1", 0.5, 1), put(a, "orbit:0", 0.5, 0)
    put(b, "busy:0", 0.25, 3), put(b, "busy:1", 0.75, 2)  # orbit:0 only in a: left out
    t = compare_table([a, b])
    assert "2 clips in common" in t
    assert "| a | all (2) | 0.750 | 1.000 | 4 | 4 | 2/4 |" in t
    assert "| b | busy (2) | 1.000 | 1.000 | 5 | 5 | 2/4 |" in t
    assert "differ: 1 (busy:1)" in t
    with pytest.raises(SystemExit):
        main(["compare", str(a), str(tmp_path / "none")])
