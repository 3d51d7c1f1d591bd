"""P-N expert quality (paper Table 1): ``python -m bench.pn [--json] [--scenarios ...] [--frames N]``.

The full system runs on each sequence; every P-N lesson (one per track per "Object" frame)
reports the windows of its learning region, which of them the fern classifier called positive,
and the windows the P-expert labelled positive and the N-expert negative. Against the ground
truth of the target that track follows, a window is truly positive at IoU >= 0.6 with its box
and truly negative below 0.2 (between the two it is ambiguous and counts for neither):

* P+ = correct positive labels / positive labels given to windows the classifier rejected;
  R+ = the same correct labels / the classifier's false negatives (the errors P could fix);
* P- = correct negative labels / negative labels; R- = correct negative labels / the
  classifier's false positives.

The target a lesson belongs to is the vehicle whose box overlaps the lesson's detection most
(IoU >= 0.3). On the simulated scenarios a lesson of a track on no vehicle counts all its
positive labels as wrong and all its windows as truly negative; on the real sequences only the
annotated target is known, so only lessons on it count. Learning converges when both
eigenvalues of M = [[1 - R-, (1 - P+)/P+ R+], [(1 - P-)/P- R-, 1 - R+]] lie below 1 in
magnitude (paper eq. 2-3). With both recalls above 0 that happens exactly when P+ + P- > 1
(the determinant of I - M is R+ R- (1 - (1-P+)(1-P-)/(P+ P-))): the precisions decide whether
learning converges, the recalls only how fast. Tables go to docs/benchmarks.md (section ``bench.pn``) unless
``--frames`` shortens the runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from bench.datasets import DatasetError, data_root, read_uav123_groundtruth, read_vivid_groundtruth, require_sequence
from bench.report import BENCHMARKS_MD, provenance, sequence_arguments, write_section
from tracking.geometry import iou_matrix
from tracking.learning.cascade import LearnReport
from tracking.learning.experts import iou_with
from tracking.pipeline import Pipeline, StepResult

__all__ = ["PnCounts", "m_matrix", "convergence_eigenvalues", "main"]

POS_IOU, NEG_IOU, TARGET_IOU = 0.6, 0.2, 0.3
PUBLISHED = {  # paper Table 1
    "egtest01": {"name": "paper (Eglin1)", "p_plus": 0.99, "r_plus": 0.89, "p_minus": 0.78, "r_minus": 0.68, "eigenvalues": [0.33, 0.1]},
}


@dataclass(slots=True)
class PnCounts:
    """Running sums of one sequence's expert decisions (see the module docstring)."""

    p_labels: int = 0
    p_correct: int = 0
    false_negatives: int = 0
    n_labels: int = 0
    n_correct: int = 0
    false_positives: int = 0
    lessons: int = 0

    def add(self, lesson: LearnReport, target_xywh_px: np.ndarray | None) -> None:
        w = lesson.windows_xywh_px
        if len(w) == 0:
            return
        if target_xywh_px is None:
            truly_pos, truly_neg = np.zeros(len(w), bool), np.ones(len(w), bool)
        else:
            iou = iou_with(w, target_xywh_px)
            truly_pos, truly_neg = iou >= POS_IOU, iou < NEG_IOU
        clf = lesson.classified_positive
        p = np.zeros(len(w), bool)
        p[lesson.p_labelled] = True
        p &= ~clf  # P's labels are corrections of the classifier's negatives
        n = np.zeros(len(w), bool)
        n[lesson.n_labelled] = True
        self.lessons += 1
        self.p_labels += int(p.sum())
        self.p_correct += int((p & truly_pos).sum())
        self.false_negatives += int((truly_pos & ~clf).sum())
        self.n_labels += int(n.sum())
        self.n_correct += int((n & truly_neg).sum())
        self.false_positives += int((truly_neg & clf).sum())

    def quality(self) -> dict:
        def ratio(a: int, b: int) -> float | None:
            return a / b if b else None

        q = {"p_plus": ratio(self.p_correct, self.p_labels), "r_plus": ratio(self.p_correct, self.false_negatives),
             "p_minus": ratio(self.n_correct, self.n_labels), "r_minus": ratio(self.n_correct, self.false_positives)}
        q["eigenvalues"] = convergence_eigenvalues(**q)
        q.update(lessons=self.lessons, p_labels=self.p_labels, n_labels=self.n_labels,
                 false_negatives=self.false_negatives, false_positives=self.false_positives)
        return q


