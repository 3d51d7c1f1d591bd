"""Frozen, validated configs for the P-N learning stage (paper §5).

Same conventions as ``tracking/config.py`` and ``tracking/track_config.py``: one trade-off
comment per parameter, errors that name the field, its value and the allowed range. Defaults
follow TLD where the paper is silent, adapted to VIVID-sized targets (20-60 px at 640x480), and
were checked with ``tests/learning/perf_search.py``.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field

from tracking.config import _finite, _int, _require

__all__ = [
    "PatchConfig",
    "ScannerConfig",
    "FernConfig",
    "NNConfig",
    "ExpertConfig",
    "FlowConfig",
    "ReacquireConfig",
    "LearningConfig",
]


@dataclass(frozen=True, slots=True)
class PatchConfig:
    """Normalised patches and the warped positives synthesised at a target's birth."""

    # Side of the nearest-neighbour patch: larger keeps more detail of big targets, but costs
    # O(side^2) per comparison and upsamples (blurs) small ones; TLD uses 15.
    nn_patch_px: int = 15
    # Divide NN patches by their standard deviation: makes stored patches comparable in scale
    # (NCC itself is already contrast-invariant); False keeps raw zero-mean values.
    nn_unit_variance: bool = True
    # Gaussian blur (sigma) of the image the ferns compare pixels in: more smooths noise and
    # sub-pixel shifts, less keeps the texture that tells small cars apart.
    fern_blur_sigma_px: float = 1.0
    # Warped copies of the birth patch for the ferns: more covers more rotation/scale, costs
    # ~0.1 ms each once per birth.
    n_warps: int = 20
    # Warped copies whose box patch also seeds the NN positives (<= n_warps): more tolerates
    # early pose change, but a sloppy birth box spreads its background into the model.
    n_nn_warps: int = 4
    # Largest in-plane rotation of a warp: larger tolerates turning cars, but blurs the model.
    warp_max_angle_deg: float = 10.0
    # Largest relative scale change of a warp: as the angle, for altitude change.
    warp_max_scale: float = 0.05
    # Largest shift of a warp, as a fraction of the box size: absorbs a loose birth box.
    warp_max_shift: float = 0.05
    # Grey-level noise added to warps (standard deviation): covers sensor noise and compression.
    warp_noise_grey: float = 5.0

    def __post_init__(self) -> None:
        _require(self, "nn_patch_px", _int(self.nn_patch_px) and 4 <= self.nn_patch_px <= 64, "an int in [4, 64]")
        _require(self, "fern_blur_sigma_px", _finite(self.fern_blur_sigma_px) and 0 <= self.fern_blur_sigma_px <= 5,
                 "in [0, 5]")
        _require(self, "n_warps", _int(self.n_warps) and 0 <= self.n_warps <= 200, "an int in [0, 200]")
        _require(self, "n_nn_warps", _int(self.n_nn_warps) and 0 <= self.n_nn_warps <= self.n_warps,
                 f"an int in [0, n_warps={self.n_warps}]")
        _require(self, "warp_max_angle_deg", _finite(self.warp_max_angle_deg) and 0 <= self.warp_max_angle_deg <= 45,
                 "in [0, 45]")
        for n in ("warp_max_scale", "warp_max_shift"):
            _require(self, n, _finite(getattr(self, n)) and 0 <= getattr(self, n) <= 0.5, "in [0, 0.5]")
        _require(self, "warp_noise_grey", _finite(self.warp_noise_grey) and self.warp_noise_grey >= 0,
                 "a finite number >= 0")


