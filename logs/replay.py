"""Re-run the pipeline on a recorded flight and compare with what it recorded.

Replay sees what the live pipeline saw: each frame's JPEG decoded by
:func:`logs.recorder.pipeline_image` (the live run fed its pipeline the same decoded JPEG), the
recorded capture time ``t_ns`` (the Kalman model uses the real dt) and the recorded telemetry
prior (the homography the live loop computed from MAVLink at that frame). Frames that failed
live (``vision_error``) rebuild the pipeline here too, with the ID counter running on, as the
app does. With the recorded configuration the tracks must come out identical (same IDs, states
and boxes to the bit); with another one, :class:`ReplayResult` says what changed.
"""

from __future__ import annotations

import itertools
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from logs import schemas as S
from logs.configio import from_dict, merge, to_dict
from logs.reader import FlightError, FlightReader

__all__ = ["RecordedFrame", "RecordedFlight", "open_recorded", "load_config_file", "config_changes", "ReplayResult", "replay"]


@dataclass(frozen=True, slots=True)
class RecordedFrame:
    index: int
    t_ns: int
    log_time_ns: int
    jpeg: bytes | None
    prior: Any  # tracking.motion.HomographyPrior or None
    tracks: dict | None  # the recorded /tracks document
    truth: dict | None


def _prior(doc: dict | None):
    from tracking.motion import HomographyPrior

    p = (doc or {}).get("prior")
    if p is None:
        return None
    g = p.get("ground_from_image")  # absent in recordings made before it was recorded
    return HomographyPrior(np.array(p["H"], float).reshape(3, 3), confident=bool(p["confident"]),
                           ground_from_image=None if g is None else np.array(g, float).reshape(3, 3))


class RecordedFlight:
    """A flight record opened for its frames (streamed, not loaded whole)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.metadata = FlightReader(self.path).front_metadata()
        self.truncated: str | None = None  # known once recorded() has read to the end
        src = self._meta("source")
        if not src:
            raise FlightError(self.path, "no 'source' metadata: not a uav-companion flight record")
        self.fps = float(src.get("fps") or 25.0)
        self.size_px = tuple(src.get("size_px") or (0, 0))
        self.n_frames: int | None = None
        image = self._meta("image") or {}
        self.image_every = int(image.get("every", 1))
        self.exact = bool(image.get("exact_replay", True))  # the live pipeline tracked the recorded JPEG
        self._last_prior: tuple[int, Any] | None = None

    def _meta(self, name: str) -> dict:
        return {k: _loads(v) for k, v in self.metadata.get(name, {}).items()}

    @property
    def pipeline_config(self) -> dict:
        cfg = self._meta("config").get("pipeline")
        if cfg is None:
            raise FlightError(self.path, "no recorded pipeline configuration")
        return cfg

    def recorded(self) -> Iterator[RecordedFrame]:
        """Frames in recorded order with their image (None when decimated), prior and tracks."""
        jpeg: dict[int, bytes] = {}
        tracks: dict[int, dict] = {}
        truth: dict[int, dict] = {}
        reader = FlightReader(self.path, topics=(S.IMAGE, S.TRACKS, S.MOTION, S.GROUND_TRUTH))
        for topic, t, m in reader:
            if topic == S.IMAGE:
                jpeg = {t: bytes(m.data)}
            elif topic == S.TRACKS:
                tracks = {t: m}
            elif topic == S.GROUND_TRUTH:
                truth = {t: m}
            elif topic == S.MOTION:
                yield RecordedFrame(int(m["frame_index"]), int(m["t_ns"]), t, jpeg.get(t), _prior(m), tracks.get(t), truth.get(t))
        self.truncated = reader.truncated

    def frames(self) -> Iterator:
        """As a source: Frames of the pixels the pipeline saw, skipping frames without an image."""
        from logs.recorder import pipeline_image
        from tracking.types import Frame

        for r in self.recorded():
            if r.jpeg is None:
                continue
            self._last_prior = (r.index, r.prior)
            yield Frame(r.index, r.t_ns, pipeline_image(r.jpeg))

    def prior(self, index: int):
        p = self._last_prior
        return p[1] if p is not None and p[0] == index else None


def _loads(v: str) -> Any:
    try:
        return json.loads(v)
    except ValueError:
        return v


def open_recorded(path: Path) -> RecordedFlight:
    return RecordedFlight(path)


def load_config_file(path: Path) -> dict:
    """A pipeline config override: TOML (``[motion]``, ``[detect]``, ``[tracker.kalman]`` ... or
    the same under ``[pipeline]``) or JSON. ValueError with the file and the reason."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"config {str(path)!r}: {e.strerror or e}") from None
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"config {str(path)!r}: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"config {str(path)!r}: expected a table")
    return data.get("pipeline", data)


