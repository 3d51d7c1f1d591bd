"""``--config FILE.toml``: generic mapping onto nested dataclasses, one-line errors, CLI precedence."""

from __future__ import annotations

import dataclasses
import enum
import io
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.app import App, AppConfig, RunMode, SelectionPolicy
from companion.cli import main
from companion.config_file import ConfigError, build, load_config
from tracking.pipeline import PipelineConfig

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "companion.example.toml"


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, enum.Enum):
        return _toml_value(v.value)
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def _to_toml(obj: object, table: str = "") -> str:
    """A dataclass instance as TOML (a test-side writer: the product only reads TOML)."""
    lines, subs = [], []
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            subs.append(_to_toml(v, f"{table}.{f.name}" if table else f.name))
        elif v is not None:
            lines.append(f"{f.name} = {_toml_value(v)}")
    head = [f"[{table}]"] if table else []
    return "\n".join(head + lines) + "\n\n" + "".join(subs)


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def test_the_shipped_example_loads_into_the_nested_configs() -> None:
    cfg = load_config(AppConfig, EXAMPLE)
    assert cfg.source == "v4l2:/dev/video0?size=640x480&fps=25"
    assert cfg.mavlink == ("/dev/ttyAMA0,921600", "udpout:127.0.0.1:14550")
    assert cfg.selection is SelectionPolicy.FIRST and cfg.mode is RunMode.AUTO
    assert (cfg.link.follow_sysid, cfg.link.compid, cfg.link.signing) == (200, 100, None)
    assert cfg.camera is not None and (cfg.camera.fx_px, cfg.camera.distortion) == (554.3, (0.0,) * 5)
    assert cfg.pipeline.motion.max_features == 1000 and cfg.pipeline.tracker.max_coast_s == 1.0
    assert cfg.live.reconnect_max_s == 5.0 and cfg.telemetry.timeout_s == 0.5
    assert cfg.pipeline.motion.k_sigma == PipelineConfig().motion.k_sigma  # keys left out keep the default


def test_every_pipeline_field_maps_whatever_the_sub_configs_are(tmp_path: Path) -> None:
    """Write every field of the pipeline config explicitly (walking the dataclasses, so a new
    sub-config is covered too) and read it back: every field type must be settable."""
    import tomllib

    text = _to_toml(PipelineConfig())
    assert text.count("[") >= 4  # motion, detect, tracker, tracker.association, ...
    assert build(PipelineConfig, tomllib.loads(text)) == PipelineConfig()
    # and one nested change, through three levels of tables
    text = "[tracker.kalman]\nprocess_var = 0.75\n[motion]\nk_sigma = 3\n"
    got = build(PipelineConfig, tomllib.loads(text))
    assert got.tracker.kalman.process_var == 0.75 and got.motion.k_sigma == 3.0 and isinstance(got.motion.k_sigma, float)


@dataclasses.dataclass(frozen=True, slots=True)
class _Inner:
    rate_hz: float = 1.0
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError(f"_Inner.rate_hz must be > 0, got {self.rate_hz}")


@dataclasses.dataclass(frozen=True, slots=True)
class _Outer:
    inner: _Inner = dataclasses.field(default_factory=_Inner)
    maybe: _Inner | None = None
    size: tuple[int, int] | None = None
    policy: SelectionPolicy = SelectionPolicy.NONE


def test_a_new_nested_dataclass_needs_no_loader_change() -> None:
    got = build(_Outer, {"inner": {"rate_hz": 2, "names": ["a", "b"]}, "maybe": {}, "size": [640, 480], "policy": "largest"})
    assert got == _Outer(_Inner(2.0, ("a", "b")), _Inner(), (640, 480), SelectionPolicy.LARGEST)
    assert build(_Outer, {}) == _Outer()