@dataclass(frozen=True, slots=True)
class ScannerConfig:
    """Sliding-window grid (TLD-like) and the regions it is restricted to."""

    # Window step as a fraction of the window size, per axis (TLD: 0.1): smaller localises
    # better, but the window count grows with 1/step^2.
    step_frac: float = 0.1
    # Ratio between neighbouring scales (TLD: 1.2): smaller tracks size changes more finely,
    # with more levels to cover the same range.
    scale_step: float = 1.2
    # Scale exponents k of the grid, window = birth box * scale_step^k: a wider range keeps
    # re-capture possible after large altitude changes; each level is cheap until scanned.
    k_min: int = -5
    k_max: int = 5
    # Smallest window side: lower keeps far, small targets, but tiny windows carry too few
    # pixels to tell cars apart and cost the most (1 px steps).
    min_window_px: int = 8
    # Local search region side, in box sizes, centred on the Kalman prediction: larger bridges
    # bigger prediction errors, costs ~side^2, and meets more look-alikes.
    search_expand: float = 3.0
    # Scale levels either side of the predicted size in a local search: more follows faster
    # zoom, costs a full level each.
    local_levels: int = 1
    # Scale levels either side of the last size in a full-frame (lost-target) scan.
    full_levels: int = 1
    # Rebuild the grid for a learnt box whose aspect ratio differs from the grid's by more
    # than this factor (a car turning in a top-down view): windows keep fitting the target;
    # the ferns read window-relative points, so their leaves stay meaningful. Lower rebuilds
    # more often (each rebuild ~50 us).
    regrid_aspect: float = 1.3
    # Windows a full-frame scan may cost in one frame; the rest follows in later frames
    # (``scanner.chunk``): lower bounds the frame time, higher re-captures sooner.
    max_full_windows: int = 6000

    def __post_init__(self) -> None:
        _require(self, "step_frac", _finite(self.step_frac) and 0 < self.step_frac <= 1, "in (0, 1]")
        _require(self, "scale_step", _finite(self.scale_step) and 1 < self.scale_step <= 2, "in (1, 2]")
        _require(self, "k_min", _int(self.k_min) and -20 <= self.k_min <= 0, "an int in [-20, 0]")
        _require(self, "k_max", _int(self.k_max) and 0 <= self.k_max <= 20, "an int in [0, 20]")
        _require(self, "min_window_px", _int(self.min_window_px) and self.min_window_px >= 2, "an int >= 2")
        _require(self, "search_expand", _finite(self.search_expand) and 1 <= self.search_expand <= 20, "in [1, 20]")
        for n in ("local_levels", "full_levels"):
            _require(self, n, _int(getattr(self, n)) and 0 <= getattr(self, n) <= 10, "an int in [0, 10]")
        _require(self, "regrid_aspect", _finite(self.regrid_aspect) and self.regrid_aspect > 1, "a finite number > 1")
        _require(self, "max_full_windows", _int(self.max_full_windows) and self.max_full_windows >= 1, "an int >= 1")


@dataclass(frozen=True, slots=True)
class FernConfig:
    """Random-fern ensemble (the cascade's second stage)."""

    # Number of ferns: more averages out unlucky comparisons, costs linearly (TLD: 10).
    n_ferns: int = 10
    # Comparisons per fern (leaves = 2^depth): deeper is more discriminative but needs more
    # samples to fill its leaves (TLD: 13; 10 learns faster from the few samples per frame).
    depth: int = 10
    # Smallest distance between the two points of a comparison, in window sizes: avoids
    # comparisons that collapse onto one pixel in small windows.
    min_pair_dist: float = 0.15
    # Average posterior above which a window is positive (TLD: 0.5).
    threshold: float = 0.5
    # Far windows learnt as fern negatives at birth (random subset): more rejects the ground
    # around the target sooner, costs ~0.4 us each once per birth.
    n_birth_negatives: int = 1000
    # Bootstrapping margin: a positive is learnt only if its posterior is below threshold +
    # margin, a negative only if above threshold - margin; larger learns more (and counts grow).
    update_margin: float = 0.1

    def __post_init__(self) -> None:
        _require(self, "n_ferns", _int(self.n_ferns) and 1 <= self.n_ferns <= 100, "an int in [1, 100]")
        _require(self, "depth", _int(self.depth) and 1 <= self.depth <= 16, "an int in [1, 16]")
        _require(self, "min_pair_dist", _finite(self.min_pair_dist) and 0 <= self.min_pair_dist < 0.9, "in [0, 0.9)")
        _require(self, "threshold", _finite(self.threshold) and 0 < self.threshold < 1, "in (0, 1)")
        _require(self, "update_margin", _finite(self.update_margin) and 0 <= self.update_margin < 0.5, "in [0, 0.5)")
        _require(self, "n_birth_negatives", _int(self.n_birth_negatives) and self.n_birth_negatives >= 0,
                 "an int >= 0")


