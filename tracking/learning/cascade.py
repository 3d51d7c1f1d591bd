"""The detection cascade and the per-target appearance model (paper §5.1).

Stages, cheapest first, each seeing only what the previous one passed:

1. variance: reject windows whose grey-level variance is below ``min_var_frac`` (paper: one
   half) of the birth patch's (two integral-image look-ups per window);
2. ferns: mean posterior > threshold (one vectorised gather over all surviving windows);
3. Parzen gate + nearest neighbour: near a Kalman prediction, windows outside a Gaussian
   window around it are dropped and the best ``max_candidates`` (posterior x gate) must reach
   ``gated_threshold`` in relative similarity; a lost target's full-frame scan has no gate and
   must reach ``threshold``. The answer is the best window by similarity x gate, averaged
   with its accepted neighbours (IoU >= ``merge_iou``).

:class:`TargetModel` holds one target's learners: grid, ferns, NN sets, the variance floor and
the last box (for the median-flow fallback). ``init`` learns the birth patch and its warps,
``detect`` runs the cascade, ``learn`` applies the P-N experts to one "Object" frame.
Frames are grey ``uint8`` images or :class:`PreparedFrame` s (share one full-frame
preparation between lost targets); a local search prepares only its own region.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from tracking.learning.config import LearningConfig
from tracking.learning.experts import (iou_with, n_from_iou, near_other_windows, nearest_others, other_target_negatives,
                                       p_expert, p_from_iou)
from tracking.learning.ferns import FernEnsemble
from tracking.learning.nn import NNClassifier, parzen_weight, relative_similarity
from tracking.learning.patches import PreparedFrame, nn_patches, prepare, warp_images
from tracking.learning.scanner import (
    Windows,
    WindowGrid,
    build_grid,
    chunk,
    count_windows,
    expand_box,
    level_range,
    n_chunks,
    restrict,
    restrict_chunk,
    window_variance,
)

__all__ = ["CascadeResult", "LearnReport", "TargetModel", "snap_box"]

Frame = np.ndarray | PreparedFrame


@dataclass(frozen=True, slots=True)
class CascadeResult:
    """One search: the answer and what passed each stage (the N-expert's raw material).

    ``box_xywh_px`` is None when nothing passed all stages; ``confidence`` is the relative
    similarity of the best window. Index arrays point into ``windows``; ``fern_proba`` is
    aligned with ``variance_ok`` and ``similarity`` with ``nn_evaluated``.
    """

    box_xywh_px: np.ndarray | None
    confidence: float
    windows: Windows
    variance_ok: np.ndarray
    fern_proba: np.ndarray
    ferns_ok: np.ndarray
    nn_evaluated: np.ndarray
    similarity: np.ndarray
    nn_ok: np.ndarray


_NO_WINDOWS = np.zeros((0, 4), np.int32)
_NO_INDEX = np.zeros(0, np.intp)


@dataclass(frozen=True, slots=True, eq=False)  # arrays: compare fields explicitly
class LearnReport:
    """Samples one ``learn`` call actually added (bootstrapping skips the ones already right),
    and the experts' raw decisions for measuring them (paper Table 1): the region's
    ``windows_xywh_px``, which the ferns called positive, and the indices the P-expert
    labelled positive (before bootstrapping) and the N-expert labelled negative."""

    fern_positives: int
    fern_negatives: int
    nn_positives: int
    nn_negatives: int
    windows_xywh_px: np.ndarray = dataclasses.field(default_factory=lambda: _NO_WINDOWS)
    classified_positive: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, bool))
    p_labelled: np.ndarray = dataclasses.field(default_factory=lambda: _NO_INDEX)
    n_labelled: np.ndarray = dataclasses.field(default_factory=lambda: _NO_INDEX)


def snap_box(xywh_px: np.ndarray, image_wh_px: tuple[int, int]) -> np.ndarray | None:
    """Round a box to whole pixels inside the image; None if less than 2 px remain per side."""
    x, y, w, h = np.asarray(xywh_px, float).reshape(4)
    x0, y0 = max(0, int(round(x))), max(0, int(round(y)))
    x1, y1 = min(image_wh_px[0], int(round(x + w))), min(image_wh_px[1], int(round(y + h)))
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    return np.array([x0, y0, x1 - x0, y1 - y0], np.int32)


def _xyxy(boxes_xywh_px: np.ndarray) -> tuple[int, int, int, int]:
    b = np.asarray(boxes_xywh_px).reshape(-1, 4)
    return int(b[:, 0].min()), int(b[:, 1].min()), int((b[:, 0] + b[:, 2]).max()), int((b[:, 1] + b[:, 3]).max())


def _empty_result(windows: Windows) -> CascadeResult:
    z = np.zeros(0, np.intp)
    return CascadeResult(None, 0.0, windows, z, np.zeros(0), z, z, np.zeros(0), z)


class TargetModel:
    """One target's appearance model; build it with :meth:`init`."""

    def __init__(self, config: LearningConfig, grid: WindowGrid, ferns: FernEnsemble, nn: NNClassifier,
                 min_var: float, last_xywh_px: np.ndarray) -> None:
        self.config = config
        self.grid = grid
        self.ferns = ferns
        self.nn = nn  # holds the injected rng for its reservoir
        self.min_var = float(min_var)
        self.last_xywh_px: np.ndarray | None = np.asarray(last_xywh_px, float)  # previous frame's box
        # Size of the last box learnt from (birth or an Object detection): searches scan around
        # it, so a run of searches cannot walk the size away from what a detection last saw.
        self.learnt_wh_px = np.asarray(last_xywh_px, float)[2:].copy()
        self._scan_phase = 0  # next chunk of a multi-frame full scan

    # ------------------------------------------------------------------ helpers

    def _prepared(self, frame: Frame, boxes_xywh_px: np.ndarray) -> PreparedFrame:
        """``frame`` itself if it covers the boxes, else their bounding region of the grey frame."""
        if isinstance(frame, PreparedFrame):
            if not frame.covers(boxes_xywh_px):
                raise ValueError("TargetModel: the prepared frame does not cover the windows searched")
            return frame
        return prepare(frame, self.config.patch.fern_blur_sigma_px, _xyxy(boxes_xywh_px))

    def _patches(self, pf: PreparedFrame, boxes_xywh_px: np.ndarray) -> np.ndarray:
        pc = self.config.patch
        return nn_patches(pf, boxes_xywh_px, pc.nn_patch_px, pc.nn_unit_variance)

    @property
    def image_wh_px(self) -> tuple[int, int]:
        return self.grid.image_wh_px

    # ------------------------------------------------------------------ birth

    @classmethod
    def init(cls, frame_grey: Frame, box_xywh_px: np.ndarray, rng: np.random.Generator,
             config: LearningConfig | None = None) -> "TargetModel":
        """Learn a new target from its birth box: the box and its warps are positives, the
        variance-passing windows around it (IoU < birth_n_iou) negatives."""
        cfg = config or LearningConfig()
        sc, ec = cfg.scanner, cfg.experts
        if isinstance(frame_grey, PreparedFrame):
            image_wh = frame_grey.frame_wh_px
        else:
            image_wh = (frame_grey.shape[1], frame_grey.shape[0])
        box = snap_box(box_xywh_px, image_wh)
        if box is None:
            raise ValueError(f"TargetModel.init: box {np.asarray(box_xywh_px).tolist()} has < 2 px inside the image")
        grid = build_grid((box[2], box[3]), image_wh, sc)
        if not grid.levels:
            raise ValueError(f"TargetModel.init: no window level fits box {box.tolist()} in image {image_wh} "
                             f"(min_window_px={sc.min_window_px})")
        levels = level_range(grid, (box[2], box[3]), sc.local_levels)
        outer = expand_box(box, 2 * sc.search_expand, image_wh)
        pf = frame_grey if isinstance(frame_grey, PreparedFrame) else prepare(
            frame_grey, cfg.patch.fern_blur_sigma_px,
            (outer[0], outer[1], outer[0] + outer[2], outer[1] + outer[3]))
        outer_windows = restrict(grid, outer, levels)
        if not pf.covers(box) or not pf.covers(outer_windows.xywh_px):
            raise ValueError("TargetModel.init: the prepared frame does not cover the birth region")
        var_box = float(window_variance(pf, box[None, :])[0])
        min_var = cfg.min_var_frac * var_box

        ferns = FernEnsemble(cfg.ferns.n_ferns, cfg.ferns.depth, cfg.ferns.min_pair_dist, cfg.ferns.threshold,
                             random_state=rng)
        near = restrict(grid, expand_box(box, sc.search_expand, image_wh), levels)
        pos_w = near.xywh_px[p_expert(near.xywh_px, box, ec.p_iou, ec.max_positives)]
        pos_w = np.concatenate([box[None, :], pos_w]) if len(pos_w) else box[None, :]
        ow = outer_windows.xywh_px
        far = np.flatnonzero((iou_with(ow, box) < ec.birth_n_iou) & (window_variance(pf, ow) >= min_var))
        if len(far) > cfg.ferns.n_birth_negatives:
            far = np.sort(rng.choice(far, cfg.ferns.n_birth_negatives, replace=False))
        neg_w = ow[far]
        ferns.partial_fit_windows(pf, np.concatenate([pos_w, neg_w]),
                                  np.r_[np.ones(len(pos_w), int), np.zeros(len(neg_w), int)])

        # Warps of a small region about the box centre: the same windows, new looks.
        m = 2
        rx0, ry0, rx1, ry1 = _xyxy(pos_w)
        px0, py0, px1, py1 = pf.xyxy_px
        rx0, ry0, rx1, ry1 = max(px0, rx0 - m), max(py0, ry0 - m), min(px1, rx1 + m), min(py1, ry1 + m)
        crop = pf.grey[ry0 - py0:ry1 - py0, rx0 - px0:rx1 - px0]
        cx, cy = box[0] + box[2] / 2 - rx0, box[1] + box[3] / 2 - ry0
        warps = warp_images(crop, (cx, cy), (box[2], box[3]), cfg.patch.n_warps, rng, cfg.patch)
        nn_pos = [nn_patches(pf, box[None, :], cfg.patch.nn_patch_px, cfg.patch.nn_unit_variance)]
        for i, wimg in enumerate(warps):
            wpf = dataclasses.replace(prepare(wimg, cfg.patch.fern_blur_sigma_px), origin_px=(rx0, ry0),
                                      frame_wh_px=pf.frame_wh_px)
            ferns.partial_fit_windows(wpf, pos_w, np.ones(len(pos_w), int))
            if i < cfg.patch.n_nn_warps:
                nn_pos.append(nn_patches(wpf, box[None, :], cfg.patch.nn_patch_px, cfg.patch.nn_unit_variance))

        nn = NNClassifier(cfg.nn.threshold, cfg.nn.max_positives, cfg.nn.max_negatives, cfg.nn.n_protected,
                          cfg.nn.form, random_state=rng)
        pos_p = np.concatenate(nn_pos)
        k = min(cfg.nn.n_birth_negatives, len(far))
        neg_p = nn_patches(pf, ow[rng.choice(far, k, replace=False)] if k else np.zeros((0, 4), np.int32),
                           cfg.patch.nn_patch_px, cfg.patch.nn_unit_variance)
        nn.fit(np.concatenate([pos_p, neg_p]), np.r_[np.ones(len(pos_p), int), np.zeros(len(neg_p), int)])
        return cls(cfg, grid, ferns, nn, min_var, box.astype(float))

    # ------------------------------------------------------------------ search

    def scan_windows(self, predicted_xywh_px: np.ndarray | None = None,
                     search_region_xywh_px: np.ndarray | None = None,
                     chunk_k_n: tuple[int, int] | None = None) -> Windows:
        """The windows :meth:`detect` would scan (see there)."""
        sc = self.config.scanner
        if predicted_xywh_px is not None:
            pred = np.asarray(predicted_xywh_px, float).reshape(4)
            levels = level_range(self.grid, (pred[2], pred[3]), sc.local_levels)
            region = (np.asarray(search_region_xywh_px, float) if search_region_xywh_px is not None
                      else expand_box(pred, sc.search_expand, self.image_wh_px))
            w = restrict(self.grid, region, levels)
            return w if chunk_k_n is None else chunk(w, *chunk_k_n)
        last = self.last_xywh_px if self.last_xywh_px is not None else np.r_[0, 0, self.grid.base_wh_px]
        levels = level_range(self.grid, (last[2], last[3]), sc.full_levels)
        if chunk_k_n is None:
            n = n_chunks(count_windows(self.grid, search_region_xywh_px, levels), sc.max_full_windows)
            chunk_k_n = (self._scan_phase % n, n)
            self._scan_phase = (self._scan_phase + 1) % n
        return restrict_chunk(self.grid, search_region_xywh_px, levels, *chunk_k_n)

    def detect(self, frame: Frame, predicted_xywh_px: np.ndarray | None = None,
               search_region_xywh_px: np.ndarray | None = None,
               chunk_k_n: tuple[int, int] | None = None) -> CascadeResult:
        """Run the cascade; does not learn and does not move ``last_xywh_px``.

        With a prediction: the region ``search_expand`` box sizes around it (or the one given),
        ``local_levels`` scales either side of its size, and the Parzen gate. Without one (lost
        target): ``search_region_xywh_px`` or the whole frame, ``full_levels`` scales around the
        last size, no gate, one chunk of at most ``max_full_windows`` per call (cycling through
        all chunks over successive calls unless ``chunk_k_n`` = (k, n) is given).
        """
        cfg = self.config
        windows = self.scan_windows(predicted_xywh_px, search_region_xywh_px, chunk_k_n)
        if len(windows) == 0:
            return _empty_result(windows)
        wb = windows.xywh_px
        pf = self._prepared(frame, wb)
        var_ok = np.flatnonzero(window_variance(pf, wb) >= self.min_var)
        proba = self.ferns.proba_windows(pf, wb[var_ok])
        passed = proba > cfg.ferns.threshold
        ferns_ok = var_ok[passed]
        # The Parzen gate first (it is cheap), so the NN budget goes to windows it would keep,
        # best posterior x gate first.
        if predicted_xywh_px is not None:
            gate = parzen_weight(wb[ferns_ok], predicted_xywh_px, cfg.nn.parzen_sigma)
        else:
            gate = np.ones(len(ferns_ok))
        inside = np.flatnonzero(gate >= cfg.nn.parzen_min_weight)
        order = inside[np.argsort(-(proba[passed] * gate)[inside], kind="stable")[:cfg.nn.max_candidates]]
        cand, gate = ferns_ok[order], gate[order]
        if len(cand) == 0:
            return CascadeResult(None, 0.0, windows, var_ok, proba, ferns_ok, cand, np.zeros(0), cand)
        sr = self.nn.relative_similarity(self._patches(pf, wb[cand]))
        ok = sr > (cfg.nn.gated_threshold if predicted_xywh_px is not None else cfg.nn.threshold)
        nn_ok = cand[ok]
        if len(nn_ok) == 0:
            return CascadeResult(None, 0.0, windows, var_ok, proba, ferns_ok, cand, sr, nn_ok)
        score = (sr * gate)[ok]
        best = int(np.argmax(score))
        near = iou_with(wb[nn_ok], wb[nn_ok[best]]) >= cfg.nn.merge_iou
        box = np.average(wb[nn_ok][near].astype(float), axis=0, weights=score[near])
        return CascadeResult(box, float(sr[ok][best]), windows, var_ok, proba, ferns_ok, cand, sr, nn_ok)

    def similarity(self, frame: Frame, box_xywh_px: np.ndarray) -> float:
        """Relative NN similarity of one box (0 if it is not inside the image)."""
        b = snap_box(box_xywh_px, self.image_wh_px)
        if b is None:
            return 0.0
        return float(self.nn.relative_similarity(self._patches(self._prepared(frame, b[None, :]), b[None, :]))[0])

    # ------------------------------------------------------------------ learning

    def _nn_worth(self, patches: np.ndarray, positive: bool) -> np.ndarray:
        """Mask of patches worth adding: misjudged (within the margin) and not redundant."""
        if len(patches) == 0:
            return np.zeros(0, bool)
        c = self.config.nn
        sp, sn = self.nn.similarities(patches)
        sr = relative_similarity(sp, sn, c.form)
        novel = (sp if positive else sn) < (c.novelty_ncc + 1.0) / 2.0
        wrong = sr < c.threshold + c.update_margin if positive else sr > c.threshold - c.update_margin
        return wrong & novel

    def observe(self, xywh_px: np.ndarray) -> None:
        """Where the target was seen (an "Object" frame's detection), learnt from or not: the
        start of the next frame's median flow and the size searches look at."""
        self.last_xywh_px = np.asarray(xywh_px, float).reshape(4)
        self.learnt_wh_px = self.last_xywh_px[2:].copy()

    def learn(self, frame: Frame, positive_xywh_px: np.ndarray,
              negatives_xywh_px: np.ndarray | None = None,
              track_xywh_px: np.ndarray | None = None) -> LearnReport:
        """One "Object" frame: P-expert windows around ``positive_xywh_px`` (the associated
        detection), N-expert windows the ferns wrongly accept, and the other targets' boxes
        ``negatives_xywh_px`` as negatives. Bootstrapped: only samples the model gets wrong (or
        within the update margin) are added. Calls :meth:`observe` with the detection.

        ``track_xywh_px`` (the track's filtered box) widens "where the target is" for the
        N-expert: a window is negative only if it overlaps neither the detection nor the track
        by ``n_iou``, so a detection that caught only part of a vehicle does not teach its
        other parts away."""
        cfg, ec = self.config, self.config.experts
        pos = snap_box(positive_xywh_px, self.image_wh_px)
        if pos is None:
            return LearnReport(0, 0, 0, 0)
        self.observe(positive_xywh_px)
        gw, gh = self.grid.base_wh_px
        if abs(np.log((pos[2] / pos[3]) / (gw / gh))) > np.log(cfg.scanner.regrid_aspect):
            grid = build_grid((pos[2], pos[3]), self.image_wh_px, cfg.scanner)
            if grid.levels:
                self.grid = grid
        levels = level_range(self.grid, (pos[2], pos[3]), cfg.scanner.local_levels)
        windows = restrict(self.grid, expand_box(pos, cfg.scanner.search_expand, self.image_wh_px), levels)
        wb = windows.xywh_px
        # Other targets (the nearest few): each box, and the scanned windows around those in
        # this region (the look-alikes a local search would meet), are negatives. One prepared
        # region covers them all: cheaper than a small one per box.
        others = np.asarray(negatives_xywh_px if negatives_xywh_px is not None else np.zeros((0, 4)),
                            float).reshape(-1, 4)
        others = others[other_target_negatives(pos, others, ec.other_iou)]
        others = others[nearest_others(pos, others, ec.max_others, ec.other_max_dist)]
        snapped = [b for b in (snap_box(o, self.image_wh_px) for o in others) if b is not None]
        ob = np.array(snapped, np.int32).reshape(-1, 4)
        pf = self._prepared(frame, np.concatenate([wb, pos[None, :], ob]))
        var_ok = np.flatnonzero(window_variance(pf, wb) >= self.min_var) if len(wb) else np.zeros(0, np.intp)
        w = wb[var_ok]
        w_codes = self.ferns.codes_windows(pf, w)  # once: the lessons below reuse them
        proba = self.ferns.proba_codes(w_codes)
        thr, margin = cfg.ferns.threshold, cfg.ferns.update_margin
        iou = iou_with(w, pos)
        p_labelled = p_from_iou(iou, ec.p_iou, ec.max_positives)
        iou_where = iou if track_xywh_px is None else np.maximum(iou, iou_with(w, np.asarray(track_xywh_px, float)))
        p_idx = p_labelled[proba[p_labelled] < thr + margin]
        n_idx = n_from_iou(iou_where, proba > thr, ec.n_iou)
        n_nn = n_idx[np.argsort(-proba[n_idx], kind="stable")[:ec.max_nn_negatives]]
        near = near_other_windows(w, ob, ec.p_iou, ec.max_positives)
        n_idx = np.union1d(n_idx, near[proba[near] > thr - margin])
        near_nn = near[np.argsort(-proba[near], kind="stable")[:ec.max_nn_negatives]]
        o_patches = [self._patches(pf, ob), self._patches(pf, w[near_nn])]
        oc = self.ferns.codes_windows(pf, ob)
        oc = oc[self.ferns.proba_codes(oc) > thr - margin]
        codes = [w_codes[p_idx], w_codes[n_idx], oc]
        labels = [np.ones(len(p_idx), int), np.zeros(len(n_idx), int), np.zeros(len(oc), int)]
        self.ferns.partial_fit_codes(np.concatenate(codes), np.concatenate(labels))

        # NN: the detection's own patch as a positive, the worst far windows and the other
        # targets as negatives, each only if the model does not already get it right.
        pp = self._patches(pf, pos[None, :])
        pp = pp[self._nn_worth(pp, positive=True)]
        npch = np.concatenate([self._patches(pf, w[n_nn])] + o_patches)
        npch = npch[self._nn_worth(npch, positive=False)]
        self.nn.partial_fit(np.concatenate([pp, npch]), np.r_[np.ones(len(pp), int), np.zeros(len(npch), int)])
        return LearnReport(len(p_idx), int(sum(len(c) for c in codes[1:])), len(pp), len(npch),
                           w, proba > thr, p_labelled, n_idx)