def m_matrix(p_plus: float, r_plus: float, p_minus: float, r_minus: float) -> np.ndarray:
    """Paper eq. 3: the error dynamics x(k+1) = M x(k) of (false positives, false negatives)."""
    return np.array([[1 - r_minus, (1 - p_plus) / p_plus * r_plus],
                     [(1 - p_minus) / p_minus * r_minus, 1 - r_plus]])


def convergence_eigenvalues(p_plus: float | None, r_plus: float | None, p_minus: float | None,
                            r_minus: float | None) -> list[float] | None:
    """|eigenvalues| of M, largest first; None when a quality is undefined or a precision is 0."""
    vals = (p_plus, r_plus, p_minus, r_minus)
    if any(v is None or not math.isfinite(v) for v in vals) or p_plus == 0 or p_minus == 0:
        return None
    ev = np.abs(np.linalg.eigvals(m_matrix(*vals)))
    return sorted((float(v) for v in ev), reverse=True)


def _target_of(lesson_det: np.ndarray, gt_boxes: np.ndarray) -> int | None:
    if len(gt_boxes) == 0:
        return None
    iou = iou_matrix(np.asarray(lesson_det, float)[None, :], gt_boxes)[0]
    j = int(np.argmax(iou))
    return j if iou[j] >= TARGET_IOU else None


def _accumulate(counts: PnCounts, res: StepResult, gt_boxes: np.ndarray, all_known: bool) -> None:
    measured = {t.id: t.measured_xywh_px for t in res.tracks}
    for tid, lesson in res.lessons.items():
        det = measured.get(tid)
        if det is None:
            continue
        j = _target_of(np.asarray(det), gt_boxes)
        if j is None and not all_known:
            continue  # a real sequence: the truth of unannotated vehicles is unknown
        counts.add(lesson, None if j is None else gt_boxes[j])