@dataclass(frozen=True, slots=True)
class NNConfig:
    """Nearest-neighbour stage (relative similarity) and the Parzen gate around the prediction."""

    # Relative similarity above which a window is the target (TLD: 0.6-0.65): higher rejects
    # look-alikes, but loses the target through appearance change sooner.
    threshold: float = 0.65
    # The bar near a Kalman prediction (inside the Parzen gate), where position is evidence
    # too: lower keeps tracking through look-alike neighbours that make the similarity
    # ambiguous, but accepts a look-alike standing where the target should be. Measured
    # (perf_search scene, 10 similar cars; a look-alike at the prediction after one lesson):
    # 0.65 -> found 71%, look-alike rejected 10/10; 0.6 -> 85%, 8/10; 0.5 -> 99%, 2/10.
    # A full-frame scan always uses ``threshold``.
    gated_threshold: float = 0.65
    # Relative similarity: "ratio" = S+ / (S+ + S-) (TLD paper; an exact match of a target
    # against background negatives scores only ~0.65), "distance" = (1 - S-) / ((1 - S+) +
    # (1 - S-)) (TLD's code; spreads scores over [0, 1]). On egtest01 (search every frame
    # from the last true box) "distance" at 0.65 found the car in 77% of frames, "ratio" in
    # 13% at 0.6 and 72% at a fragile 0.52.
    form: str = "distance"
    # Learning margin: a positive is added if its similarity is below threshold + margin, a
    # negative if above threshold - margin; larger fills the caps faster.
    update_margin: float = 0.1
    # A sample whose NCC with its nearest neighbour in its own set exceeds this is redundant
    # and not added: lower keeps the sets diverse (slower to fill), 1 allows duplicates.
    novelty_ncc: float = 0.95
    # Caps of the positive and negative sets: larger remembers more looks (re-capture after
    # long gaps), costs O(cap) per candidate.
    max_positives: int = 100
    max_negatives: int = 100
    # Oldest positives never replaced (the birth patch): anchors the model against drift.
    n_protected: int = 1
    # Windows that reach the NN stage per search (best fern posterior first): bounds the cost.
    max_candidates: int = 30
    # Random far windows given as NN negatives at birth: more rejects the background sooner.
    n_birth_negatives: int = 10
    # Parzen window width: standard deviation of the centre distance from the prediction, in
    # box sizes per axis; larger tolerates worse predictions, but admits neighbouring cars.
    parzen_sigma: float = 1.0
    # Smallest Parzen weight accepted (exp(-d^2/2) at d = 2 sigma ~ 0.135): lower widens the range.
    parzen_min_weight: float = 0.135
    # Windows overlapping the best by at least this IoU are averaged into the reported box:
    # smooths the grid's 10% quantisation; 1 reports the best window alone.
    merge_iou: float = 0.6

    def __post_init__(self) -> None:
        _require(self, "threshold", _finite(self.threshold) and 0 < self.threshold < 1, "in (0, 1)")
        _require(self, "update_margin", _finite(self.update_margin) and 0 <= self.update_margin < 0.5, "in [0, 0.5)")
        _require(self, "gated_threshold", _finite(self.gated_threshold) and 0 < self.gated_threshold <= self.threshold,
                 f"in (0, threshold={self.threshold}]")
        _require(self, "form", self.form in ("ratio", "distance"), "'ratio' or 'distance'")
        _require(self, "novelty_ncc", _finite(self.novelty_ncc) and -1 < self.novelty_ncc <= 1, "in (-1, 1]")
        for n in ("max_positives", "max_negatives", "max_candidates"):
            _require(self, n, _int(getattr(self, n)) and getattr(self, n) >= 1, "an int >= 1")
        _require(self, "n_protected", _int(self.n_protected) and 0 <= self.n_protected < self.max_positives,
                 f"an int in [0, max_positives={self.max_positives})")
        _require(self, "n_birth_negatives", _int(self.n_birth_negatives) and self.n_birth_negatives >= 0, "an int >= 0")
        _require(self, "parzen_sigma", _finite(self.parzen_sigma) and self.parzen_sigma > 0, "a finite number > 0")
        _require(self, "parzen_min_weight", _finite(self.parzen_min_weight) and 0 <= self.parzen_min_weight < 1,
                 "in [0, 1)")
        _require(self, "merge_iou", _finite(self.merge_iou) and 0 < self.merge_iou <= 1, "in (0, 1]")


