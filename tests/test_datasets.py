"""Readers: tolerant where files vary, precise errors where they are broken, write->read identity."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.datasets import (
    DATA_ENV_VAR,
    DataNotFoundError,
    DatasetError,
    MalformedLineError,
    MotRows,
    data_root,
    detect_format,
    read_mot,
    read_uav123_groundtruth,
    read_vivid_groundtruth,
    require_sequence,
    write_mot_tracks,
)

PROJECT = Path(__file__).resolve().parent.parent
SHARED = PROJECT.parent / "shared" / "data"


def _write(tmp_path: Path, text: str, name: str = "f.txt") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_vivid_tolerates_separators_and_blank_lines_and_scales(tmp_path: Path) -> None:
    p = _write(tmp_path, "118,14,22,27\n\n119 16\t22 , 28  \r\n120\t18\t20\t26\n\n")
    want = np.array([[118, 14, 22, 27], [119, 16, 22, 28], [120, 18, 20, 26]], dtype=float)
    np.testing.assert_array_equal(read_vivid_groundtruth(p), want)
    np.testing.assert_allclose(read_vivid_groundtruth(p, scale=0.75), want * 0.75)


def test_uav123_nan_lines_are_absent_rows(tmp_path: Path) -> None:
    p = _write(tmp_path, "475,221,69,35\nNaN,NaN,NaN,NaN\n485,216,66,33\n")
    gt = read_uav123_groundtruth(p)
    assert gt.shape == (3, 4) and np.isnan(gt[1]).all() and gt[2, 0] == 485


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        ("1,2,3,4\n\n1,2,x,4\n", 3, "expected numbers"),
        ("1,2,3,4\n1,2,3\n", 2, "4 fields"),
        ("1,2,-3,4\n", 1, "w,h >= 0"),
        ("", 1, "no boxes"),
    ],
)
def test_malformed_xywh_names_file_and_line(tmp_path: Path, text: str, line: int, words: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(MalformedLineError, match=words) as e:
        read_vivid_groundtruth(p)
    assert e.value.line_no == line and e.value.path == p and f"{p}:{line}:" in str(e.value)


def test_missing_file_is_a_dataset_error(tmp_path: Path) -> None:
    with pytest.raises(DataNotFoundError, match="no such file"):
        read_mot(tmp_path / "absent.txt")


def test_mot_column_counts_and_defaults(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        "1,1,10,20,30,40\n"  # 6 columns: conf 1, class/visibility -1
        "1,2,10,20,30,40,0\n"  # 7
        "2,1,11,21,31,41,1,3,0.5\n"  # MOT GT, 9
        "2,2,1.5,2.5,3,4,0.9,-1,-1,-1\n"  # MOT tracks, 10
        "3,1.0,1,2,3,4,1,1,1,7,8\n",  # 11: extras ignored; integral float id accepted
    )
    m = read_mot(p)
    np.testing.assert_array_equal(m.frame, [1, 1, 2, 2, 3])
    np.testing.assert_array_equal(m.id, [1, 2, 1, 2, 1])
    np.testing.assert_array_equal(m.conf, [1, 0, 1, 0.9, 1])
    np.testing.assert_array_equal(m.class_id, [-1, -1, 3, -1, 1])
    np.testing.assert_array_equal(m.visibility, [-1, -1, 0.5, -1, 1])
    np.testing.assert_array_equal(m.xywh_px[3], [1.5, 2.5, 3, 4])
    assert m.frame.dtype.kind == "i" and m.rows().shape == (5, 7)
    assert len(read_mot(_write(tmp_path, "\n", "empty.txt"))) == 0


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        ("1,1,1,1,1,1\n1.5,2,1,1,1,1\n", 2, "frame must be an integer"),
        ("1,a,1,1,1,1\n", 1, "expected numbers"),
        ("0,1,1,1,1,1\n", 1, "1-based"),
        ("1,1,1,1,1\n", 1, ">= 6 fields"),
        ("1,1,nan,1,1,1\n", 1, "finite"),
        ("1,1,1,1,1,1\n2,1,1,1,1,1\n1,1,5,5,5,5\n", 3, "already in frame 1 \\(line 1\\)"),
    ],
)
def test_malformed_mot_names_file_and_line(tmp_path: Path, text: str, line: int, words: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(MalformedLineError, match=words) as e:
        read_mot(p)
    assert e.value.line_no == line


finite = st.floats(-1e6, 1e6, allow_nan=False, width=64)
mot_rows = st.lists(
    st.tuples(
        st.integers(1, 10_000), st.integers(-5, 10_000), st.tuples(finite, finite, finite, finite),
        finite, st.integers(-1, 12), finite,
    ),
    max_size=30,
    unique_by=lambda r: (r[0], r[1]),
)


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mot_rows)
def test_write_then_read_is_identity(tmp_path: Path, rows: list) -> None:
    x = MotRows(
        np.array([r[0] for r in rows], dtype=int), np.array([r[1] for r in rows], dtype=int),
        np.array([r[2] for r in rows], dtype=float).reshape(-1, 4), np.array([r[3] for r in rows], dtype=float),
        np.array([r[4] for r in rows], dtype=int), np.array([r[5] for r in rows], dtype=float),
    )
    p = tmp_path / "tracks.txt"
    write_mot_tracks(p, x)
    y = read_mot(p)
    for name in MotRows.__slots__:
        np.testing.assert_array_equal(getattr(y, name), getattr(x, name), err_msg=name)
        assert getattr(y, name).dtype.kind == getattr(x, name).dtype.kind, name


def test_written_tracks_are_motchallenge_lines(tmp_path: Path) -> None:
    p = tmp_path / "t.txt"
    write_mot_tracks(p, MotRows.tracks([3], [7], [[1.5, 2, 30, 40]], [0.25]))
    assert p.read_text() == "3,7,1.5,2,30,40,0.25,-1,-1,-1\n"


def test_detect_format(tmp_path: Path) -> None:
    assert detect_format(_write(tmp_path, "\n1,2,3,4\n", "a")) == "vivid"
    assert detect_format(_write(tmp_path, "1,1,3,4,5,6,1,1,1\n", "b")) == "mot"
    with pytest.raises(MalformedLineError, match="pass --format"):
        detect_format(_write(tmp_path, "1,2,3,4,5\n", "c"))


def test_data_root_prefers_env_then_shared_folder(tmp_path: Path) -> None:
    assert data_root({DATA_ENV_VAR: str(tmp_path)}) == tmp_path
    assert data_root({}) == (SHARED.resolve() if SHARED.is_dir() else None)


def test_require_sequence_says_what_is_missing_and_how_to_fix(tmp_path: Path) -> None:
    env = {DATA_ENV_VAR: str(tmp_path)}
    with pytest.raises(DataNotFoundError, match=f"vivid/egtest01: missing {tmp_path}.*{DATA_ENV_VAR}"):
        require_sequence("vivid/egtest01", environ=env)
    d = tmp_path / "vivid" / "egtest01"
    d.mkdir(parents=True)
    (d / "egTest01.mp4").write_bytes(b"")
    with pytest.raises(DataNotFoundError, match="groundtruth_640x480.txt"):
        require_sequence("vivid/egtest01", environ=env)
    (d / "groundtruth_640x480.txt").write_text("1,2,3,4\n")
    seq = require_sequence("vivid/egtest01", environ=env)
    assert seq.video_path == d / "egTest01.mp4" and seq.groundtruth_path.is_file()
    u = tmp_path / "uav123" / "truck4"
    u.mkdir(parents=True)
    with pytest.raises(DataNotFoundError, match="frames"):
        require_sequence("uav123/truck4", environ=env)
    with pytest.raises(DatasetError, match="expected 'vivid/<name>'"):
        require_sequence("egtest01", environ=env)


needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason=f"no shared data at {SHARED} (fresh clone)")


@needs_shared
def test_real_sequences_read() -> None:
    vivid = require_sequence("vivid/egtest01", root=SHARED)
    gt = read_vivid_groundtruth(vivid.groundtruth_path)
    assert gt.shape == (1821, 4) and not np.isnan(gt).any()  # README: 1821 frames, always in view
    np.testing.assert_array_equal(gt[0], [118, 14, 22, 27])
    uav = require_sequence("uav123/truck4", root=SHARED)
    g = read_uav123_groundtruth(uav.groundtruth_path)
    assert g.shape == (len(list(uav.frames_dir.glob("*.jpg"))), 4) == (421, 4)
