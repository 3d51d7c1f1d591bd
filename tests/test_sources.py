"""Sources by URI: every frame in order with capture times, clear errors for bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.sources import SourceError, open_source, parse_resize


def _frames(n: int, w: int = 96, h: int = 64) -> list[np.ndarray]:
    rng = np.random.default_rng(5)
    out = []
    for k in range(n):
        img = np.full((h, w, 3), 40, np.uint8)
        cv2.rectangle(img, (4 * k, 10), (4 * k + 12, 30), (255, 255, 255), -1)  # a box that moves
        out.append(np.clip(img + rng.integers(0, 5, img.shape), 0, 255).astype(np.uint8))
    return out


def test_file_source_delivers_every_frame_in_order_with_times(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (96, 64))
    frames = _frames(12)
    for f in frames:
        wr.write(f)
    wr.release()
    with open_source(f"file:{path}") as src:
        got = list(src)
        assert src.info.fps == pytest.approx(10.0) and src.info.size_px == (96, 64)
    assert [f.index for f in got] == list(range(12))
    assert [f.t_ns for f in got] == [k * 100_000_000 for k in range(12)]
    # The moving box is where it was written: frames are not skipped or reordered.
    for f, ref in zip(got, frames):
        col = np.argmax(f.image_bgr[20, :, 0] > 128)
        assert abs(col - np.argmax(ref[20, :, 0] > 128)) <= 1


def test_resize_is_applied_and_validated(tmp_path: Path) -> None:
    for k, f in enumerate(_frames(3)):
        cv2.imwrite(str(tmp_path / f"{k:04d}.png"), f)
    with open_source(f"images:{tmp_path}", resize=(48, 32)) as src:
        assert {f.image_bgr.shape for f in src} == {(32, 48, 3)}
    assert parse_resize("640x480") == (640, 480)
    for bad in ("640", "0x480", "axb"):
        with pytest.raises(ValueError, match="--resize"):
            parse_resize(bad)


def test_image_pattern_orders_by_number_and_directory_by_name(tmp_path: Path) -> None:
    frames = _frames(11)
    for k, f in enumerate(frames, start=1):
        cv2.imwrite(str(tmp_path / f"{k}.png"), f)  # 1.png .. 11.png: name order != number order
    with open_source(f"images:{tmp_path}/%d.png?fps=10") as src:
        got = list(src)
    assert len(got) == 11 and got[1].t_ns == 100_000_000
    assert np.array_equal(got[9].image_bgr, frames[9])  # 10.png is the tenth frame
    with open_source(f"images:{tmp_path}") as src:
        by_name = list(src)
    assert np.array_equal(by_name[1].image_bgr, frames[9])  # sorted names: 1, 10, 11, 2, ...


@pytest.mark.parametrize(
    "make_uri,needle",
    [
        (lambda d: f"file:{d}/missing.mp4", "no such file"),
        (lambda d: f"file:{d}/garbage.mp4", "video"),
        (lambda d: f"file:{d}/empty", "is a directory; for the images in it use images:"),
        (lambda d: f"images:{d}/nothing", "no such directory"),
        (lambda d: f"images:{d}/%d%d.png", "printf"),
        (lambda d: f"images:{d}/empty", "no images"),
        (lambda d: f"images:{d}/broken", "cannot decode"),
        (lambda d: "sim:nowhere", "unknown scenario"),
        (lambda d: "sim:busy?speed=3", "unknown option"),
        (lambda d: "rtmp://example", "unknown scheme"),
        (lambda d: "video.mp4", "SCHEME:WHAT"),
    ],
)
def test_bad_sources_raise_one_clear_error(tmp_path: Path, make_uri, needle: str) -> None:
    (tmp_path / "garbage.mp4").write_bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    (tmp_path / "empty").mkdir()
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "0001.jpg").write_bytes(b"not a jpeg")
    uri = make_uri(tmp_path)
    with pytest.raises(SourceError, match=needle) as e:
        open_source(uri)
    assert uri in str(e.value) and "\n" not in str(e.value)


def test_sim_source_matches_the_simulator() -> None:
    from sitl import scenarios
    from sitl.render import Simulator

    with open_source("sim:orbit?seed=2&frames=3") as src:
        got = list(src)
    ref = Simulator(scenarios.build("orbit", seed=2, n_frames=3)).render(2)
    assert len(got) == 3 and np.array_equal(got[2].image_bgr, ref.image_bgr) and got[2].t_ns == ref.t_ns


def test_a_truncated_video_is_reported_in_the_run_summary_and_keeps_its_frames(tmp_path: Path) -> None:
    """A video cut short (a half-copied file) decodes as if complete: the frames that are there
    are tracked and written, and the offline run's and the app's summaries both say how many of
    the header's frames came; the whole file, or a run stopped by --max-frames, says nothing."""
    import io

    from companion.app import AppConfig, run_app
    from companion.run import run_offline
    from companion.sources import truncation_note

    from sitl import scenarios
    from sitl.render import Simulator

    sim = Simulator(scenarios.build("occlusion", seed=0, n_frames=60))  # cars in view from the start
    whole, cut = tmp_path / "whole.avi", tmp_path / "cut.avi"
    wr = cv2.VideoWriter(str(whole), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for k in range(60):
        wr.write(sim.render(k).image_bgr)
    wr.release()
    data = whole.read_bytes()
    cut.write_bytes(data[: len(data) * 3 // 4])
    with open_source(f"file:{cut}") as src:
        n_cut = len(list(src))
        assert src.info.n_frames == 60  # the header still says 60
    assert 30 <= n_cut <= 50

    def offline(path: Path, **kw) -> tuple[str, np.ndarray]:
        out = io.StringIO()
        tracks = tmp_path / f"{path.stem}.csv"
        assert run_offline(f"file:{path}", tracks_out=tracks, out=out, **kw) == 0
        rows = np.loadtxt(tracks, delimiter=",", ndmin=2) if tracks.stat().st_size else np.zeros((0, 10))
        return out.getvalue(), rows

    text, rows = offline(cut)
    assert f"{n_cut} frames" in text and f"the video ended after {n_cut} of the 60 frames its header declares" in text
    assert len(rows) and rows[:, 0].max() <= n_cut  # what was there is tracked and written
    assert "WARNING" not in offline(whole)[0] and "WARNING" not in offline(cut, max_frames=4)[0]
    out = io.StringIO()
    assert run_app(AppConfig(source=f"file:{cut}", progress_interval_s=0.0), out=out, install_signal_handlers=False) == 0
    assert f"the video ended after {n_cut} of the 60 frames" in out.getvalue()
    # Containers whose counts are estimates may be a frame or two out: not flagged.
    assert truncation_note(1819, 1821) is None and truncation_note(900, 1821) is not None
    assert truncation_note(5, None) is None


def test_a_bad_image_in_a_sequence_costs_its_frame_not_the_run(tmp_path: Path) -> None:
    """An undecodable image mid-sequence is skipped and one of another size is brought to the
    first's: the frames after them keep their numbers and times, and the summary names both."""
    import io

    from companion.run import run_offline

    frames = _frames(12)
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"{k:04d}.png"), f)
    (tmp_path / "0004.png").write_bytes(b"not a png")
    cv2.imwrite(str(tmp_path / "0007.png"), cv2.resize(frames[7], (48, 32)))
    with open_source(f"images:{tmp_path}?fps=10") as src:
        got = list(src)
        notes = src.notes()
    assert [f.index for f in got] == [k for k in range(12) if k != 4]
    assert [f.t_ns for f in got] == [k * 100_000_000 for k in range(12) if k != 4]
    assert {f.image_bgr.shape for f in got} == {(64, 96, 3)}
    assert np.array_equal(got[4].image_bgr, frames[5])
    assert notes == ["1 image(s) could not be decoded and were skipped (0004.png)",
                     "1 image(s) not 96x64 like the first were resized to 96x64 (0007.png)"]
    out = io.StringIO()
    assert run_offline(f"images:{tmp_path}", tracks_out=tmp_path / "t.csv", out=out) == 0
    assert "11 frames" in out.getvalue() and "skipped (0004.png)" in out.getvalue() and "resized to 96x64 (0007.png)" in out.getvalue()