@dataclass(frozen=True, slots=True)
class ExpertConfig:
    """P- and N-experts (paper §5.2)."""

    # IoU with the associated detection above which a window is a positive (TLD: 0.6): lower
    # teaches more shifted looks, and more background.
    p_iou: float = 0.6
    # Positive windows learnt per frame (closest first): more learns faster, costs time.
    max_positives: int = 10
    # IoU with the target's box below which a fern-positive window is a negative (TLD: 0.2).
    # Lower guards against the detection's own error: our detection centroids scatter ~2.5 px
    # per axis about the truth (simulated scenarios), a fifth of a small car, so at 0.2 windows
    # on the car's far side were taught as negatives. 0.2 -> 0.1 (bench.pn's counts, seed 0):
    # P- egtest01 0.66 -> 0.94, busy 0.75 -> 0.96, pan-convoy 0.81 -> 0.95, truck4 0.50 -> 0.70;
    # R- falls (egtest01 0.80 -> 0.43); largest eigenvalue of M egtest01 1.03 -> 0.97, busy
    # 1.05 -> 0.92, truck4 1.35 -> 1.09. Tracking (full system, bench.track's clips, seeds 0 and
    # 1) is unchanged within its run-to-run scatter: IDF1 summed over the ten runs 4.66 -> 4.69,
    # ID switches 173 -> 174.
    n_iou: float = 0.1
    # The same bound for the negatives taught at birth, around the birth box: TLD's 0.2. Those
    # windows teach the model where the target ends; at 0.1 a full-frame scan accepted windows
    # half off the target, and at birth no later lesson can correct them.
    birth_n_iou: float = 0.2
    # NN negatives taken from the N-expert per frame (most fern-confident first).
    max_nn_negatives: int = 5
    # Other targets taught as negatives per frame, nearest first: more tells more cars apart,
    # costs ~0.05 ms each (~0.1 ms beyond the search region).
    max_others: int = 4
    # Only other targets within this many box sizes (centre distance, either axis) are taught:
    # these are the look-alikes a local search meets; far ones are kept out of a local search by
    # its region and Parzen gate (and a re-capture should skip windows on live tracks). inf: all.
    other_max_dist: float = 3.0
    # Another target's box is a negative for this one only if it overlaps this one's box by
    # less than this IoU: merged or crossing targets would otherwise teach each other away.
    other_iou: float = 0.2

    def __post_init__(self) -> None:
        _require(self, "p_iou", _finite(self.p_iou) and 0 < self.p_iou < 1, "in (0, 1)")
        for n in ("n_iou", "birth_n_iou"):
            _require(self, n, _finite(getattr(self, n)) and 0 <= getattr(self, n) < self.p_iou, f"in [0, p_iou={self.p_iou})")
        _require(self, "other_max_dist", isinstance(self.other_max_dist, numbers.Real) and self.other_max_dist > 0,
                 "a number > 0 (inf: all)")
        _require(self, "other_iou", _finite(self.other_iou) and 0 <= self.other_iou < 1, "in [0, 1)")
        for n in ("max_positives", "max_nn_negatives", "max_others"):
            _require(self, n, _int(getattr(self, n)) and getattr(self, n) >= 0, "an int >= 0")