def config_changes(a: Any, b: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """Dotted paths whose values differ between two config dicts: (path, recorded, new)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += config_changes(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
        return out
    return [] if a == b else [(prefix, a, b)]


@dataclass
class ReplayResult:
    frames: int = 0
    frames_without_image: int = 0
    frames_differing: int = 0
    first_differences: list[str] = field(default_factory=list)
    recorded_ids: set[int] = field(default_factory=set)
    replay_ids: set[int] = field(default_factory=set)
    recorded_rows: int = 0
    replay_rows: int = 0
    config_changes: list[tuple[str, Any, Any]] = field(default_factory=list)
    truncated: str | None = None
    tracks_rows: list[str] = field(default_factory=list)
    recorded_tracks_rows: list[str] = field(default_factory=list)
    gt_lines: list[str] = field(default_factory=list)
    exact_record: bool = True  # recorded with exact_replay: the pipeline saw what the record holds

    def metrics(self) -> dict | None:
        """bench.score's metrics of the recorded and the replayed tracks, for simulated flights."""
        if not self.gt_lines:
            return None
        from logs.review import score_lines

        return {"recorded": score_lines(self.gt_lines, self.recorded_tracks_rows), "replay": score_lines(self.gt_lines, self.tracks_rows)}

    @property
    def identical(self) -> bool:
        return self.exact_record and self.frames > 0 and self.frames_differing == 0 and self.frames_without_image == 0

    def as_dict(self) -> dict:
        return {"frames": self.frames, "frames_without_image": self.frames_without_image, "identical": self.identical,
                "exact_record": self.exact_record,
                "frames_differing": self.frames_differing, "first_differences": self.first_differences,
                "recorded_track_ids": len(self.recorded_ids), "replay_track_ids": len(self.replay_ids),
                "recorded_rows": self.recorded_rows, "replay_rows": self.replay_rows,
                "config_changes": [{"field": p, "recorded": a, "replay": b} for p, a, b in self.config_changes],
                "truncated": self.truncated}


def _key(t: dict) -> tuple:
    return (t["id"], t["state"], tuple(t["xywh_px"]))


def replay(path: Path, override: dict | None = None, *, on_frame: Callable[[int], None] | None = None) -> ReplayResult:
    """Re-run the pipeline over ``path``'s frames (config: recorded, ``override`` laid over it)."""
    from logs.mot import format_track_line
    from logs.recorder import pipeline_image
    from tracking.pipeline import Pipeline, PipelineConfig
    from logs.review import published_tracks as recorded_published
    from tracking.tracker import published
    from tracking.types import Frame

    rec = open_recorded(path)
    recorded_cfg = rec.pipeline_config
    cfg_dict = merge(recorded_cfg, override or {})
    cfg = from_dict(PipelineConfig, cfg_dict)
    out = ReplayResult(config_changes=config_changes(recorded_cfg, to_dict(cfg)), exact_record=rec.exact)
    ids = itertools.count(1)
    pipeline = Pipeline(cfg, ids=ids)
    for r in rec.recorded():
        out.frames += 1
        rec_tracks = (r.tracks or {}).get("tracks", [])
        rec_pub = recorded_published(r.tracks or {})
        out.recorded_ids.update(t["id"] for t in rec_pub)
        out.recorded_rows += len(rec_pub)
        out.recorded_tracks_rows += [format_track_line(r.index + 1, t["id"], t["xywh_px"], t["confidence"]) for t in rec_pub]
        if r.truth is not None:
            from logs.review import truth_lines

            out.gt_lines += truth_lines(r.truth)
        if (r.tracks or {}).get("vision_error"):
            pipeline = Pipeline(cfg, ids=ids)  # as the app did after the failure
            continue
        if r.jpeg is None:
            out.frames_without_image += 1
            continue
        res = pipeline.step(Frame(r.index, r.t_ns, pipeline_image(r.jpeg)), r.prior)
        got = [{"id": t.id, "state": t.state.value, "xywh_px": list(t.xywh_px)} for t in res.tracks]
        shown = published(res.tracks)
        out.replay_ids.update(t.id for t in shown)
        out.replay_rows += len(shown)
        out.tracks_rows += [format_track_line(r.index + 1, t.id, t.xywh_px, t.confidence) for t in shown]
        if r.tracks is not None and sorted(map(_key, got)) != sorted(map(_key, rec_tracks)):
            out.frames_differing += 1
            if len(out.first_differences) < 5:
                a = {t["id"]: (t["state"], t["xywh_px"]) for t in rec_tracks}
                b = {t["id"]: (t["state"], t["xywh_px"]) for t in got}
                diff = [f"#{i}: recorded {a.get(i)} replay {b.get(i)}" for i in sorted(set(a) | set(b)) if a.get(i) != b.get(i)]
                out.first_differences.append(f"frame {r.index + 1}: " + "; ".join(diff[:3]))
        if on_frame is not None:
            on_frame(out.frames)
    out.truncated = rec.truncated
    return out