def _progress(label: str, k: int, n: int) -> None:
    if n and ((k + 1) % max(1, n // 10) == 0 or k + 1 == n):
        print(f"bench.pn {label}: {k + 1}/{n} frames", file=sys.stderr)


def run_sim(name: str, seed: int = 0, n_frames: int | None = None) -> PnCounts:
    from sitl.render import Simulator
    from sitl.scenarios import build
    from sitl.telemetry import telemetry_at_frames
    from tracking.prior import telemetry_prior
    from tracking.types import Frame

    sc = build(name, seed=seed, n_frames=n_frames)
    sim, tel = Simulator(sc), telemetry_at_frames(sc)
    r_bc = sc.flight.mount.r_body_from_cam()
    pipe, counts = Pipeline(), PnCounts()
    for k in range(sc.n_frames):
        f = sim.render(k)
        prior = telemetry_prior(sim.k, r_bc, tel[k - 1], tel[k]) if k else None
        res = pipe.step(Frame(k, f.t_ns, f.image_bgr), prior)
        t = f.truth
        keep = t.in_view & (t.visibility > 0)
        _accumulate(counts, res, np.asarray(t.xywh_px, float)[keep].reshape(-1, 4), all_known=True)
        _progress(name, k, sc.n_frames)
    return counts


def _frames(uri: str, resize, n_frames: int | None) -> Iterator:
    from companion.sources import open_source

    with open_source(uri, resize=resize) as src:
        for frame in src:
            if n_frames is not None and frame.index >= n_frames:
                return
            yield frame, src.info.n_frames


def run_real(name: str, uri: str, resize, gt: np.ndarray, n_frames: int | None = None) -> PnCounts:
    pipe, counts = Pipeline(), PnCounts()
    for frame, total in _frames(uri, resize, n_frames):
        res = pipe.step(frame)
        g = gt[frame.index] if frame.index < len(gt) else np.full(4, np.nan)
        boxes = g[None, :] if np.all(np.isfinite(g)) and g[2] > 0 and g[3] > 0 else np.zeros((0, 4))
        _accumulate(counts, res, boxes, all_known=False)
        _progress(name, frame.index, (total or 0) if n_frames is None else min(n_frames, total or n_frames))
    return counts


def _real_sequences(root: Path | None) -> list[tuple[str, str, object, np.ndarray]]:
    out = []
    try:
        seq = require_sequence("vivid/egtest01", root=root)
        out.append(("egtest01", f"file:{seq.video_path}", (640, 480), read_vivid_groundtruth(seq.groundtruth_path)))
    except DatasetError as e:
        print(f"bench.pn: skipping egtest01: {e}", file=sys.stderr)
    try:
        seq = require_sequence("uav123/truck4", root=root)
        out.append(("truck4", f"images:{seq.frames_dir}?fps=10", None, read_uav123_groundtruth(seq.groundtruth_path)))
    except DatasetError as e:
        print(f"bench.pn: skipping truck4: {e}", file=sys.stderr)
    return out


def _fmt(v, spec: str = ".2f") -> str:
    return "—" if v is None else format(v, spec)


def _row(name: str, q: dict) -> str:
    ev = q.get("eigenvalues")
    ev_s = "—" if ev is None else ", ".join(f"{v:.2f}" for v in ev)
    conv = "—" if ev is None else ("yes" if max(ev) < 1 else "no")
    extra = f"{q['lessons']} | {q['p_labels']} | {q['n_labels']}" if "lessons" in q else "— | — | —"
    return (f"| {name} | {_fmt(q['p_plus'])} | {_fmt(q['r_plus'])} | {_fmt(q['p_minus'])} | {_fmt(q['r_minus'])} | "
            f"{ev_s} | {conv} | {extra} |")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)  # what the docs' provenance line names
    p = argparse.ArgumentParser(prog="python -m bench.pn", description=__doc__.splitlines()[0])
    sequence_arguments(p)
    args = p.parse_args(argv)
    cv2.setNumThreads(1)
    t0 = time.monotonic()
    result: dict[str, dict] = {}
    lines = ["| sequence | P+ | R+ | P- | R- | eigenvalues of M | converges | lessons | P labels | N labels |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    if not args.no_real:
        for name, uri, resize, gt in _real_sequences(args.data or data_root()):
            result[name] = run_real(name, uri, resize, gt, args.frames).quality()
            lines.append(_row(f"{name} (ours)", result[name]))
            if name in PUBLISHED:
                lines.append(_row(PUBLISHED[name]["name"] + ", published", PUBLISHED[name]))
    for name in [s for s in args.scenarios.split(",") if s]:
        result[name] = run_sim(name, args.seed, args.frames).quality()
        lines.append(_row(name, result[name]))
    print(f"bench.pn: done in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        print("\n".join(lines))
    if args.frames is None:
        cmd = "python -m bench.pn" + (" " + " ".join(argv) if argv else "")
        md = ["## P-N expert quality (`python -m bench.pn`)", "", provenance(cmd), "",
              "Paper Table 1 measured on our full system. Windows of each lesson's learning region are truly positive at "
              "IoU >= 0.6 with the followed target's ground truth and truly negative below 0.2; P+/R+ are the P-expert's "
              "precision and recall on the classifier's (ferns') negatives, P-/R- the N-expert's on its positives. "
              "Real sequences count only lessons on the annotated target; simulated ones count every lesson (a track on "
              "no vehicle: all its positive labels wrong). Convergence needs both |eigenvalues| of M below 1, which "
              "(with R+, R- > 0) holds exactly when P+ + P- > 1: the experts' precisions decide it, their recalls "
              "only set the pace.", "", *lines]
        write_section(BENCHMARKS_MD, "bench.pn", "\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