@dataclass(frozen=True, slots=True)
class FlowConfig:
    """Median-flow fallback when nothing passes the cascade (paper §5.1, last sentence)."""

    # Points per side of the grid in the previous box (TLD: 10): more steadies the medians.
    grid_n: int = 10
    # LK window side (odd): larger tolerates blur, but mixes target and background.
    win_px: int = 9
    # LK pyramid levels above the base: more follows faster motion, small cars vanish up top.
    max_level: int = 2
    # Forward-backward error bound: tighter rejects more points (and whole failures sooner).
    fb_max_px: float = 2.0
    # Fewest surviving points for a result: higher refuses more, drifts less.
    min_points: int = 10
    # Margin around the box in the crops LK runs on: must cover the motion between frames.
    margin_px: int = 24
    # Relative NN similarity the moved box must reach (0 disables): stops the flow following
    # the background once the target is occluded; Sr = 0.5 means "as close to a negative".
    min_similarity: float = 0.5
    # A flow from a stale box (one not where the target was seen last frame: the prediction
    # the model was left at when nothing was found, or a box detections moved the track on
    # from) that moves with the ground while its car was travelling is refused: slower
    # relative to the ground than this share of the car's travel speed. From such a box the
    # flow follows whatever lies at the guess; with a car under a bridge that is the bridge,
    # and the track stopped with it while the car drove on beneath (occlusion, every seed,
    # frames 600-690; on seeds 0-2 two thirds of the stale flows' boxes lay on no vehicle,
    # against a quarter of the others). None: off.
    ground_speed_ratio: float | None = 0.3
    # The test applies to cars travelling at least this fast (px/s, ground-relative; 30 is
    # ~1.2 px a frame at 25 fps): a slow car's flow cannot be told from the ground's.
    ground_min_travel_px_s: float = 30.0

    def __post_init__(self) -> None:
        _require(self, "grid_n", _int(self.grid_n) and 2 <= self.grid_n <= 50, "an int in [2, 50]")
        _require(self, "win_px", _int(self.win_px) and self.win_px >= 3 and self.win_px % 2 == 1, "an odd int >= 3")
        _require(self, "max_level", _int(self.max_level) and 0 <= self.max_level <= 6, "an int in [0, 6]")
        _require(self, "fb_max_px", _finite(self.fb_max_px) and self.fb_max_px > 0, "a finite number > 0")
        _require(self, "min_points", _int(self.min_points) and 2 <= self.min_points <= self.grid_n ** 2,
                 f"an int in [2, grid_n^2={self.grid_n ** 2}]")
        _require(self, "margin_px", _int(self.margin_px) and self.margin_px >= 0, "an int >= 0")
        _require(self, "min_similarity", _finite(self.min_similarity) and 0 <= self.min_similarity < 1, "in [0, 1)")
        _require(self, "ground_speed_ratio", self.ground_speed_ratio is None or (
                 _finite(self.ground_speed_ratio) and 0 < self.ground_speed_ratio < 1), "in (0, 1) or None")
        _require(self, "ground_min_travel_px_s", _finite(self.ground_min_travel_px_s)
                 and self.ground_min_travel_px_s >= 0, "a finite number >= 0")


