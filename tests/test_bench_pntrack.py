"""The P-N tracking benchmark's core on a short simulated clip: its figures are
tracking.evaluation's on the same rows, its target rule and tables are what they say."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.pntrack import CONFIGS, choose_target, evaluate_sim, lookalike_ids, main, over_seeds, recapture_summary, tables, target_gt
from bench.track import render_scenario, run_sim
from sitl.render import Simulator
from sitl.scenarios import build
from tracking.evaluation import mot_metrics, score_auto_initialised

N_FRAMES = 36


@pytest.fixture(scope="module")
def sim_result(tmp_path_factory):
    sc = build("out-of-view", seed=0, n_frames=N_FRAMES)
    clip = render_scenario(sc, tmp_path_factory.mktemp("pntrack"))
    entry, raw = evaluate_sim(clip, peers=())
    return sc, clip, entry, raw


def test_choose_target_takes_the_longest_visible_run_from_the_first_frame() -> None:
    rows = []
    for f in range(20):
        rows.append([f, 1, 0, 0, 10, 10, 1.0 if f < 10 else 0.0])  # 10 frames, then hidden
        rows.append([f, 2, 50, 0, 10, 10, 0.5 if f == 5 else 1.0])  # broken at frame 5
        rows.append([f, 3, 90, 0, 10, 10, 1.0 if f >= 2 else 0.3])  # not visible enough at the start
    assert choose_target(np.array(rows)) == (1, 0)
    late = np.array([[f, 7, 0, 0, 10, 10, 1.0] for f in (4, 5, 6)] + [[f, 4, 0, 0, 10, 10, 1.0] for f in (4, 5, 6)])
    assert choose_target(late) == (4, 4)  # tie: the lowest id, from the first qualifying frame
    assert choose_target(np.array([[0, 1, 0, 0, 10, 10, 0.5]])) is None


def test_recapture_summary_counts_a_return_under_the_old_id() -> None:
    gt, tr = [], []
    for f in list(range(0, 20)) + list(range(40, 60)):
        gt.append([f, 1, 100, 100, 20, 20, 1.0])
        if f < 20 or f >= 43:  # the old track covers it again 3 frames after the return
            tr.append([f, 9, 101, 100, 20, 20])
    s = recapture_summary(np.array(gt), np.array(tr))
    assert (s["events"], s["recaptured"], s["within_15"], s["frames"]) == (1, 1, 1, [3])


def test_lookalikes_are_the_vehicles_sharing_kind_and_colour() -> None:
    assert lookalike_ids(build("pan-convoy", n_frames=2)) == set(range(1, 9))  # two convoys of white / silver cars
    assert lookalike_ids(build("occlusion", n_frames=2)) == {1, 2, 4}  # the grey cars


def test_sim_figures_are_tracking_evaluation_on_the_same_rows(sim_result) -> None:
    sc, clip, entry, raw = sim_result
    vid, f0 = raw["target"]
    assert entry["target"] == {"vehicle_id": vid, "first_frame": f0}
    truth = Simulator(sc).render(f0).truth
    i = list(truth.ids).index(vid)
    assert truth.visibility[i] >= 0.8
    np.testing.assert_allclose(raw["gt_xywh"][f0], truth.xywh_px[i])
    assert np.allclose(raw["gt_xywh"], target_gt(clip.gt, vid, N_FRAMES, f0), equal_nan=True)
    for key in ("full", "mtd"):
        rows = raw["runs"][key].rows
        expect = score_auto_initialised(raw["gt_xywh"], rows).as_dict()
        got = {k: v for k, v in entry["single"][key].items() if k != "fps"}
        assert got == expect
        m = mot_metrics(clip.gt, rows).as_dict()
        assert {k: entry["mot"][key][k] for k in m} == m
    # The shared run is bench.track's: same frames, same priors, same published rows.
    rows_mtd, gt = run_sim("out-of-view", 0, N_FRAMES, CONFIGS["mtd"])
    np.testing.assert_array_equal(rows_mtd.rows, raw["runs"]["mtd"].rows)
    np.testing.assert_array_equal(gt, clip.gt)


def test_tables_show_the_entry(sim_result) -> None:
    _, _, entry, _ = sim_result
    t = tables({"out-of-view": entry})
    head = [c.strip() for c in t["recall"][0].strip("|").split("|")]
    assert head == ["recall", "ours, full (P-N)", "ours, MTD"]  # no peers were run
    row = [c.strip() for c in t["recall"][2].strip("|").split("|")]
    assert row == ["out-of-view", f"{entry['single']['full']['recall']:.2f}", f"{entry['single']['mtd']['recall']:.2f}"]
    mot = [[c.strip() for c in line.strip("|").split("|")] for line in t["mot"][2:]]
    assert [(r[0], r[1], r[4]) for r in mot] == [
        ("out-of-view", "ours, full (P-N)", str(entry["mot"]["full"]["id_switches"])),
        ("out-of-view", "ours, MTD", str(entry["mot"]["mtd"]["id_switches"])),
    ]


def test_cli_json_is_keyed_by_sequence(capsys) -> None:
    assert main(["--frames", "12", "--scenarios", "orbit", "--no-real", "--no-peers", "--no-speed", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out) == ["orbit"] and set(out["orbit"]["mot"]) == {"full", "mtd"}
    assert main(["--frames", "1"]) == 2


def test_over_seeds_averages_each_configuration_and_keeps_per_seed_switches() -> None:
    def entry(mota: float, switches: int, returns: int, back: int) -> dict:
        mot = {"mota": mota, "idf1": mota + 0.1, "id_switches": switches}
        return {"mot": {"full": mot, "mtd": mot},
                "lookalikes": {"full": {"id_switches": switches}, "mtd": {"id_switches": switches + 1}},
                "recapture": {c: {"events": returns, "recaptured": back, "within_15": back} for c in ("full", "mtd")}}

    s = over_seeds({0: entry(0.2, 1, 2, 1), 3: entry(0.6, 0, 1, 1)})
    full = s["full"]
    assert full["mot"]["mota"] == pytest.approx(0.4) and (full["mot"]["mota_min"], full["mot"]["mota_max"]) == (0.2, 0.6)
    assert full["lookalike_switches"] == {"0": 1, "3": 0}
    assert s["mtd"]["lookalike_switches"] == {"0": 2, "3": 1}
    assert full["recapture"] == {"events": 3, "recaptured": 2, "within_15": 2}


def test_cli_seeds_add_a_table_over_the_seeds(capsys) -> None:
    args = ["--frames", "30", "--scenarios", "occlusion", "--no-real", "--no-peers", "--no-speed"]
    assert main([*args, "--json", "--seeds", "1,0"]) == 0
    out = json.loads(capsys.readouterr().out)
    seeded = out["over_seeds"]
    assert seeded["seeds"] == [1, 0]
    full = seeded["scenarios"]["occlusion"]["full"]["mot"]
    assert list(full["per_seed"]) == ["1", "0"]
    # The ordinary tables are the first seed's, and the table over seeds averages both.
    assert out["occlusion"]["mot"]["full"]["mota"] == full["per_seed"]["1"]["mota"]
    assert full["mota"] == pytest.approx((full["per_seed"]["0"]["mota"] + full["per_seed"]["1"]["mota"]) / 2)
    t = tables(out)
    assert [line.split("|")[1].strip() for line in t["over_seeds"][2:]] == ["occlusion", "occlusion"]


def test_speed_rows_are_medians_over_repeated_runs(capsys) -> None:
    """Each speed clip runs --speed-runs times; a row's total is the median of its runs' medians
    and the table shows every run's figure (the spread a shared machine adds)."""
    args = ["--frames", "8", "--scenarios", "", "--no-real", "--no-peers", "--json"]
    assert main([*args, "--speed-runs", "0"]) == 2
    capsys.readouterr()
    assert main([*args, "--speed-runs", "3"]) == 0
    speed = json.loads(capsys.readouterr().out)["speed"]
    reference = speed.pop("reference_ms")  # the machine's state before and after the clips
    assert len(reference) == 2 and all(v > 0 for v in reference)
    assert len(speed) == 3
    for row in speed.values():
        assert row["runs"] == 3 and len(row["total_ms_runs"]) == 3 and row["frames"] == 8
        assert row["total_ms"] == pytest.approx(float(np.median(row["total_ms_runs"])))
        assert row["fps"] == pytest.approx(1e3 / row["total_ms"])
    lines = tables({"speed": {**speed, "reference_ms": reference}})["speed"]
    assert len(lines) == 2 + 3 + 2
    assert lines[-1].startswith("*Machine reference*") and f"{reference[0]:.1f} ms, then {reference[1]:.1f} ms" in lines[-1]
    runs = next(iter(speed.values()))["total_ms_runs"]
    assert lines[2].split("|")[-2].strip() == ", ".join(f"{v:.1f}" for v in runs)
