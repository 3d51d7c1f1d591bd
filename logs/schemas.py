"""Topics of the flight record and the pure functions that turn values into their messages.

Foxglove's own schemas, in protobuf (``foxglove-schemas-protobuf``), where a viewer has a
panel for the data: ``/camera/image`` (CompressedImage, JPEG), ``/camera/annotations``
(ImageAnnotations with the image's timestamp), ``/vehicle/fix`` and ``/targets/fix``
(LocationFix). Our own topics are JSON described by JSON Schema (MCAP's ``jsonschema``
encoding, which Foxglove reads too): they are small next to the JPEG (a few hundred bytes a
frame), any MCAP tool prints them, a field added later is simply absent from older records,
and JSON writes Python floats with ``repr`` so boxes read back bit-identical (replay compares
them exactly). Raw MAVLink bytes are base64 inside JSON (``contentEncoding: base64``).

Every message of one frame carries the same ``log_time`` (the frame key); our per-frame topics
also carry ``frame_index`` and the source capture time ``t_ns``.
"""

from __future__ import annotations

import base64
import json
import math
from typing import Any, Iterable

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from google.protobuf.timestamp_pb2 import Timestamp

__all__ = [
    "IMAGE", "ANNOTATIONS", "VEHICLE_FIX", "TARGETS_FIX", "TRACKS", "DETECTIONS", "MOTION",
    "ATTITUDE", "POSITION", "MAVLINK_IN", "MAVLINK_OUT", "DIAGNOSTICS", "GROUND_TRUTH",
    "PROTOBUF_TOPICS", "JSON_SCHEMAS", "FRAME_TOPICS",
    "timestamp", "image_msg", "annotations_msg", "location_fix_msg", "json_bytes", "track_colour",
    "tracks_doc", "detections_doc", "motion_doc", "truth_doc", "mavlink_doc", "mavlink_bytes",
]

IMAGE, ANNOTATIONS = "/camera/image", "/camera/annotations"
VEHICLE_FIX, TARGETS_FIX = "/vehicle/fix", "/targets/fix"
TRACKS, DETECTIONS, MOTION = "/tracks", "/detections", "/motion"
ATTITUDE, POSITION = "/telemetry/attitude", "/telemetry/position"
MAVLINK_IN, MAVLINK_OUT = "/mavlink/in", "/mavlink/out"
DIAGNOSTICS, GROUND_TRUTH = "/diagnostics", "/sim/ground_truth"

PROTOBUF_TOPICS = {IMAGE: CompressedImage, ANNOTATIONS: ImageAnnotations, VEHICLE_FIX: LocationFix, TARGETS_FIX: LocationFix}
FRAME_TOPICS = (IMAGE, ANNOTATIONS, TRACKS, DETECTIONS, MOTION, TARGETS_FIX, GROUND_TRUTH)

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_BOX = {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4, "description": "x, y, w, h in image pixels"}
_FRAME = {"frame_index": _INT, "t_ns": {**_INT, "description": "capture time on the source's clock"}}
_FLOW = {"type": ["array", "null"], "items": _NUM, "minItems": 2, "maxItems": 2,
         "description": "the blob's own motion over the ground (mean residual flow), px/frame; null: carried, not measured"}
_SOA = {"type": "object", "properties": {"xywh_px": {"type": "array", "items": _BOX}, "score": {"type": "array", "items": _NUM},
                                         "n_points": {"type": "array", "items": _INT},
                                         "flow_px": {"type": "array", "items": _FLOW}}}


def _obj(title: str, props: dict, required: Iterable[str] = ()) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": props, "required": list(required)}


_MAV = _obj("uav_companion.MavlinkFrame", {
    "link": {**_INT, "description": "endpoint index in the order given"}, "t_s": {**_NUM, "description": "our monotonic clock"},
    "msg_id": _INT, "name": {"type": "string"}, "sysid": _INT, "compid": _INT,
    "data": {"type": "string", "contentEncoding": "base64", "description": "the frame exactly as on the wire"}},
    ("link", "t_s", "data"))