@dataclass(frozen=True, slots=True)
class ReacquireConfig:
    """Lost targets: how long their models are kept and how they are re-captured (paper §5.3)."""

    # A removed (left the view, or coasted out) confirmed target's model is kept this long:
    # longer re-captures after long absences, costs scan time and risks claiming a look-alike.
    lost_timeout_s: float = 60.0
    # Lost targets kept at most (oldest dropped first): bounds memory and scan time in busy scenes.
    max_lost: int = 16
    # Lost targets whose full-frame scan advances one chunk per frame (round robin): bounds the
    # per-frame cost at ~max_full_windows x this; more re-captures sooner.
    scans_per_frame: int = 1
    # A new motion detection is compared with the lost targets before it gets a new ID: the
    # nearest this many (to where each would be now) are checked, if similar enough, with a
    # local cascade. 1 keeps look-alikes from swapping IDs best, but where a long pan has
    # carried the lost positions badly (oblique views) the right target may be second nearest:
    # on out-of-view 2 gave IDF1 0.45 against 0.31, pan-convoy unchanged (0.57, 6 switches).
    claim_candidates: int = 2
    # Relative NN similarity of the detection's box needed to become a candidate at all.
    claim_min_similarity: float = 0.5
    # Of the candidates, only those within this margin of the most similar are tried (nearest
    # first): larger lets position decide more often (right among look-alikes, whose
    # similarities differ by chance), smaller lets appearance (right among distinct vehicles).
    claim_similarity_margin: float = 0.1
    # A lost target predicted (carried on at its travel velocity) within claim_near_boxes box
    # lengths of the detection needs only claim_near_min_similarity, and no local cascade hit:
    # where it should be and looking like it. Look-alikes and a changed view leave the
    # relative similarity near 0.5 either side (out-of-view: the right car at 0.49 while 0.7
    # box lengths from where it should be), so appearance alone turned returning cars away.
    # Full system, bench.track's clips, seeds 0 / 1, IDF1 1.0 -> 2.0 box lengths: out-of-view
    # 0.63 -> 0.79 / 0.78 -> 0.78, pan-convoy 0.56 -> 0.61 / 0.73 -> 0.73, occlusion and orbit
    # unchanged; larger lets a look-alike behind claim where carried positions are off.
    claim_near_boxes: float = 2.0
    claim_near_min_similarity: float = 0.4
    # A detection larger than this times a lost target's carried box is not that target alone
    # (association's resize bound: a blob 2.5 times a track is two cars merged); restored on it,
    # the target's box and reported position would be the pair's. inf: no bound. pan-convoy and
    # occlusion, seed 0: 3 of 15 claims were on boxes beyond it (two with IoU 0.18 with their
    # car). bench.track's clips, seeds 0 and 1: pan-convoy seed 0 ID switches 8 -> 7, the rest
    # unchanged.
    claim_max_area_ratio: float = 2.5
    # The nearest of look-alike candidates (similar within the margin) claims only if the next
    # is this many times farther from where it should be; otherwise nobody does (a new ID): a
    # wrong claim costs two identities, the claimed one and the one whose ID it took, while the
    # right target may still claim its own when it shows. 1: the nearest always. bench.track's
    # clips, seeds 0 and 1: pan-convoy seed 0 ID switches 7 -> 6 (re-captures 6 -> 7 of 10; the
    # case: two convoy cars 1.4 and 1.7 box lengths off), the rest unchanged.
    claim_distinct_ratio: float = 1.5
    # Where the detection is where one lost target should be (within claim_near_boxes) and the
    # next candidate is claim_distinct_ratio times farther, only that target may claim it: its
    # similarity confirms or refuses, it is not outbid. Among look-alikes a model's similarity
    # moves by chance (its positives learnt at another box fit): pan-convoy seed 1, frame 380,
    # car 2's detection 0.25 box lengths from where car 2 should be and 1.95 from car 1, sims
    # 0.41 and 0.57, was claimed by car 1 (then car 1's by car 2); seed 0, frame 271, car 3's
    # model scored car 3 at 0.25 (learnt on a 33x26 blob) and car 2's 0.81 took it. Full system,
    # bench.track's clips, seeds 0-3: IDF1 summed 12.81 -> 12.94, MOTA 10.726 -> 10.723,
    # look-alike switches 181 -> 175 (pan-convoy 13 -> 8), re-captured within 15 frames 91 -> 97;
    # out-of-view (two cars of different colours) unchanged. False: similarity may outbid.
    claim_position_decides: bool = True
    # A detection moving more than this many degrees away from a lost target's last heading is
    # not that target: two convoys of look-alikes passing each other (pan-convoy, after a yaw
    # bump, frame 269 of seed 0: an east-bound car's lost ID claimed a west-bound car). Judged
    # only where both the detection's residual flow and the target's last velocity are at
    # least claim_heading_min_speed_px px/frame (below, the direction is noise: LK's error is
    # ~0.3 px). 180: never judged.
    claim_max_heading_deg: float = 90.0
    claim_heading_min_speed_px: float = 1.0
    # A full-frame hit on a window a live track already overlaps by this IoU is that track,
    # not the lost target.
    live_iou: float = 0.2
    # Relative NN similarity a full-frame scan's hit needs to restore its target (0: the
    # cascade's own threshold). A scan looks at the whole frame, so some window of the
    # background passes the tracking bar by chance: of 13 scan hits over the four simulated
    # scenarios (seed 0) the 2 on the right vehicle scored 0.735 and 0.842, 10 of the 11 on no
    # vehicle at all 0.654-0.712. Higher keeps phantoms out, lower re-captures sooner.
    scan_min_similarity: float = 0.72
    # A scan's hit is not restored to its target when another lost target that could be it (as
    # a claim would judge: within reach and similar enough) should be claim_distinct_ratio times
    # nearer to it: the only look-alike back in view may be the car lost behind this one.
    # pan-convoy, seed 0, frame 273: lost car 1's scan found car 2 (2.5 box lengths from where
    # car 1 should be, 0.47 from where car 2 should), and both kept the other's ID.
    scan_defer_to_nearer: bool = True
    # Where a lost target may be found: within reach_base_boxes + max_speed_boxes_s x (time
    # unseen) box lengths of its last box carried into the current image. A car at 50 km/h
    # covers ~3 lengths a second; larger re-captures after a wrong carry (no motion estimate),
    # smaller keeps look-alikes elsewhere in the image from being claimed.
    reach_base_boxes: float = 2.0
    max_speed_boxes_s: float = 3.0
    # A target lost within this many px of the image's edge (it left the view) is dead-reckoned
    # on the ground when the prior carries the image-to-ground homography (telemetry with a
    # position), not in the image (LostTarget.carry). None: never. Not for one lost inside the
    # image (hidden, or no longer detected): there the two agree within a few px and the
    # image's chain of homographies is what the rest of the tracker uses. Full system,
    # bench.track's 44 clips (out-of-view and orbit 0-3, busy 0-7, occlusion 0-15, pan-convoy
    # 0-11): pan-convoy look-alike switches 13 -> 8 (car 1 back after 4-5 s out of view keeps
    # its ID on 4 more seeds), all ID switches 462 -> 457, IDF1 summed 27.351 -> 27.429, MOTA
    # 22.248 -> 22.258; only pan-convoy and out-of-view 0 change. For losses inside the image
    # too: MOTA 22.159 (occlusion seeds 8 and 15 lost 0.03 and 0.07 on nearer-lost-target ties).
    ground_reckoning_edge_px: float | None = 2.0

    def apart(self, near_boxes: float, far_boxes: float) -> bool:
        """Does position tell two lost targets apart: is the farther ``claim_distinct_ratio``
        times (or more) as far from where it should be as the nearer?"""
        return far_boxes >= self.claim_distinct_ratio * near_boxes

    def __post_init__(self) -> None:
        _require(self, "lost_timeout_s", _finite(self.lost_timeout_s) and self.lost_timeout_s >= 0, "a finite number >= 0")
        for n in ("max_lost", "scans_per_frame", "claim_candidates"):
            _require(self, n, _int(getattr(self, n)) and getattr(self, n) >= 0, "an int >= 0")
        _require(self, "claim_min_similarity", _finite(self.claim_min_similarity) and 0 <= self.claim_min_similarity < 1,
                 "in [0, 1)")
        _require(self, "claim_similarity_margin", isinstance(self.claim_similarity_margin, numbers.Real)
                 and self.claim_similarity_margin >= 0, "a number >= 0 (inf: the nearest candidate always)")
        _require(self, "claim_near_boxes", _finite(self.claim_near_boxes) and self.claim_near_boxes >= 0,
                 "a finite number >= 0")
        _require(self, "claim_near_min_similarity", _finite(self.claim_near_min_similarity)
                 and 0 <= self.claim_near_min_similarity < 1, "in [0, 1)")
        _require(self, "claim_position_decides", isinstance(self.claim_position_decides, bool), "a bool")
        _require(self, "claim_distinct_ratio", _finite(self.claim_distinct_ratio) and self.claim_distinct_ratio >= 1,
                 "a finite number >= 1")
        _require(self, "claim_max_area_ratio", isinstance(self.claim_max_area_ratio, numbers.Real)
                 and self.claim_max_area_ratio >= 1, "a number >= 1 (inf: no bound)")
        _require(self, "claim_max_heading_deg", _finite(self.claim_max_heading_deg)
                 and 0 <= self.claim_max_heading_deg <= 180, "in [0, 180]")
        _require(self, "claim_heading_min_speed_px", _finite(self.claim_heading_min_speed_px)
                 and self.claim_heading_min_speed_px >= 0, "a finite number >= 0")
        _require(self, "live_iou", _finite(self.live_iou) and 0 <= self.live_iou < 1, "in [0, 1)")
        _require(self, "scan_min_similarity", _finite(self.scan_min_similarity) and 0 <= self.scan_min_similarity < 1,
                 "in [0, 1)")
        _require(self, "scan_defer_to_nearer", isinstance(self.scan_defer_to_nearer, bool), "a bool")
        for n in ("reach_base_boxes", "max_speed_boxes_s"):
            _require(self, n, isinstance(getattr(self, n), numbers.Real) and getattr(self, n) >= 0, "a number >= 0 (inf: anywhere)")
        e = self.ground_reckoning_edge_px
        _require(self, "ground_reckoning_edge_px", e is None or (_finite(e) and e >= 0), "None or a finite number >= 0")


