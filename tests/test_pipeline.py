"""End to end: simulated frames through the whole pipeline, and the offline entry point."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl import scenarios
from sitl.render import Simulator
from sitl.telemetry import telemetry_at_frames
from tracking.geometry import iou_matrix
from tracking.motion import HomographyPrior
from tracking.pipeline import Pipeline
from tracking.prior import homography_prior
from tracking.tracker import published
from tracking.types import Frame



def _run(name: str, n: int, seed: int = 0):
    sc = scenarios.build(name, seed=seed, n_frames=n)
    sim, tel = Simulator(sc), telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    pipe = Pipeline()
    for k in range(n):
        f = sim.render(k)
        prior = HomographyPrior(homography_prior(sim.k, r_bc, tel[k - 1], tel[k]), confident=True) if k else None
        yield f, pipe.step(Frame(k, f.t_ns, f.image_bgr), prior)


def test_an_isolated_vehicle_keeps_its_box_and_its_id() -> None:
    """occlusion, first 150 frames: car 1 drives alone in the far lane, in full view."""
    ids, ious = [], []
    for f, res in _run("occlusion", 150):
        t = f.truth
        i = int(np.flatnonzero(t.ids == 1)[0])
        assert t.in_view[i] and t.visibility[i] > 0.9  # the premise of the test
        pub = published(res.tracks)
        if not pub:
            continue
        iou = iou_matrix(t.xywh_px[i], np.array([tr.xywh_px for tr in pub]))[0]
        j = int(np.argmax(iou))
        if iou[j] > 0 or ids:
            ids.append(pub[j].id)
            ious.append(float(iou[j]))
    assert len(ids) >= 130, "the car must be tracked from within 20 frames of the start"
    assert len(set(ids)) == 1, f"its track changed ID: {sorted(set(ids))}"
    assert min(ious) >= 0.5, f"worst IoU {min(ious):.2f}"


def test_pipeline_is_deterministic() -> None:
    a = [[(t.id, t.xywh_px) for t in res.tracks] for _, res in _run("occlusion", 40)]
    b = [[(t.id, t.xywh_px) for t in res.tracks] for _, res in _run("occlusion", 40)]
    assert a == b and any(a)


def test_tracks_out_is_read_back_by_bench_score(tmp_path: Path) -> None:
    from sitl.export import export_scenario

    export_scenario(scenarios.build("occlusion", seed=0, n_frames=80), tmp_path)
    out = tmp_path / "tracks.csv"
    r = subprocess.run(
        [sys.executable, "-m", "companion.cli", "--source", f"file:{tmp_path / 'video.mp4'}", "--tracks-out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stderr
    rows = np.loadtxt(out, delimiter=",", ndmin=2)
    assert rows.shape[1] == 10 and rows[:, 0].min() >= 1 and rows[:, 0].max() <= 80
    assert np.all(rows[:, 7:] == -1)
    from bench.score import score_files

    m = score_files(tmp_path / "gt.csv", out)
    assert m["format"] == "mot" and m["num_frames"] == 80
    assert m["mota"] > 0.3 and m["idf1"] > 0.3  # the tracker finds the cars in the exported video


@pytest.mark.parametrize("args,needle", [(["--source", "file:/no/such.mp4"], "no such file"), (["--resize", "640"], "--resize")])
def test_bad_run_options_are_one_line(args: list[str], needle: str) -> None:
    r = subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args, option", [
    (["--source", "sim:pan-convoy", "--max-frames", "2", "--tracks-out", "{missing}/t.csv"], "--tracks-out"),
    (["--source", "sim:pan-convoy", "--max-frames", "2", "--tracks-out", "{dir}"], "--tracks-out"),
    (["review", "{dir}/f.mcap", "--plot", "{missing}/p.png"], "--plot"),
    (["replay", "{dir}/f.mcap", "--tracks-out", "{missing}/t.csv"], "--tracks-out"),
    (["log", "recover", "{dir}/f.mcap", "--out", "{missing}/r.mcap"], "--out"),
])
def test_an_output_file_that_cannot_be_written_is_refused_before_any_work(tmp_path: Path, capsys, args: list[str],
                                                                           option: str) -> None:
    """A missing directory or a directory given as the file: one line naming the option, exit
    2, and nothing run (no frame processed, nothing created), not an OSError after the work."""
    from companion.cli import main

    argv = [a.format(missing=tmp_path / "missing", dir=tmp_path) for a in args]
    assert main(argv) == 2
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert len(err.splitlines()) == 1 and f"argument {option}:" in err, err
    assert ("does not exist" in err) if "{missing}" in " ".join(args) else ("is a directory" in err)
    assert "frames" not in cap.out + cap.err  # no progress line: refused before tracking began
    assert list(tmp_path.iterdir()) == []


def test_the_priors_ground_mapping_reaches_the_clustering() -> None:
    """busy's first frames seen from 100 m (3.7 px/m: eps_px 20 spans 5.4 m): with
    ``ground_eps_m`` the telemetry prior's ground mapping cuts frame 1's blobs differently; a
    prior without one (no position) leaves them as with it off."""
    import dataclasses

    from tracking.pipeline import PipelineConfig
    from tracking.prior import telemetry_prior

    sc = scenarios.build("busy", seed=0, n_frames=2)
    sim, tel = Simulator(sc), telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    base = PipelineConfig(learning=None)
    on = dataclasses.replace(base, detect=dataclasses.replace(base.detect, ground_eps_m=4.5))
    frames = [Frame(k, r.t_ns, r.image_bgr) for k, r in enumerate(map(sim.render, range(2)))]
    full = telemetry_prior(sim.k, r_bc, tel[0], tel[1])
    assert full.ground_from_image is not None
    bare = HomographyPrior(full.H, confident=True)

    def blobs(config: PipelineConfig, prior: HomographyPrior) -> np.ndarray:
        pipe = Pipeline(config)
        pipe.step(frames[0])
        return pipe.step(frames[1], prior).blobs.xywh_px

    off = blobs(base, full)
    assert len(off) > 10
    assert not np.array_equal(blobs(on, full), off)
    np.testing.assert_array_equal(blobs(on, bare), off)
