"""Post-flight review of a record: summary, MOTChallenge tracks, plots, annotated video, metrics.

Everything is computed from the record alone (a cut one too: the summary says it was
truncated and covers what is there). "Published" tracks are the ones the companion showed
(:func:`tracking.tracker.published`); a target's *re-captures* count the times it was shown
again under its ID after frames without it. With ``/sim/ground_truth`` in the record, the
tracks are scored by :func:`bench.score.score_files` on the same MOTChallenge files it reads,
so review and ``python -m bench.score`` agree by construction of the inputs, not by copy.
"""

from __future__ import annotations

import tempfile
from collections import Counter
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from logs import schemas as S
from logs.mot import format_track_line
from logs.reader import Flight, read_flight

__all__ = ["published_tracks", "published_rows", "gt_lines", "summarize", "format_summary", "write_tracks", "write_plot", "write_video", "SUMMARY_TOPICS"]

SUMMARY_TOPICS = (S.TRACKS, S.MOTION, S.ATTITUDE, S.POSITION, S.MAVLINK_IN, S.MAVLINK_OUT, S.DIAGNOSTICS, S.GROUND_TRUTH,
                  S.VEHICLE_FIX, S.TARGETS_FIX)


def published_tracks(doc: dict) -> list[dict]:
    """A recorded /tracks message's published tracks, by ``tracking.tracker.published``'s rule
    (records made before ``probation`` or ``unseen`` was recorded have none on probation or
    unseen)."""
    from tracking.tracker import TrackState, shown

    return [t for t in doc.get("tracks", [])
            if shown(TrackState(t["state"]), t["misses"], t.get("probation", False), t.get("unseen", False))]


def published_rows(flight: Flight) -> list[str]:
    """The published tracks as MOTChallenge lines (frame 1-based = recorded frame index + 1)."""
    out = []
    for _, doc in flight.topic(S.TRACKS):
        for t in published_tracks(doc):
            out.append(format_track_line(doc["frame_index"] + 1, t["id"], t["xywh_px"], t["confidence"]))
    return out


def truth_lines(doc: dict) -> list[str]:
    """One ``/sim/ground_truth`` message as the simulator's own MOTChallenge GT lines."""
    from sitl.export import gt_rows

    truth = SimpleNamespace(ids=doc["ids"], xywh_px=doc["xywh_px"], visibility=doc["visibility"], in_view=doc["in_view"])
    return gt_rows(doc["frame_index"] + 1, truth)


def gt_lines(flight: Flight) -> list[str]:
    """``/sim/ground_truth`` as the simulator's own MOTChallenge GT lines (``sitl.export.gt_rows``)."""
    return [line for _, g in flight.topic(S.GROUND_TRUTH) for line in truth_lines(g)]


def score_lines(gt: list[str], tracks: list[str]) -> dict | None:
    """``bench.score.score_files`` on these MOTChallenge lines (written to temporary files);
    None when there is nothing to score (no vehicle in view and no track, e.g. a short record)."""
    from bench.score import score_files

    if not gt and not tracks:
        return None

    with tempfile.TemporaryDirectory() as d:
        g, t = Path(d) / "gt.csv", Path(d) / "tracks.csv"
        g.write_text("".join(x + "\n" for x in gt))
        t.write_text("".join(x + "\n" for x in tracks))
        return score_files(g, t, "mot")


def _gaps(times_s: np.ndarray, floor_s: float = 0.5) -> list[dict]:
    """Intervals longer than ``max(floor_s, 5 x the median interval)``."""
    if len(times_s) < 3:
        return []
    d = np.diff(times_s)
    limit = max(floor_s, 5 * float(np.median(d)))
    return [{"after_s": round(float(times_s[i]), 3), "gap_s": round(float(d[i]), 3)} for i in np.flatnonzero(d > limit)]