@dataclass(frozen=True, slots=True)
class LearningConfig:
    """Everything one :class:`tracking.learning.cascade.TargetModel` needs."""

    patch: PatchConfig = field(default_factory=PatchConfig)
    scanner: ScannerConfig = field(default_factory=ScannerConfig)
    ferns: FernConfig = field(default_factory=FernConfig)
    nn: NNConfig = field(default_factory=NNConfig)
    experts: ExpertConfig = field(default_factory=ExpertConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    reacquire: ReacquireConfig = field(default_factory=ReacquireConfig)
    # Seed of the per-target random generators (ferns, warps, reservoirs); each target's is
    # derived from (seed, track id), so a model does not depend on the order targets were born.
    seed: int = 0
    # Variance filter: windows below this fraction of the birth patch's grey-level variance
    # are rejected (paper: one half); lower keeps bland looks of the target, passes more ground.
    min_var_frac: float = 0.5
    # Work per frame, so a frame's cost stays bounded however many targets are in view: at most
    # this many P-N lessons (each ~3 ms at 640x480; the targets that learnt longest ago first,
    # so with more "Object" targets each learns every few frames) and model births (~8 ms each:
    # the warped positives; a target not born this frame is born at its next "Object" frame).
    # 0 = no limit. Counts, not a time budget: results never depend on the machine's speed.
    # Measured on the simulated scenarios (full system, seed 0): one birth per frame changed
    # nothing; 3 lessons moved IDF1 by -0.08 (out-of-view), -0.06 (pan-convoy), 0.00
    # (occlusion) against no cap, but without a cap pan-convoy's 8 targets (with learning
    # already after the report, Pipeline.learn) overran 25 fps frames: p99 57-60 ms and 4-7
    # drops in 600 frames, against 27-45 ms and none with 3 (bench.latency).
    max_lessons_per_frame: int = 3
    max_births_per_frame: int = 1
    # A confirmed track that never had an "Object" frame has no model, so when it leaves the
    # view nothing can re-capture it and it comes back under a new ID. With a margin, such a
    # track whose last box is within that many px of the border when removed is born then,
    # from its last lone Resize or Near detection (one whole detection, though not an "Object"
    # hit), and kept as lost. None = off. On bench.ab's 44 clips it changes only busy (MOTA
    # summed +0.008, ID switches +2) at DetectConfig.split_min_ground_px 4; at 3, whose blobs
    # come and go more in tight queues, it brings pan-convoy seed 2's car 8 back under its old
    # ID after 2 s out of view (look-alike switches 1 -> 0; pan-convoy 6 -> 5 over 12 seeds).
    # Births from those detections while the track lives were worse (IDF1 summed 27.429 ->
    # 27.234, ID switches 457 -> 480: busy's merged blobs make poor models).
    birth_on_leaving_edge_px: float | None = 2.0

    def __post_init__(self) -> None:
        _require(self, "birth_on_leaving_edge_px", self.birth_on_leaving_edge_px is None
                 or (_finite(self.birth_on_leaving_edge_px) and self.birth_on_leaving_edge_px >= 0),
                 "a finite number >= 0 or None")
        _require(self, "min_var_frac", _finite(self.min_var_frac) and 0 <= self.min_var_frac <= 1, "in [0, 1]")
        _require(self, "seed", _int(self.seed) and self.seed >= 0, "an int >= 0")
        for name in ("max_lessons_per_frame", "max_births_per_frame"):
            _require(self, name, _int(getattr(self, name)) and getattr(self, name) >= 0, "an int >= 0 (0 = no limit)")