JSON_SCHEMAS: dict[str, dict] = {
    TRACKS: _obj("uav_companion.Tracks", {
        **_FRAME, "size_px": {"type": "array", "items": _INT},
        "latency_ms": {**_NUM, "description": "capture to tracks (offline: pipeline time)"},
        "timings_ms": {"type": "object", "additionalProperties": _NUM},
        "target_id": {"type": ["integer", "null"]}, "target_state": {"type": "string"},
        "vision_error": {"type": ["string", "null"], "description": "set when the frame failed; the pipeline was rebuilt"},
        "tracks": {"type": "array", "items": {"type": "object", "properties": {
            "id": _INT, "state": {"type": "string"}, "xywh_px": _BOX, "velocity_px_s": {"type": "array", "items": _NUM},
            "confidence": _NUM, "age_frames": _INT, "hits": _INT, "misses": _INT, "coast_s": _NUM,
            "action": {"type": "string"}, "searched": {"type": "boolean"},
            "probation": {"type": "boolean", "description": "a scan's restoration no detection has measured yet: not published"},
            "unseen": {"type": "boolean", "description": "searched by its appearance model and not found this frame: a coasting one is not published"}}}}},
        ("frame_index", "t_ns", "tracks")),
    DETECTIONS: _obj("uav_companion.Detections", {**_FRAME, "blobs": _SOA, "detections": _SOA}, ("frame_index", "t_ns")),
    MOTION: _obj("uav_companion.Motion", {
        **_FRAME, "ok": {"type": "boolean"}, "status": {"type": "string"}, "prior_used": {"type": "string"},
        "n_features": _INT, "n_inliers": _INT, "sigma_px": _NUM,
        "H": {"type": ["array", "null"], "items": _NUM, "description": "previous -> this image, row major"},
        "prior": {"type": ["object", "null"], "description": "the telemetry homography prior the pipeline was given",
                  "properties": {"H": {"type": "array", "items": _NUM}, "confident": {"type": "boolean"},
                                 "ground_from_image": {"type": ["array", "null"], "items": _NUM,
                                                       "description": "this image -> ground (north, east m), row major"}}},
        "prior_why": {"type": "string"}},
        ("frame_index", "t_ns")),
    ATTITUDE: _obj("uav_companion.Attitude", {"rx_s": _NUM, "boot_ms": _INT, "t_local_s": {"type": ["number", "null"]},
                                              "roll_rad": _NUM, "pitch_rad": _NUM, "yaw_rad": _NUM}),
    POSITION: _obj("uav_companion.Position", {"rx_s": _NUM, "boot_ms": _INT, "t_local_s": {"type": ["number", "null"]},
                                              "lat_deg": _NUM, "lon_deg": _NUM, "alt_amsl_m": _NUM, "relative_alt_m": _NUM}),
    MAVLINK_IN: _MAV,
    MAVLINK_OUT: _MAV,
    DIAGNOSTICS: _obj("uav_companion.Diagnostics", {
        "frames_in": _INT, "frames_processed": _INT, "frames_dropped": _INT, "vision_errors": _INT,
        "link_state": {"type": "string"}, "timings_ms": {"type": "object"},
        "recorder": {"type": "object", "description": "queue depth, drops by topic, bytes written"}}),
    GROUND_TRUTH: _obj("uav_companion.GroundTruth", {
        **_FRAME, "ids": {"type": "array", "items": _INT}, "xywh_px": {"type": "array", "items": _BOX},
        "visibility": {"type": "array", "items": _NUM}, "in_view": {"type": "array", "items": {"type": "boolean"}},
        "moving": {"type": "array", "items": {"type": "boolean"}}},
        ("frame_index", "ids", "xywh_px", "visibility", "in_view")),
}


# --------------------------------------------------------------------------- foxglove messages


def timestamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def image_msg(jpeg: bytes, t_ns: int) -> CompressedImage:
    return CompressedImage(timestamp=timestamp(t_ns), frame_id="camera", data=jpeg, format="jpeg")


def track_colour(track_id: int) -> tuple[float, float, float]:
    """A stable, well spread colour per ID (golden-angle hue), RGB in [0, 1]."""
    h = (track_id * 0.618033988749895) % 1.0
    i, f = int(h * 6), h * 6 - int(h * 6)
    q, t = 1 - f, f
    return [(1, t, 0), (q, 1, 0), (0, 1, t), (0, q, 1), (t, 0, 1), (1, 0, q)][i % 6]


def _box(xywh: Iterable[float], rgba: tuple[float, float, float, float], thickness: float) -> PointsAnnotation:
    x, y, w, h = (float(v) for v in xywh)
    return PointsAnnotation(
        type=PointsAnnotation.LINE_LOOP, thickness=thickness,
        points=[Point2(x=x, y=y), Point2(x=x + w, y=y), Point2(x=x + w, y=y + h), Point2(x=x, y=y + h)],
        outline_color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]))


def annotations_msg(t_ns: int, tracks: Iterable[tuple[int, Iterable[float], bool]], detections_xywh: np.ndarray,
                    target_id: int | None = None) -> ImageAnnotations:
    """Published tracks as coloured boxes with ``#id`` (coasting thinner), detections in grey;
    the designated target drawn thicker."""
    msg = ImageAnnotations(timestamp=timestamp(t_ns))
    for xywh in np.asarray(detections_xywh, float).reshape(-1, 4):
        msg.points.append(_box(xywh, (0.7, 0.7, 0.7, 0.6), 1.0))
    for tid, xywh, coasting in tracks:
        r, g, b = track_colour(tid)
        thick = 4.0 if tid == target_id else (1.5 if coasting else 2.5)
        msg.points.append(_box(xywh, (r, g, b, 1.0), thick))
        x, y = float(list(xywh)[0]), float(list(xywh)[1])
        msg.texts.append(TextAnnotation(timestamp=timestamp(t_ns), position=Point2(x=x, y=max(y - 2.0, 0.0)), text=f"#{tid}",
                                        font_size=12.0, text_color=Color(r=r, g=g, b=b, a=1.0), background_color=Color(a=0.5)))
    return msg


