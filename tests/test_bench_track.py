"""bench.track's seed handling: parsing, the summary over seeds, and a short real run."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from bench.track import main, parse_seeds, summarise_seeds


def test_parse_seeds_keeps_order_and_rejects_bad_lists():
    assert parse_seeds("3,0,1") == (3, 0, 1)
    for bad in ("", "a,1", "1,1", "-1,2"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_seeds(bad)


def test_summary_is_the_mean_with_the_range_of_mota_and_idf1():
    per_seed = {
        0: {"mota": 0.2, "idf1": 0.5, "id_switches": 3, "precision": float("nan"), "name": "x"},
        2: {"mota": 0.6, "idf1": 0.7, "id_switches": 4, "precision": 0.9, "name": "x"},
    }
    s = summarise_seeds(per_seed)
    assert s["mota"] == pytest.approx(0.4) and s["idf1"] == pytest.approx(0.6)
    assert s["id_switches"] == pytest.approx(3.5)
    assert s["precision"] == pytest.approx(0.9)  # a seed without the figure does not drag it to NaN
    assert (s["mota_min"], s["mota_max"], s["idf1_min"], s["idf1_max"]) == (0.2, 0.6, 0.5, 0.7)
    assert s["seeds"] == [0, 2] and s["per_seed"]["2"]["mota"] == 0.6
    assert "name" not in s  # only numbers are averaged


def test_several_seeds_run_each_scenario_once_per_seed(capsys):
    assert main(["--json", "--no-real", "--scenarios", "occlusion", "--frames", "40", "--seeds", "0,1"]) == 0
    out = json.loads(capsys.readouterr().out)["occlusion"]
    assert out["seeds"] == [0, 1]
    runs = [out["per_seed"][k] for k in ("0", "1")]
    # Different seeds are different clips (other textures and start positions) ...
    assert runs[0]["num_gt_ids"] != runs[1]["num_gt_ids"] or runs[0]["mota"] != runs[1]["mota"]
    # ... and the headline figures are their mean.
    for key in ("mota", "idf1", "num_gt_ids"):
        assert out[key] == pytest.approx(np.mean([r[key] for r in runs]))
    assert out["mota_min"] == min(r["mota"] for r in runs) and out["mota_max"] == max(r["mota"] for r in runs)


def test_a_bad_seed_list_is_a_usage_error_not_a_traceback(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--no-real", "--seeds", "1,x"])
    assert e.value.code == 2
    assert "--seeds" in capsys.readouterr().err
