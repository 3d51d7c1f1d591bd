"""Runs OpenCV's trackers on one sequence; executed inside the peer venv (opencv-contrib).

Standalone on purpose: it imports only cv2 and numpy, so the package itself keeps
opencv-python-headless while the peers get the contrib build. Reads a JSON job on stdin,
writes a JSON result on stdout:

job = {"frames": {"kind": "video", "path": P, "resize": [w, h] | null}
                 | {"kind": "images", "paths": [...], "resize": ...}
                 | {"kind": "npy", "path": P},  (each may add "max_frames": n)
       "init_xywh": [x, y, w, h], "init_frame": 0, "trackers": ["KCF", ...]}
result = {name: {"boxes": [[x, y, w, h] | null per frame], "fps": f, "error": str | null}}

Frames before ``init_frame`` get null. A tracker that reports failure gets null for that
frame (counted as lost by the paper's metrics). fps counts only the trackers' own calls, in
the thread's CPU time (as our pipeline's timings), so other load on the machine stays out.
"""

from __future__ import annotations

import json
import sys
import time

import cv2
import numpy as np


def _frames(spec: dict):
    limit = spec.get("max_frames")
    for k, img in enumerate(_all_frames(spec)):
        if limit is not None and k >= limit:
            break
        yield img


def _all_frames(spec: dict):
    size = tuple(spec["resize"]) if spec.get("resize") else None

    def fit(img):
        if size is None or (img.shape[1], img.shape[0]) == size:
            return img
        return cv2.resize(img, size, interpolation=cv2.INTER_AREA if img.shape[1] > size[0] else cv2.INTER_LINEAR)

    if spec["kind"] == "video":
        cap = cv2.VideoCapture(spec["path"])
        while True:
            ok, img = cap.read()
            if not ok:
                break
            yield fit(img)
        cap.release()
    elif spec["kind"] == "images":
        for p in spec["paths"]:
            img = cv2.imread(p, cv2.IMREAD_COLOR)
            if img is None:
                break
            yield fit(img)
    elif spec["kind"] == "npy":
        for img in np.load(spec["path"], mmap_mode="r"):
            yield np.ascontiguousarray(img)
    else:
        raise ValueError(f"unknown frames kind {spec['kind']!r}")


class MeanShiftHue:
    """Classic mean-shift on a hue histogram back-projection (Comaniciu et al.)."""

    def init(self, img, box) -> None:
        x, y, w, h = (int(round(v)) for v in box)
        hsv = cv2.cvtColor(img[y:y + h, x:x + w], cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, (0, 40, 30), (180, 255, 255))
        self.hist = cv2.calcHist([hsv], [0], mask, [16], [0, 180])
        cv2.normalize(self.hist, self.hist, 0, 255, cv2.NORM_MINMAX)
        self.win = (x, y, max(w, 1), max(h, 1))

    def update(self, img):
        hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
        back = cv2.calcBackProject([hsv], [0], self.hist, [0, 180], 1)
        _, self.win = cv2.meanShift(back, self.win, (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 10, 1))
        return True, self.win


def _make(name: str):
    legacy = getattr(cv2, "legacy", None)
    makers = {
        "TLD": lambda: legacy.TrackerTLD_create(),
        "MIL": lambda: cv2.TrackerMIL_create(),
        "Boosting": lambda: legacy.TrackerBoosting_create(),
        "MedianFlow": lambda: legacy.TrackerMedianFlow_create(),
        "KCF": lambda: cv2.TrackerKCF_create(),
        "CSRT": lambda: cv2.TrackerCSRT_create(),
        "MOSSE": lambda: legacy.TrackerMOSSE_create(),
        "MeanShift": MeanShiftHue,
    }
    return makers[name]()


def run(job: dict) -> dict:
    cv2.setNumThreads(1)
    init_frame = int(job.get("init_frame", 0))
    box0 = tuple(float(v) for v in job["init_xywh"])
    out: dict[str, dict] = {}
    trackers: dict[str, object] = {}
    for name in job["trackers"]:
        out[name] = {"boxes": [], "seconds": 0.0, "frames": 0, "error": None}
    for k, img in enumerate(_frames(job["frames"])):
        for name, res in out.items():
            if k < init_frame or res["error"] is not None:
                res["boxes"].append(None)
                continue
            t0 = time.thread_time()
            try:
                if k == init_frame:
                    trk = _make(name)
                    init_box = tuple(int(round(v)) for v in box0) if name != "MeanShift" else box0
                    trk.init(img, init_box)
                    trackers[name] = trk
                    box, ok = box0, True
                else:
                    ok, box = trackers[name].update(img)
            except Exception as e:  # a peer's failure is a result, not a crash of the bench
                res["error"] = f"{type(e).__name__}: {e}"
                res["boxes"].append(None)
                continue
            res["seconds"] += time.thread_time() - t0
            res["frames"] += 1
            res["boxes"].append([float(v) for v in box] if ok else None)
    for res in out.values():
        res["fps"] = res["frames"] / res["seconds"] if res["seconds"] > 0 else None
        del res["seconds"], res["frames"]
    return out


if __name__ == "__main__":
    json.dump(run(json.load(sys.stdin)), sys.stdout)