@pytest.mark.parametrize("text, needle", [
    ("sourc = 'x'\n", "unknown key sourc"),
    ("source = 'sim:busy'\n[pipeline.motion]\nk_sigmaa = 2\n", "unknown key pipeline.motion.k_sigmaa"),
    ("source = 'sim:busy'\n[pipeline.motion]\nmax_features = 'many'\n", "pipeline.motion.max_features must be an integer, got 'many'"),
    ("source = 'sim:busy'\n[pipeline.motion]\nmax_features = 10.5\n", "pipeline.motion.max_features must be an integer"),
    ("source = 'sim:busy'\n[pipeline.motion]\nk_sigma = -1\n", "pipeline.motion: MotionConfig.k_sigma"),
    ("source = 'sim:busy'\nhfov_deg = true\n", "hfov_deg must be a number, got True"),
    ("source = 'sim:busy'\nhfov_deg = 500\n", "AppConfig.hfov_deg must be in [1.0, 170.0]"),
    ("source = 'sim:busy'\nselection = 'best'\n", "selection must be one of 'none', 'first', 'largest'"),
    ("source = 'sim:busy'\nmavlink = 'udpin:1'\n", "mavlink must be an array"),
    ("source = 'sim:busy'\nresize = [640]\n", "resize must be an array of 2 values"),
    ("source = 'sim:busy'\n[camera]\nwidth_px = 640\n", "missing key camera.height_px"),
    ("source = 'sim:busy'\nlink = 3\n", "link must be a table"),
    ("source = 'sim:busy'\n[link.signing]\npassphrase = 'a'\nkey_file = 'k'\n", "link.signing needs exactly one of passphrase or key_file"),
    ("source = 'sim:busy'\n[link.signing]\nkey_file = '/nonexistent/key'\n", "link.signing: [Errno 2]"),
    ("source = 'sim:busy'\n[live]\nreconnect_max_s = 0.1\nreconnect_initial_s = 1\n", "live: LiveConfig.reconnect_max_s must be >="),
    ("source = 'sim:busy\n", "not valid TOML"),
    ("", "missing key source"),
])
def test_bad_config_is_one_error_naming_the_key(tmp_path: Path, text: str, needle: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_config(AppConfig, p)
    msg = str(e.value)
    assert needle in msg and str(p) in msg and "\n" not in msg, msg


def test_signing_from_a_passphrase(tmp_path: Path) -> None:
    cfg = load_config(AppConfig, _write(tmp_path, "source = 'sim:busy'\n[link.signing]\npassphrase = 'secret'\naccept_unsigned_telemetry = false\n"))
    import hashlib

    assert cfg.link.signing.key == hashlib.sha256(b"secret").digest() and not cfg.link.signing.accept_unsigned_telemetry


def test_command_line_overrides_the_file(tmp_path: Path, capsys) -> None:
    p = _write(tmp_path, "source = 'file:/nonexistent/video.mp4'\nmax_frames = 100000\nmode = 'offline'\nprogress_interval_s = 0\n")
    assert main(["--config", str(p)]) == 2
    assert "no such file" in capsys.readouterr().err
    out = tmp_path / "tracks.csv"
    assert main(["--config", str(p), "--source", "sim:busy?frames=4", "--max-frames", "3", "--tracks-out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "3 frames processed" in err  # --max-frames 3 beat the file's 100000
    assert out.exists()
    bad = _write(tmp_path, "source = 'sim:busy'\n[pipeline]\nmotion = 1\n")
    assert main(["--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "pipeline.motion must be a table" in err
    assert main(["--config", str(tmp_path / "none.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_offline_refuses_a_live_source(capsys) -> None:
    assert main(["--source", "rtsp://127.0.0.1:9/cam", "--offline"]) == 2
    assert "live source" in capsys.readouterr().err
    assert main(["--realtime", "--offline"]) == 2


def test_realtime_replays_a_file_at_its_frame_rate(tmp_path: Path) -> None:
    path = tmp_path / "v.mp4"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 20, (160, 120))
    for k in range(10):
        wr.write(np.full((120, 160, 3), 10 * k, np.uint8))
    wr.release()
    times: list[int] = []
    cfg = AppConfig(source=f"file:{path}", mode="realtime", progress_interval_s=0)
    t0 = time.monotonic()
    app = App(cfg, out=io.StringIO(), observer=lambda r: times.append(r.frame.t_ns))
    assert app.run() == 0
    dt = time.monotonic() - t0
    s = app.stats()
    assert s.frames_in == 10 and s.frames_processed + s.frames_dropped == 10
    assert dt >= 9 / 20 - 0.02  # paced at 20 fps, not as fast as it can
    assert all(abs(t / 1e9 - t0) < dt + 1 for t in times)  # stamped on our clock at release
    gaps = np.diff(times) / 1e9
    assert np.all(gaps >= 0.05 - 0.02)


def test_help_explains_every_option_of_the_issue(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for opt, words in [("--source", "rtsp://"), ("--mavlink", "connection string"), ("--config", "TOML"), ("--tracks-out", "MOTChallenge"),
                       ("--resize", "W x H"), ("--realtime", "dropping"), ("--offline", "every frame"), ("--max-frames", "stop after N")]:
        assert opt in text, opt
        assert words in text, (opt, words)
    assert "Exit codes: 0 success, 1 runtime failure, 2 bad option or input, 130 interrupted" in text