def _targets(flight: Flight, t0_ns: int) -> list[dict]:
    seen: dict[int, dict] = {}
    prev: set[int] = set()
    for t_ns, doc in flight.topic(S.TRACKS):
        now = {t["id"] for t in published_tracks(doc)}
        for tid in now:
            e = seen.setdefault(tid, {"id": tid, "first_frame": doc["frame_index"] + 1, "first_s": (t_ns - t0_ns) / 1e9, "frames": 0, "recaptures": 0})
            e["frames"] += 1
            if tid not in prev and e["frames"] > 1:
                e["recaptures"] += 1
            e["last_frame"], e["last_s"] = doc["frame_index"] + 1, (t_ns - t0_ns) / 1e9
        prev = now
    for e in seen.values():
        e["lifetime_s"] = round(e["last_s"] - e["first_s"], 3)
        e["first_s"], e["last_s"] = round(e["first_s"], 3), round(e["last_s"], 3)
    return sorted(seen.values(), key=lambda e: e["id"])


def _mavlink_names(flight: Flight, topic: str) -> Counter:
    c: Counter[str] = Counter()
    parser = None
    for _, m in flight.topic(topic):
        name = m.get("name")
        if name is None:  # forwarded frames carry no parsed name: let pymavlink say what they are
            if parser is None:
                from companion.mavlink.dialect import new_mavlink

                parser = new_mavlink(0, 0)
            try:
                msgs = parser.parse_buffer(S.mavlink_bytes(m)) or []
                name = msgs[0].get_type() if msgs else "UNPARSED"
            except Exception:
                name = "UNPARSED"
        c[name] += 1
    return c


def metrics(flight: Flight) -> dict | None:
    """bench.score's MOT metrics of the published tracks against ``/sim/ground_truth``."""
    if not flight.topic(S.GROUND_TRUTH):
        return None
    return score_lines(gt_lines(flight), published_rows(flight))


def summarize(flight: Flight) -> dict[str, Any]:
    """The review summary as plain values (``--json`` prints it)."""
    tracks = flight.topic(S.TRACKS)
    all_t = [t for msgs in flight.messages.values() for t, _ in msgs[:1]] + [msgs[-1][0] for msgs in flight.messages.values() if msgs]
    t0 = min(all_t) if all_t else 0
    t1 = max(all_t) if all_t else 0
    n = len(tracks)
    frame_span = (tracks[-1][0] - tracks[0][0]) / 1e9 if n > 1 else 0.0
    diag = flight.topic(S.DIAGNOSTICS)
    last = diag[-1][1] if diag else {}
    rec = last.get("recorder", {})
    lat = np.array([d["latency_ms"] for _, d in tracks if d.get("latency_ms") is not None], float)
    tel = {}
    for topic in (S.ATTITUDE, S.POSITION):
        msgs = flight.topic(topic)
        times = np.array([t for t, _ in msgs], float) / 1e9
        tel[topic] = {"messages": len(msgs), "rate_hz": round((len(msgs) - 1) / (times[-1] - times[0]), 2) if len(msgs) > 1 else 0.0,
                      "gaps": [{**g, "after_s": round(g["after_s"] - t0 / 1e9, 3)} for g in _gaps(times)]}
    frame_gaps = _gaps(np.array([t for t, _ in tracks], float) / 1e9, floor_s=0.5)
    src = flight.meta("source", "uri")
    out: dict[str, Any] = {
        "file": str(flight.path), "truncated": flight.truncated, "source": src,
        "duration_s": round((t1 - t0) / 1e9, 3), "frames": n, "fps": round((n - 1) / frame_span, 2) if frame_span > 0 else 0.0,
        "frames_dropped_by_source": last.get("frames_dropped", 0), "vision_errors": sum(1 for _, d in tracks if d.get("vision_error")),
        "recorder_dropped": rec.get("dropped", {}), "images": flight.counts.get(S.IMAGE, 0),
        "frame_gaps": [{**g, "after_s": round(g["after_s"] - t0 / 1e9, 3)} for g in frame_gaps],
        "latency_ms": None if lat.size == 0 else {"median": round(float(np.median(lat)), 2), "p95": round(float(np.percentile(lat, 95)), 2),
                                                  "max": round(float(lat.max()), 2)},
        "targets": _targets(flight, t0),
        "mavlink": {"in": dict(_mavlink_names(flight, S.MAVLINK_IN).most_common()), "out": dict(_mavlink_names(flight, S.MAVLINK_OUT).most_common())},
        "telemetry": tel,
        "metrics": metrics(flight),
    }
    return out