def location_fix_msg(t_ns: int, frame_id: str, lat_deg: float, lon_deg: float, alt_m: float, h_acc_m: float | None = None) -> LocationFix:
    msg = LocationFix(timestamp=timestamp(t_ns), frame_id=frame_id, latitude=lat_deg, longitude=lon_deg, altitude=alt_m)
    if h_acc_m is not None and math.isfinite(h_acc_m):
        v = float(h_acc_m) ** 2
        msg.position_covariance.extend([v, 0, 0, 0, v, 0, 0, 0, v])
        msg.position_covariance_type = LocationFix.DIAGONAL_KNOWN
    return msg


# --------------------------------------------------------------------------- our JSON documents


def _clean(v: Any) -> Any:
    """NaN/inf are not JSON: None. numpy values become Python ones."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def json_bytes(doc: Any) -> bytes:
    return json.dumps(_clean(doc), separators=(",", ":"), allow_nan=False).encode()


def tracks_doc(frame_index: int, t_ns: int, tracks: Iterable, **extra: Any) -> dict:
    """All live tracks of the frame (tentative ones too: replay compares the whole state)."""
    return {"frame_index": frame_index, "t_ns": t_ns, **extra, "tracks": [
        {"id": t.id, "state": t.state.value, "xywh_px": list(t.xywh_px), "velocity_px_s": list(t.velocity_px_s),
         "confidence": t.confidence, "age_frames": t.age_frames, "hits": t.hits, "misses": t.misses, "coast_s": t.coast_s,
         "action": getattr(t.action, "value", str(t.action)), "searched": t.searched,
         "probation": bool(getattr(t, "probation", False)), "unseen": bool(getattr(t, "unseen", False))} for t in tracks]}


def _soa(d) -> dict:
    doc = {"xywh_px": np.asarray(d.xywh_px, float).tolist(), "score": np.asarray(d.score, float).tolist(),
           "n_points": np.asarray(d.n_points).astype(int).tolist()}
    if d.flow_px is not None:  # JSON has no NaN: a carried box's unknown flow is null
        doc["flow_px"] = [f if np.isfinite(f).all() else None for f in np.asarray(d.flow_px, float).tolist()]
    return doc


def detections_doc(frame_index: int, t_ns: int, blobs, detections) -> dict:
    return {"frame_index": frame_index, "t_ns": t_ns, "blobs": _soa(blobs), "detections": _soa(detections)}


def _prior_doc(prior) -> dict:
    g = prior.ground_from_image
    return {"H": np.asarray(prior.H, float).ravel().tolist(), "confident": bool(prior.confident),
            "ground_from_image": None if g is None else np.asarray(g, float).ravel().tolist()}


def motion_doc(frame_index: int, t_ns: int, motion, prior, prior_why: str = "") -> dict:
    doc: dict[str, Any] = {"frame_index": frame_index, "t_ns": t_ns, "prior_why": prior_why,
                           "prior": None if prior is None else _prior_doc(prior)}
    if motion is not None:
        doc.update(ok=bool(motion.ok), status=str(getattr(motion.status, "value", motion.status)),
                   prior_used=str(getattr(motion.prior_used, "value", motion.prior_used)), n_features=int(motion.n_features),
                   n_inliers=int(motion.n_inliers), sigma_px=float(motion.sigma_px),
                   H=None if motion.H is None else np.asarray(motion.H, float).ravel().tolist())
    return doc


def truth_doc(frame_index: int, t_ns: int, truth) -> dict:
    return {"frame_index": frame_index, "t_ns": t_ns, "ids": np.asarray(truth.ids).astype(int).tolist(),
            "xywh_px": np.asarray(truth.xywh_px, float).tolist(), "visibility": np.asarray(truth.visibility, float).tolist(),
            "in_view": np.asarray(truth.in_view).astype(bool).tolist(), "moving": np.asarray(truth.moving).astype(bool).tolist()}


def mavlink_doc(link: int, t_s: float, data: bytes, msg_id: int | None = None, name: str | None = None,
                sysid: int | None = None, compid: int | None = None) -> dict:
    """One raw frame as on the wire, with what pymavlink said it was (when it parsed it)."""
    doc: dict[str, Any] = {"link": link, "t_s": t_s, "data": base64.b64encode(data).decode()}
    for k, v in (("msg_id", msg_id), ("name", name), ("sysid", sysid), ("compid", compid)):
        if v is not None:
            doc[k] = v
    return doc


def mavlink_bytes(doc: dict) -> bytes:
    return base64.b64decode(doc["data"])
