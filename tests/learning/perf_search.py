"""Cost of the P-N stage per target and frame, on one thread (not a test; run by hand).

    python -m tests.learning.perf_search [--vivid DIR] [--frames N]

1. Synthetic 640x480 scene with 10 cars (30x18 px, same layout, own shades and texture) driving
   over textured ground: per target and frame, the local search (``detect``), one learning step (``learn`` with the other 9
   cars as negatives) and ``locate`` (search + median-flow fallback); plus one full-frame
   chunk for a lost target and the full-frame preparation.
2. If the VIVID egtest01 video is found (``--vivid`` or ``../shared/data/vivid/egtest01``):
   search every frame from the previous ground-truth box, learn every second frame; reports
   how often the car was found and the per-call times on real imagery.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from tests.learning.scenes import box, car, ground, paste  # noqa: E402
from tracking.geometry import iou_matrix  # noqa: E402
from tracking.learning.cascade import TargetModel  # noqa: E402
from tracking.learning.patches import prepare  # noqa: E402
from tracking.learning.search import locate  # noqa: E402


def _ms(ts: list[float]) -> str:
    if not ts:
        return "n/a"
    a = np.asarray(ts) * 1e3
    return f"median {np.median(a):.2f} ms, p95 {np.percentile(a, 95):.2f} ms"


def synthetic(n_frames: int = 60, n_targets: int = 10) -> None:
    rng = np.random.default_rng(0)
    bg = ground(rng, (480, 640))
    cars = [car(rng, body=rng.uniform(40, 90), glass=rng.uniform(150, 230), noise=15) for _ in range(n_targets)]
    start = np.array([[60 + 55 * i, 60 + 35 * i] for i in range(n_targets)], float)
    vel = rng.uniform(-2.0, 2.0, (n_targets, 2))

    def frame_at(t: int) -> tuple[np.ndarray, np.ndarray]:
        xy = np.clip(start + vel * t, 5, [640 - 40, 480 - 25]).round().astype(int)
        return paste(bg, *[(c, (int(x), int(y))) for c, (x, y) in zip(cars, xy)]), xy

    f0, xy0 = frame_at(0)
    t0 = time.perf_counter()
    models = [TargetModel.init(f0, box(c, tuple(p)), np.random.default_rng(i)) for i, (c, p) in enumerate(zip(cars, xy0))]
    t_init = (time.perf_counter() - t0) / n_targets
    det, lrn, loc, found = [], [], [], 0
    prev = f0
    for t in range(1, n_frames):
        f, xy = frame_at(t)
        boxes = np.array([box(c, tuple(p)) for c, p in zip(cars, xy)])
        for i, m in enumerate(models):
            pred = boxes[i] + [rng.normal(0, 2), rng.normal(0, 2), 0, 0]  # a Kalman prediction
            a = time.perf_counter()
            r = m.detect(f, pred)
            b = time.perf_counter()
            m.learn(f, boxes[i], np.delete(boxes, i, axis=0))
            c = time.perf_counter()
            m.last_xywh_px = boxes[i] - [vel[i, 0], vel[i, 1], 0, 0]
            locate(m, f, prev, pred)
            d = time.perf_counter()
            det.append(b - a), lrn.append(c - b), loc.append(d - c)
            found += r.box_xywh_px is not None and iou_matrix(r.box_xywh_px[None], boxes[i][None])[0, 0] > 0.5
        prev = f
    full, prep = [], []
    for _ in range(20):
        a = time.perf_counter()
        pf = prepare(f, models[0].config.patch.fern_blur_sigma_px)
        b = time.perf_counter()
        models[0].detect(pf, None)
        c = time.perf_counter()
        prep.append(b - a), full.append(c - b)
    n = (n_frames - 1) * n_targets
    print(f"synthetic 640x480, {n_targets} targets, {n_frames} frames:")
    print(f"  init (birth)      {t_init * 1e3:.2f} ms per target")
    print(f"  detect (local)    {_ms(det)}  found {found}/{n}")
    print(f"  learn             {_ms(lrn)}")
    print(f"  locate            {_ms(loc)}")
    print(f"  full-frame chunk  {_ms(full)} ({models[0].config.scanner.max_full_windows} windows)")
    print(f"  prepare full frame {_ms(prep)}")


def vivid(folder: Path, n_frames: int) -> None:
    video, gt_file = folder / "egTest01.mp4", folder / "groundtruth_640x480.txt"
    if not video.exists() or not gt_file.exists():
        print(f"VIVID egtest01 not found in {folder}: skipped")
        return
    gt = np.loadtxt(gt_file, delimiter=",")
    cap = cv2.VideoCapture(str(video))
    ok, f = cap.read()
    grey = cv2.cvtColor(cv2.resize(f, (640, 480)), cv2.COLOR_BGR2GRAY)
    model = TargetModel.init(grey, gt[0], np.random.default_rng(0))
    det, lrn, found, good, i = [], [], 0, 0, 0
    while i + 1 < min(n_frames, len(gt)):
        ok, f = cap.read()
        if not ok:
            break
        i += 1
        grey = cv2.cvtColor(cv2.resize(f, (640, 480)), cv2.COLOR_BGR2GRAY)
        a = time.perf_counter()
        r = model.detect(grey, gt[i - 1])
        det.append(time.perf_counter() - a)
        if r.box_xywh_px is not None:
            found += 1
            good += iou_matrix(r.box_xywh_px[None], gt[i][None])[0, 0] > 0.5
        if i % 2 == 0:
            a = time.perf_counter()
            model.learn(grey, gt[i])
            lrn.append(time.perf_counter() - a)
    print(f"VIVID egtest01 @640x480, {i} frames: found {found} ({good} with IoU > 0.5)")
    print(f"  detect {_ms(det)}; learn {_ms(lrn)}; NN sets {model.nn.positives_.n}+/{model.nn.negatives_.n}-")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vivid", type=Path, default=Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
                    / "vivid" / "egtest01", help="folder with egTest01.mp4 and groundtruth_640x480.txt")
    ap.add_argument("--frames", type=int, default=1821, help="VIVID frames to run")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    synthetic()
    vivid(args.vivid, args.frames)


if __name__ == "__main__":
    main()