def format_summary(s: dict[str, Any]) -> str:
    lines = [f"{s['file']}: {'TRUNCATED (' + s['truncated'] + '); showing what was recorded' if s['truncated'] else 'complete'}",
             f"  source {s['source']}; {s['duration_s']:.1f} s, {s['frames']} frames at {s['fps']:.1f} fps, {s['images']} images; "
             f"dropped: {s['frames_dropped_by_source']} by the source, recorder {sum(s['recorder_dropped'].values()) if s['recorder_dropped'] else 0}; "
             f"vision errors {s['vision_errors']}"]
    if s["frame_gaps"]:
        lines.append("  frame gaps: " + ", ".join(f"{g['gap_s']:.2f} s at {g['after_s']:.1f} s" for g in s["frame_gaps"][:10]))
    if s["latency_ms"]:
        lines.append(f"  latency: median {s['latency_ms']['median']:.1f} ms, 95% {s['latency_ms']['p95']:.1f} ms, max {s['latency_ms']['max']:.1f} ms")
    tg = s["targets"]
    lines.append(f"  targets: {len(tg)}")
    for e in tg[:30]:
        lines.append(f"    #{e['id']:<4d} frames {e['first_frame']}-{e['last_frame']} ({e['frames']} shown), {e['lifetime_s']:.1f} s, "
                     f"re-captures {e['recaptures']}")
    if len(tg) > 30:
        lines.append(f"    ... {len(tg) - 30} more (--json lists all)")
    for d in ("in", "out"):
        m = s["mavlink"][d]
        lines.append(f"  MAVLink {d}: {sum(m.values())} messages" + (": " + ", ".join(f"{k} {v}" for k, v in list(m.items())[:12]) if m else ""))
    for topic, t in s["telemetry"].items():
        gaps = ", ".join(f"{g['gap_s']:.2f} s at {g['after_s']:.1f} s" for g in t["gaps"][:5]) or "none"
        lines.append(f"  {topic}: {t['messages']} samples ({t['rate_hz']} Hz), gaps: {gaps}")
    if s["metrics"]:
        m = s["metrics"]
        lines.append("  vs /sim/ground_truth (bench.score): " + ", ".join(
            f"{k} {v:.4f}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items() if k != "format"))
    return "\n".join(lines)


def write_tracks(flight: Flight, path: Path) -> int:
    rows = published_rows(flight)
    Path(path).write_text("".join(r + "\n" for r in rows), encoding="utf-8")
    return len(rows)


def write_plot(flight: Flight, path: Path) -> None:
    """Target tracks over time, the latency histogram, and the vehicle's ground track with the
    targets' reported positions (local metres from the first fix)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tracking.geometry import ned_from_geodetic

    tracks = flight.topic(S.TRACKS)
    t0 = tracks[0][0] if tracks else 0
    fig, ax = plt.subplots(1, 3, figsize=(16, 5))
    by_id: dict[int, list[tuple[float, float]]] = {}
    for t, doc in tracks:
        for tr in published_tracks(doc):
            x, y, w, h = tr["xywh_px"]
            by_id.setdefault(tr["id"], []).append(((t - t0) / 1e9, x + w / 2))
    for tid, pts in by_id.items():
        a = np.array(pts)
        ax[0].plot(a[:, 0], a[:, 1], ".", ms=2, color=S.track_colour(tid), label=f"#{tid}" if len(by_id) <= 12 else None)
    ax[0].set(title="published targets", xlabel="time (s)", ylabel="box centre x (px)")
    if 0 < len(by_id) <= 12:
        ax[0].legend(fontsize=7, markerscale=4)
    lat = [d["latency_ms"] for _, d in tracks if d.get("latency_ms") is not None]
    ax[1].hist(lat, bins=40, color="tab:blue")
    ax[1].set(title="latency (capture to tracks)", xlabel="ms", ylabel="frames")
    fixes = [(m.latitude, m.longitude) for _, m in flight.topic(S.VEHICLE_FIX)]
    tfix = [(m.latitude, m.longitude, m.frame_id) for _, m in flight.topic(S.TARGETS_FIX)]
    if fixes or tfix:
        lat0, lon0 = (fixes or tfix)[0][:2]
        if fixes:
            ne = np.array([ned_from_geodetic(a, b, lat0, lon0) for a, b in fixes], float).reshape(-1, 2)
            ax[2].plot(ne[:, 1], ne[:, 0], "-", color="k", lw=1, label="vehicle")
        if tfix:
            ne = np.array([ned_from_geodetic(a, b, lat0, lon0) for a, b, _ in tfix], float).reshape(-1, 2)
            ids = [int(f.split("/")[-1]) if f.split("/")[-1].isdigit() else 0 for *_, f in tfix]
            ax[2].scatter(ne[:, 1], ne[:, 0], s=4, c=[S.track_colour(i) for i in ids], label="targets")
        ax[2].legend(fontsize=8)
        ax[2].set_aspect("equal", adjustable="datalim")
    else:
        ax[2].text(0.5, 0.5, "no position in this record", ha="center", va="center", transform=ax[2].transAxes)
    ax[2].set(title="ground track", xlabel="east (m)", ylabel="north (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_video(path_in: Path, path_out: Path, fps: float | None = None) -> int:
    """The recorded images with published tracks (coloured, ``#id``) and detections (grey) drawn."""
    import cv2

    from logs.reader import FlightReader

    reader = FlightReader(path_in, topics=(S.IMAGE, S.TRACKS, S.DETECTIONS, S.MOTION))
    writer = None
    n = 0
    img = None
    src_fps = fps
    if src_fps is None:
        from logs.replay import open_recorded

        src_fps = open_recorded(Path(path_in)).fps
    try:
        for topic, _, m in reader:
            if topic == S.IMAGE:
                img = cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_COLOR)
            elif topic == S.DETECTIONS and img is not None:
                for x, y, w, h in m["detections"]["xywh_px"]:
                    cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), (180, 180, 180), 1)
            elif topic == S.TRACKS and img is not None:
                for t in published_tracks(m):
                    x, y, w, h = t["xywh_px"]
                    r, g, b = S.track_colour(t["id"])
                    c = (int(255 * b), int(255 * g), int(255 * r))
                    cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), c, 2 if t["state"] == "confirmed" else 1)
                    cv2.putText(img, f"#{t['id']}", (int(x), max(int(y) - 3, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, c, 1, cv2.LINE_AA)
                cv2.putText(img, f"frame {m['frame_index'] + 1}", (8, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
            elif topic == S.MOTION and img is not None:  # the last message of a frame
                if writer is None:
                    writer = cv2.VideoWriter(str(path_out), cv2.VideoWriter_fourcc(*"mp4v"), src_fps, (img.shape[1], img.shape[0]))
                    if not writer.isOpened():
                        raise OSError(f"cannot open a video writer for {path_out}")
                writer.write(img)
                n += 1
                img = None
    finally:
        if writer is not None:
            writer.release()
    return n


def review_flight(path: Path) -> tuple[Flight, dict]:
    """Read the topics the summary needs (not the images) and summarise."""
    flight = read_flight(path, SUMMARY_TOPICS)
    return flight, summarize(flight)
