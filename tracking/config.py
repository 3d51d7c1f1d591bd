"""Frozen, validated configs for the tracking stages.

Each parameter carries a one-line trade-off. Defaults follow PAPER.md (the paper, else the
authors' code) and were measured at 640x480; see the module that uses them for details.
Errors name the field, its value and the allowed range, so a bad TOML line is easy to find.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

__all__ = ["MotionConfig", "DetectConfig"]


def _finite(v: object) -> bool:
    """A real, finite number (not a bool): what most numeric config fields must be."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _int(v: object) -> bool:
    """An integer (not a bool)."""
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _require(obj: object, name: str, ok: bool, allowed: str) -> None:
    """Raise ``ValueError("Cls.field must be <allowed>, got <value>")`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{type(obj).__name__}.{name} must be {allowed}, got {getattr(obj, name)!r}")


def _positive(obj: object, *names: str) -> None:
    for n in names:
        _require(obj, n, getattr(obj, n) > 0, "> 0")


@dataclass(frozen=True, slots=True)
class MotionConfig:
    """Corners, LK and LMedS of the motion-compensation stage (paper §3)."""

    # FAST intensity threshold: lower finds corners on low-contrast cars, but adds noisy corners.
    fast_threshold: int = 10
    # Bucket side: smaller cells put more corners on small vehicles, but cost LK time.
    cell_px: int = 10
    # Corners whose structure tensor has λmin/λmax below this are edge-like (LK slides along
    # straight lines such as road edges): kept out of the fit and judged only across the edge.
    # Higher catches more sliding, but also blinds more vehicle corners to motion along an edge.
    min_corner_ratio: float = 0.1
    # Corners kept per cell (strongest first): more densifies textured areas, costs LK time.
    per_cell: int = 1
    # Cap on corners (best-per-cell first): bounds the worst-case time, thins coverage beyond it.
    max_features: int = 1000
    # Image area (px) max_features is for: a larger image gets the cap scaled by its area, the
    # same density of corners (3000 at 1280x720), a smaller one keeps max_features. None: the
    # same cap at any size. truck4 (1280x720) with 1000: 1 corner per 9 cells, none on its
    # truck's bland body, boxes on the cab (IoU ~0.4); bench.detect's coverage 45.7% -> 53.8%,
    # motion 19.8 -> 24.9 ms per frame there.
    max_features_area_px: int | None = 640 * 480
    # LK window: larger tolerates blur and larger residual motion, but smears object boundaries.
    lk_win_px: int = 9
    # LK pyramid levels above the base: more follows faster pans, but small cars vanish up top.
    lk_max_level: int = 3
    # Pyramid levels when seeded (prior or last frame's motion): the seed's error is all LK must
    # cover, so fewer levels save time; too few lose tracks when the seed is far off.
    lk_seeded_max_level: int = 2
    # LK iterations per level: more converges better on large motion, costs time.
    lk_max_iter: int = 10
    # Forward-backward bound: tighter rejects more bad tracks, but also real ones on blur.
    fb_max_px: float = 1.0
    # Check every track forward-backward. Off (default), LMedS is fitted on the forward tracks
    # and only those that could then be outliers (residual over k_sigma*min_sigma_px) are checked:
    # a bad track that fits the background is harmless, LMedS shrugs off the ~1% of bad ones,
    # and it spares most of the backward pass.
    fb_check_all: bool = False
    # Share of the forward tracks that may fail that check before the fit is redone the full way
    # (every track checked first, a seed that lost most corners tried against a plain pass):
    # in a fast pan or blur bad tracks are many and can lead LMedS astray. Lower falls back
    # more often (slower); higher trusts fits among more bad tracks.
    fb_refit_share: float = 0.05
    # Fewest corners to try at all: lower works on bland scenes, but LMedS gets unreliable.
    min_features: int = 20
    # Fewest surviving tracks (and LMedS inliers) for an estimate: as min_features.
    min_tracked: int = 12
    # Corners LMedS is fitted on (spread subset): fewer is faster, more steadies the median.
    lmeds_max_points: int = 500
    # Outlier factor k (residual > k*sigma): lower finds slower movers but more false blobs.
    k_sigma: float = 2.5
    # Floor on sigma: stops sub-pixel LK noise on a perfect fit from all becoming outliers.
    min_sigma_px: float = 0.3
    # Loosest fit accepted (sigma): higher keeps estimates in parallax scenes, and lost-LK garbage.
    max_sigma_px: float = 3.0
    # Estimate/prior disagreement bound (mean grid displacement): lower trusts telemetry more.
    prior_max_disagreement_px: float = 12.0
    # Share of tracks within the bound of a confident prior needed to veto: lower vetoes more.
    prior_min_support: float = 0.25

    def __post_init__(self) -> None:
        _positive(self, "fast_threshold", "cell_px", "per_cell", "max_features", "lk_max_iter",
                  "fb_max_px", "k_sigma", "prior_max_disagreement_px")
        _require(self, "max_features_area_px", self.max_features_area_px is None
                 or (isinstance(self.max_features_area_px, int) and self.max_features_area_px > 0), "an int > 0 or None")
        _require(self, "lk_win_px", self.lk_win_px >= 3 and self.lk_win_px % 2 == 1, "an odd int >= 3")
        _require(self, "lk_max_level", self.lk_max_level >= 0, ">= 0")
        _require(self, "lk_seeded_max_level", self.lk_seeded_max_level >= 0, ">= 0")
        _require(self, "min_features", self.min_features >= 5, ">= 5 (eq. 1 needs n > 4)")
        _require(self, "min_tracked", 5 <= self.min_tracked <= self.min_features,
                 f"in [5, min_features={self.min_features}]")
        _require(self, "min_sigma_px", self.min_sigma_px >= 0, ">= 0")
        _require(self, "max_sigma_px", self.max_sigma_px > self.min_sigma_px,
                 f"> min_sigma_px={self.min_sigma_px}")
        _require(self, "prior_min_support", 0 < self.prior_min_support <= 1, "in (0, 1]")
        _require(self, "fb_refit_share", 0 <= self.fb_refit_share <= 1, "in [0, 1]")
        _require(self, "min_corner_ratio", 0 <= self.min_corner_ratio < 1, "in [0, 1)")
        _require(self, "lmeds_max_points", self.lmeds_max_points >= self.min_tracked,
                 f">= min_tracked={self.min_tracked}")


@dataclass(frozen=True, slots=True)
class DetectConfig:
    """Outlier clustering, box filters and persistency (paper §3, authors' code).

    Measured deviations from the authors' code (``python -m bench.detect``, docs/benchmarks.md):
    eps 20 px instead of 30 with flow-weighted features, and min points 3 instead of 2.
    """

    # DBSCAN radius (in the position + weighted flow space): larger joins a car's sparse corners,
    # but merges neighbouring cars; 30 (authors' code) merged convoys 12 m apart seen from 100 m.
    eps_px: float = 20.0
    # DBSCAN min points (also the smallest cluster): higher drops noise, and tiny targets; two-
    # corner blobs covered under a third of their vehicle's silhouette, so 3 (authors' code: 2).
    min_points: int = 3
    # Weight of residual flow (px/frame) next to position: >0 splits close cars moving apart
    # (two cars passing at 1 px/frame each differ by 2 px/frame -> 30 at 15, beyond eps); higher
    # also splits one car whose corners' flow is noisy (LK error ~0.3 px -> 4.5 at 15).
    flow_weight: float = 15.0
    # With the frame's image-to-ground mapping (telemetry with a position), two corners are DBSCAN
    # neighbours only if also within this distance on the ground (m); None: image only. eps_px
    # is sized by the corner spacing (10 px cells), which is in px, so it stays; but where the
    # view is far (an oblique view's top, a high flight) 20 px spans 5-10 m and joins cars a car
    # length apart. Never widens eps_px (4.5 m is 20 px at 4.4 px/m; occlusion's near lanes,
    # 5-9 px/m, keep theirs). Off: at 4.5 detection gains everywhere (bench.detect's matching,
    # seeds 0-1: pan-convoy P/R 0.961/0.868 -> 0.970/0.894, busy 0.769/0.566 -> 0.791/0.570,
    # orbit R 0.689 -> 0.698, the others equal), but the tracker tuned to today's blobs loses
    # on orbit (MOTA summed over 4 seeds 1.892 -> 1.793) and swaps convoy look-alikes on
    # pan-convoy seeds 0 and 2 (0 -> 1 and 3) while gaining on busy (1.590 -> 1.795).
    ground_eps_m: float | None = None
    # Padding around the members' bounding box: corners sit inside the object's outline.
    pad_px: float = 2.0
    # Grow boxes to the motion-compensated difference around them: matches silhouettes, not
    # corner hulls, but can reach into a touching neighbour.
    refine: bool = True
    # Refine only blobs with at most this many corners: sparse hulls are the ones that fall
    # short of the silhouette; dense ones already cover it, and each refinement costs ~0.1 ms.
    refine_max_points: int = 4
    # Blobs moving at least this fast (px/frame) get the box of their difference silhouette and
    # their corners, however many corners: the hull's pad is not kept and the box may shrink.
    # Slower ones show only edge strips in the difference, so they keep the hull (grown when
    # sparse). Detections' median IoU with the truth (matched at >= 0.3, first 300 frames, seed
    # 0), inf -> 1.5: pan-convoy 0.57 -> 0.67, out-of-view 0.55 -> 0.65, occlusion 0.71 -> 0.81,
    # orbit 0.51 -> 0.55, busy 0.51 unchanged (its cars move 0.5-1.5 px/frame, where fitting
    # loses: fitted at 1-1.5 px/frame its blobs' median would be 0.41 against 0.50). Full
    # system, seeds 0 / 1,
    # inf -> 1.5: MOTA pan-convoy 0.41 -> 0.66 / 0.52 -> 0.73, out-of-view 0.63 -> 0.87 /
    # 0.61 -> 0.63, orbit -0.25 -> -0.27 / -0.07 -> 0.07, occlusion 0.12 -> 0.10 / -0.03 ->
    # 0.01, busy about unchanged; egtest01 IoU 0.64 unchanged. inf: never.
    refine_fit_speed_px: float = 1.5
    # A slower blob is differenced against an older frame, far enough back (up to this many
    # frames) for it to have moved refine_fit_speed_px, and fitted when it has: a car at
    # 1 px/frame shows 1 px strips against the last frame, mostly lost to the misregistration
    # allowance, but its silhouette against the one before. 1: the last frame only.
    # Detections' median IoU with the truth (as above), 1 -> 3: busy 0.51 -> 0.58, orbit 0.55
    # -> 0.64, out-of-view 0.65 -> 0.66, pan-convoy and occlusion unchanged. Full system (with
    # TrackerConfig.search_exclusive_iou, which it needed on egtest01), seeds 0 / 1, 1 -> 3:
    # MOTA busy -0.11 -> 0.12 / -0.28 -> 0.02, orbit -0.17 -> 0.11 / 0.07 -> 0.36, occlusion
    # 0.12 -> 0.15 / 0.02 -> 0.05, out-of-view 0.87 -> 0.85 / 0.79 -> 0.81, pan-convoy about
    # unchanged; ten runs MOTA summed 2.66 -> 3.80, IDF1 5.19 -> 5.69; egtest01 unchanged
    # (recall 1.00, IoU 0.64), truck4 IoU 0.42 -> 0.39. 2 gives about the same. Each frame
    # kept is 0.3 MB at 640x480; bench.detect's detection stage, busy 8.6 -> 12.4 ms/frame
    # median (its ~30 slow cars are refined now), the other scenarios within 0.7 ms.
    refine_max_baseline: int = 3
    # Search margin beyond the hull (plus half its size): larger finds bland vehicles' ends.
    refine_margin_px: float = 4.0
    # Smallest grey-level change that counts as motion: lower grows into noise and parallax.
    refine_diff_min: float = 20.0
    # Misregistration (px) forgiven at edges: the threshold rises by this times the gradient.
    refine_misreg_px: float = 1.0
    # Leave moving cast shadows out of boxes (corners on them, and their difference pixels when
    # refining): boxes fit the vehicle, not vehicle plus shadow (out-of-view median width 1.58 ->
    # 1.21 x the truth), but a dark vehicle over bland ground that looks like darkened ground
    # can lose corners. Costs (bench.detect) 0.4-1.0 ms/frame, ~3.8 in busy (32 cars). Full
    # system on bench.track's clips, seeds 0 / 1, off -> on: MOTA out-of-view 0.27 -> 0.50 /
    # 0.22 -> 0.60, orbit -0.41 -> -0.18 / -0.28 -> 0.00; IDF1 orbit 0.29 -> 0.36 / 0.35 ->
    # 0.43, out-of-view 0.65 -> 0.61 / 0.63 -> 0.69, pan-convoy 0.62 -> 0.58 / 0.69 -> 0.71,
    # occlusion 0.29 -> 0.30 / 0.30 -> 0.28 (the falls are single claims going either way);
    # egtest01 IoU 0.65 -> 0.64, truck4 recall 0.13 -> 0.27.
    shadow: bool = True
    # Darkest gain a shadow applies to the ground (a leaving one brightens by the inverse):
    # lower admits deeper shadows, and dark vehicles arriving over bright ground.
    shadow_gain_min: float = 0.35
    # Lightest gain called a shadow: higher admits faint shadows, and mere noise or glare.
    shadow_gain_max: float = 0.8
    # Window (odd, px) whose changed pixels are compared: larger judges texture more surely, but
    # mixes a vehicle's edge into its shadow's window.
    shadow_win_px: int = 7
    # Correlation of the changed pixels before and after needed to call them a shadow (texture
    # kept): lower removes more shadow, and more of vehicles over similar-looking ground.
    shadow_ncc_min: float = 0.7
    # How much worse (residual ratio) a gain may explain a window's change than a shift and still
    # be a shadow: higher removes more shadow edges (themselves shifts), and more of blurred
    # dark vehicle parts moving less than their blur (egtest01 coverage 87.5% at 1, 82% at inf).
    shadow_gain_vs_shift: float = 4.0
    # Join the fragments of one bland vehicle: a uniform roof (a black car, a truck's box) has
    # corners only at its ends, so DBSCAN sees two clusters, or a cluster and a few stray
    # corners. A cluster and a fragment (another cluster or unclustered corners) are joined
    # when they move alike, lie along that motion (a vehicle drives along its length), are
    # close, and the gap between them is unlike the ground beyond either end (a convoy's cars
    # have road between them; a black car's ends have its roof). Off: fragments stay apart.
    merge_fragments: bool = True
    # Widest gap (px) between the fragments joined: larger joins longer trucks, and more
    # separate vehicles whose gap happens to differ from the ground.
    merge_max_gap_px: float = 60.0
    # Residual flows (px/frame) this close, plus merge_flow_rel x the speed, are one rigid
    # motion: larger tolerates LK noise on bland ends, and joins vehicles at similar speeds.
    merge_flow_tol_px: float = 0.6
    # The share of the speed added to that tolerance: fast vehicles' flows are noisier.
    merge_flow_rel: float = 0.2
    # Grey levels by which (nearly) every gap pixel must differ, the same way, from the median of
    # the ground beyond each end: lower joins vehicles close to the road's shade (the red van of
    # out-of-view is 18 darker), higher keeps convoys apart more surely.
    merge_min_contrast: float = 15.0
    # Split a cluster that holds several vehicles: DBSCAN chains a convoy's cars, or cars side by
    # side, when their corners are nearer than eps_px across the road between them. A cluster is
    # cut where its corners' spanning tree crosses a gap that is ground from side to side (like
    # the ground beyond either side), leaving at least min_points corners a side; corners on
    # moving shadows are left out of the judgement. Detection precision / recall (first 300
    # frames, seeds 0 / 1), off -> on: pan-convoy 0.95 / 0.86 -> 0.96 / 0.87 and 0.97 / 0.87
    # -> 0.97 / 0.89, occlusion 0.75 / 0.61 -> 0.77 / 0.65 and 0.74 / 0.64 -> 0.75 / 0.64,
    # busy 0.77 / 0.56 -> 0.77 / 0.56 and 0.78 / 0.54 -> 0.79 / 0.55, orbit precision 0.752 ->
    # 0.743 (seed 0: phantoms cut in two), out-of-view unchanged; egtest01 coverage and truck4
    # unchanged. Full system, seeds 0-3, MOTA summed: pan-convoy 2.70 -> 2.99 (look-alike ID
    # switches 18 -> 12), occlusion 0.17 -> 0.02 (a grey car cut from its neighbour keeps a box
    # without its shaded side, which the shadow test takes for road, and its track follows
    # it), orbit 0.85 -> 0.78, busy and out-of-view about unchanged. Costs ~2.5 ms/frame in
    # occlusion and busy (a spanning tree per cluster of 6+ corners whose projections on the
    # motion or across it show a gap). Off: clusters stay as DBSCAN and merge_fragments left them.
    split_convoys: bool = True
    # Shortest link between corners that may be cut: within one vehicle corners lie closer.
    split_min_gap_px: float = 8.0
    # Shortest stretch of ground that parts two vehicles: shorter splits vehicles at a window
    # or a roof of the road's shade, longer keeps tight queues merged. 3 against 4, full system
    # over 44 clips (bench.ab's default set, with LearningConfig.birth_on_leaving_edge_px):
    # IDF1 summed 27.429 -> 27.626, ID switches 457 -> 441, look-alike switches 352 -> 337
    # (occlusion 99 -> 89, pan-convoy 8 -> 5), MOTA 22.258 -> 22.244 (pan-convoy +0.11,
    # occlusion -0.12: seeds 4, 5, 9 lose 0.03-0.06); vision-only P / R at IoU 0.5 on seed 0:
    # busy 0.541 / 0.413 -> 0.543 / 0.416, pan-convoy 0.862 / 0.766 -> 0.864 / 0.772.
    split_min_ground_px: float = 3.0
    # Ground-like: within this share of the ground's grey level (relative, so a car's body a few
    # levels off the road in dim light is still a car). Higher splits more vehicles whose body
    # is near the road's shade, lower keeps more convoys over textured road merged; 0.16 is the
    # loosest that kept egtest01's target whole (at 0.20 its car was cut in two, coverage 88.5
    # -> 87.8 %; pan-convoy recall 0.87 / 0.89 -> 0.87 / 0.91, occlusion 0.65 / 0.65 -> 0.66
    # / 0.67); at 0.30 occlusion's cars are cut (precision 0.77 -> 0.73).
    split_ground_tol: float = 0.16
    # Split a cluster whose corners' residual flows form two rigid motions: cars side by side,
    # or one hiding part of its neighbour seen obliquely, overlap in the image with no ground
    # between them but drive at their own speeds (occlusion: lanes at 9, 11 and 12.5 m/s, 0.5-0.9
    # px/frame apart; each car's corners within ~0.2 px of its flow). The flows are projected on
    # their main direction of variation and split where the two groups' means lie furthest
    # apart for their sizes (Otsu's criterion); the split is kept when the means differ by
    # split_flow_min_px and by split_flow_ratio times the spread within the groups, with at
    # least split_flow_min_points corners a side. Corners on a car's outline track a mix of car
    # and road, so a small car's flows can part into such groups too (out-of-view's 11x26 px
    # cars, 6-8 corners, groups 0.4-1.0 px apart): the side minimum is what keeps those whole.
    # Detection precision / recall (first 300 frames, seeds 0 / 1), off -> on: occlusion 0.77 /
    # 0.65 -> 0.82 / 0.73 and 0.75 / 0.64 -> 0.78 / 0.68, busy 0.77 / 0.56 -> 0.78 / 0.58 and
    # 0.79 / 0.55 -> 0.79 / 0.55, the others within 0.003 (3 corners a side: out-of-view 0.98
    # / 0.93 -> 0.96 / 0.91). Full system, seeds 0-3, MOTA / IDF1 summed over the 20 runs: 8.77
    # / 11.60 -> 8.92 / 11.64 (occlusion +0.23 / +0.05; pan-convoy seed 3 -0.05, orbit -0.02),
    # but occlusion's look-alike ID switches 30 -> 54: vehicles a merged blob had hidden are
    # tracked now, and their tracks swap where the split fails for some frames. Looser (0.3 /
    # 3.0): 8.04 / 11.14; stricter (0.5 / 5.0): busy up, occlusion down, 8.25 / 11.47 (before
    # scan restorations were hidden until confirmed). None: off.
    split_flow_min_px: float | None = 0.4
    # Separation needed, in within-group standard deviations: lower splits more pairs, and
    # more single vehicles whose outline corners lag.
    split_flow_ratio: float = 4.0
    # Fewest corners on either side of a flow split: lower splits small cars with lagging outlines.
    split_flow_min_points: int = 5
    # Drop a cluster when at least this share of its corners may be sliding along an edge
    # (λmin/λmax below aperture_corner_ratio, the cluster's motion within acos(aperture_max_cos)
    # of the edge): the ends of lane dashes and thin lines, where LK slides along the line and
    # the slide looks like motion (the aperture problem, beyond what MotionConfig.min_corner_ratio
    # catches; raising that instead blinds vehicles' corners too: orbit recall 0.66 -> 0.60 at
    # 0.2). A vehicle moving along its length has corners on its ends too, whose edges cross the
    # motion. Lower drops more phantoms and more vehicles seen mostly by their long sides.
    # Detection (first 300 frames, seeds 0 / 1), off -> on: orbit precision 0.74 / 0.85 -> 0.83
    # / 0.86, recall 0.66 / 0.77 -> 0.64 / 0.77; the other scenarios within 0.006. Full system,
    # seeds 0-3, MOTA summed: orbit 0.79 -> 1.44, busy 0.22 -> 0.28, occlusion 0.04 -> 0.08,
    # pan-convoy and out-of-view unchanged. None: off.
    aperture_share: float | None = 0.9
    # Largest λmin/λmax of a corner that may slide: higher counts more of a vehicle's corners.
    # Full system, seeds 0-3, MOTA summed over the 20 runs at 0.35 / 0.45 / 0.5: 7.98 / 8.20 /
    # 8.09 (orbit 1.37 / 1.52 / 1.44), truck4 recall 0.27 / 0.27 / 0.18 (at 0.5 its truck, seen
    # by its long sides, lost detections); detection within 0.005 of 0.5's on orbit and busy.
    aperture_corner_ratio: float = 0.45
    # Largest |cos| between the motion and a sliding corner's edge normal (0.5: within 60° of the
    # edge's direction): higher counts corners the motion crosses at a steeper angle.
    aperture_max_cos: float = 0.5
    # Drop boxes this close to the border: avoids half-visible targets and edge LK errors.
    border_margin_px: float = 10.0
    # Narrowest box side kept: lower keeps smaller targets, and more two-point noise.
    min_size_px: float = 5.0
    # Largest box side kept: higher keeps big vehicles, and blobs from parallax or bad fits.
    max_size_px: float = 150.0
    # Hits within the window to confirm: higher rejects more flukes, but confirms later.
    confirm_hits: int = 4
    # Window (frames) for the hit count: longer tolerates gaps in detection.
    window_frames: int = 6
    # Consecutive misses before a candidate is dropped: more bridges gaps, keeps ghosts longer.
    max_misses: int = 3
    # Report confirmed candidates at their carried box while briefly missed: bridges one-frame
    # dropouts, at the price of a ghost for up to max_misses - 1 frames after a target stops.
    coast: bool = True
    # Carry a candidate by its own residual flow (the median of its last three blobs': one bad
    # frame pair does not send it off ahead) as well as by the homography: it was seen because
    # it moves. Without, a car the detector briefly misses is reported where the ground under
    # it went (occlusion seed 1, frames 595-596: 3 px a frame behind a car driving into a
    # tree's shade), and the track it corrects learns to slow down.
    carry_flow: bool = True
    # Largest centre distance for a candidate to match (after carrying by H): vs. mix-ups.
    match_dist_px: float = 20.0

    def __post_init__(self) -> None:
        _positive(self, "eps_px", "min_size_px", "confirm_hits", "max_misses", "match_dist_px")
        _require(self, "min_points", self.min_points >= 1, ">= 1")
        _require(self, "refine_max_points", self.refine_max_points >= 0, ">= 0")
        _require(self, "refine_max_baseline", type(self.refine_max_baseline) is int and self.refine_max_baseline >= 1,
                 "an int >= 1")
        for n in ("flow_weight", "pad_px", "border_margin_px", "refine_margin_px", "refine_diff_min", "refine_misreg_px",
                  "refine_fit_speed_px"):
            _require(self, n, getattr(self, n) >= 0, ">= 0")
        _require(self, "ground_eps_m", self.ground_eps_m is None or (
            isinstance(self.ground_eps_m, numbers.Real) and math.isfinite(self.ground_eps_m)
            and self.ground_eps_m > 0), "None or a finite number > 0")
        _require(self, "merge_fragments", isinstance(self.merge_fragments, bool), "a bool")
        _require(self, "split_convoys", isinstance(self.split_convoys, bool), "a bool")
        for n in ("split_min_gap_px", "split_min_ground_px", "split_ground_tol"):
            _require(self, n, isinstance(getattr(self, n), numbers.Real) and math.isfinite(getattr(self, n))
                     and getattr(self, n) > 0, "a finite number > 0")
        _require(self, "split_flow_min_px", self.split_flow_min_px is None or (
            isinstance(self.split_flow_min_px, numbers.Real) and math.isfinite(self.split_flow_min_px)
            and self.split_flow_min_px > 0), "None or a finite number > 0")
        _require(self, "split_flow_ratio", isinstance(self.split_flow_ratio, numbers.Real)
                 and math.isfinite(self.split_flow_ratio) and self.split_flow_ratio >= 0, "a finite number >= 0")
        _require(self, "split_flow_min_points", _int(self.split_flow_min_points) and self.split_flow_min_points >= 1,
                 "an int >= 1")
        for n in ("merge_max_gap_px", "merge_flow_tol_px", "merge_flow_rel", "merge_min_contrast"):
            _require(self, n, isinstance(getattr(self, n), numbers.Real) and math.isfinite(getattr(self, n)) and getattr(self, n) >= 0, "a finite number >= 0")
        def share(v: object) -> bool:
            return isinstance(v, numbers.Real) and not isinstance(v, bool) and 0 < v <= 1

        _require(self, "aperture_share", self.aperture_share is None or share(self.aperture_share), "None or in (0, 1]")
        for n in ("aperture_corner_ratio", "aperture_max_cos"):
            _require(self, n, share(getattr(self, n)), "in (0, 1]")
        _require(self, "shadow_gain_min", 0 < self.shadow_gain_min < 1, "in (0, 1)")
        _require(self, "shadow_gain_max", self.shadow_gain_min <= self.shadow_gain_max < 1,
                 f"in [shadow_gain_min={self.shadow_gain_min}, 1)")
        _require(self, "shadow_win_px", _int(self.shadow_win_px) and self.shadow_win_px >= 3
                 and self.shadow_win_px % 2 == 1, "an odd int >= 3")
        _require(self, "shadow_gain_vs_shift", self.shadow_gain_vs_shift > 0, "> 0")
        _require(self, "shadow_ncc_min", -1 <= self.shadow_ncc_min <= 1, "in [-1, 1]")
        _require(self, "max_size_px", self.max_size_px >= self.min_size_px,
                 f">= min_size_px={self.min_size_px}")
        _require(self, "window_frames", self.window_frames >= self.confirm_hits,
                 f">= confirm_hits={self.confirm_hits}")
