"""Frozen, validated configs for association, the Kalman model and the track lifecycle.

Same conventions as ``tracking/config.py`` (kept apart so the two can be tuned independently):
each parameter carries a one-line trade-off, defaults follow PAPER.md §4 (the paper, else the
authors' code), and errors name the field, its value and the allowed range.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tracking.config import _finite, _require

__all__ = ["AssociationConfig", "KalmanConfig", "TrackerConfig"]


@dataclass(frozen=True, slots=True)
class AssociationConfig:
    """Overlap-rate flags (Algorithm 1) and how conflicts between them are resolved."""

    # TH on R_D and R_T (authors' code 0.7): higher demands tighter boxes for "Object", so a
    # jittery blob or a lagging prediction drops the track into coasting more often.
    overlap_th: float = 0.7
    # A lone Split or Merge pair (nothing else claims either box) corrects the track as a size
    # change: keeps targets whose blob grows or shrinks; False is Algorithm 1 (predict only).
    lone_as_resize: bool = True
    # ... but only while the areas differ by at most this factor: a blob three times the
    # track's is two cars merged (convoys passing in adjacent lanes), not one that grew; the
    # track then coasts and searches as for any Merge. inf: any size change is a resize.
    resize_max_area_ratio: float = 2.5
    # The bound for a lone Split (the only blob lies inside a larger track): looser, since a
    # track far larger than its only blob is mostly what is left of an earlier merge, which a
    # Split (centroid only) never shrinks back; lower keeps a track's size when only part of its
    # car is detected. 6 against 2.5 (bench.track's seed-0 clips, full system): out-of-view
    # IDF1 0.43 -> 0.56, pan-convoy MOTA 0.28 -> 0.37, occlusion MOTA +0.03; egtest01 IoU -0.005.
    split_resize_max_area_ratio: float = 6.0
    # Weak overlaps (both ratios < TH, boxes touching) block births: avoids duplicating a
    # mislocalised track, but a new car passing close to a track is born later. False = paper.
    weak_blocks_birth: bool = False
    # Centre distance, in track sizes, within which a track no rule matched takes the nearest
    # new detection (0 = Algorithm 1): higher keeps IDs through prediction drift, but risks
    # handing a track to a neighbouring car.
    near_gate: float = 2.0
    # A track inside a blob it has no right to (Merge) may still take a fragment of its own
    # (step 4) or a near new detection (step 5) instead of coasting. False: Merge goes first,
    # and the car's own detection beside a stale merged blob is born as a second track (or
    # claimed by a lost look-alike). True over 20 simulated runs (bench.pntrack's 5 scenarios x
    # seeds 0-3, full system): MOTA sum 8.92 -> 8.97, IDF1 11.64 -> 11.82.
    merge_takes_own: bool = True
    # ... but a near detection clear of the blob the track lies in only if it lies ahead of
    # the track along its travel: in a convoy the car behind is often the nearest other
    # detection of a car whose blob merged with the next one's (pan-convoy seeds 1 and 2:
    # look-alikes swapped IDs so), while a car that drove on out of a blob that held its track
    # back, or out from under an occluder, is ahead. False: any near detection within the gate.
    # True over bench.track's 20 clips (5 scenarios x seeds 0-3, full system): pan-convoy
    # look-alike switches 3,2,2,1 -> 3,0,0,1, IDF1 sum 12.95 -> 13.00, ID switches 231 -> 225,
    # MOTA sum 10.84 -> 10.68 (occlusion seed 2 0.27 -> 0.15: a pile-up of three look-alikes
    # and a truck that takes another course from a refused jump on); 8 more clips (occlusion
    # and pan-convoy, seeds 4-7): all but one identical. Heading: TrackerConfig's travel velocity.
    merge_near_ahead: bool = True
    # ... and a near detection inside that blob only if it lies no more than this many track
    # sizes behind the track along its travel (None: any inside the blob): the blob's far end
    # behind the car is the car behind (pan-convoy seed 9, frame 119: a car's track held in a
    # blob of it and the car behind took that car's own detection at the blob's rear end, 1.8
    # sizes behind, and the two swapped). 44 clips (out-of-view and orbit seeds 0-3, busy 0-7,
    # occlusion 0-15, pan-convoy 0-11; full system): look-alike switches 361 -> 357
    # (pan-convoy 15 -> 13), ID switches 466 -> 462, MOTA and IDF1 sums unchanged to 0.001.
    merge_near_behind_max_boxes: float | None = 0.5

    def __post_init__(self) -> None:
        _require(self, "overlap_th", _finite(self.overlap_th) and 0 < self.overlap_th < 1, "in (0, 1)")
        _require(self, "resize_max_area_ratio", isinstance(self.resize_max_area_ratio, (int, float))
                 and not isinstance(self.resize_max_area_ratio, bool) and self.resize_max_area_ratio >= 1,
                 "a number >= 1 (inf: no limit)")
        _require(self, "split_resize_max_area_ratio", isinstance(self.split_resize_max_area_ratio, (int, float))
                 and not isinstance(self.split_resize_max_area_ratio, bool) and self.split_resize_max_area_ratio >= 1,
                 "a number >= 1 (inf: no limit)")
        _require(self, "near_gate", _finite(self.near_gate) and self.near_gate >= 0, "a finite number >= 0")
        _require(self, "merge_near_ahead", isinstance(self.merge_near_ahead, bool), "a bool")
        _require(self, "merge_near_behind_max_boxes", self.merge_near_behind_max_boxes is None or (
            _finite(self.merge_near_behind_max_boxes) and self.merge_near_behind_max_boxes >= 0), "None or a finite number >= 0")


@dataclass(frozen=True, slots=True)
class KalmanConfig:
    """Constant-velocity centroid filter (paper §4.2); variances are in the paper's units.

    The paper's filter steps once per frame with variances 0.5 in px and px/frame. Here the
    state is px and px/s and the model is built from the real dt: each variance is the amount
    added per ``noise_period_s`` (one paper frame), see ``tracking.kalman.process_noise``.
    """

    # Process variance per period (paper 0.5, px^2 and (px/frame)^2): higher follows turns and
    # camera-compensation errors faster, lower smooths detection jitter more.
    process_var: float = 0.5
    # Measurement variance of a detection centroid (paper 0.5 px^2): higher trusts the
    # prediction over the blob, which lags manoeuvres but rides out fragmented blobs.
    measurement_var_px2: float = 0.5
    # Initial variance of position and velocity (paper 0): 0 trusts the zero initial velocity
    # completely, so fast targets are learnt late; large values converge in two corrections.
    initial_var: float = 0.0
    # Time the variances refer to (one frame of the 30 fps VIVID videos): changes the units,
    # not the behaviour at that frame rate.
    noise_period_s: float = 1.0 / 30.0
    # Weight of a measured box size in the exponential smoothing of w, h: higher follows real
    # size changes faster, lower rides out DBSCAN boxes that change with the corners found.
    # Those boxes jitter by 1-2 px per edge on a 19x11 px car (most published false positives
    # are such misfits on a real vehicle), while a car's size in the image changes slowly.
    # bench.track's clips, seeds 0-3 (20 runs), 0.3 -> 0.15 -> 0.1: full system MOTA summed
    # 10.05 -> 10.31 -> 10.36, IDF1 12.44 -> 12.57 -> 12.45, look-alike ID switches 219 -> 189
    # -> 191; MTD (0.3 -> 0.15) MOTA 9.07 -> 9.35, IDF1 9.22 -> 9.32, switches 269 -> 230.
    size_alpha: float = 0.15
    # Variance ((px/frame)^2 per period) of a detection's mean residual flow taken as a measure
    # of the target's velocity beside its centroid: a blob's centroid moves with the part of the
    # vehicle seen (entering an occluder, fragments, a merged neighbour), its corners' flow with
    # the vehicle; on the centroid alone a car driving under a tree stood still and its coasting
    # track drifted back with the ground. Lower trusts the flow more. None: centroid only (the
    # paper's filter). Full system, bench.track's clips, seeds 0-3 (20 runs), None -> 0.25 ->
    # 0.05: MOTA summed 8.96 -> 9.38 -> 9.47, IDF1 11.82 -> 12.10 -> 12.27, look-alike ID
    # switches 273 -> 231 -> 212 (busy 221 -> 177 -> 160); egtest01 IoU 0.637 -> 0.639, truck4
    # recall 0.15 -> 0.27 (0.05).
    flow_var: float | None = 0.05

    def __post_init__(self) -> None:
        for n in ("process_var", "measurement_var_px2", "noise_period_s"):
            _require(self, n, _finite(getattr(self, n)) and getattr(self, n) > 0, "a finite number > 0")
        _require(self, "flow_var", self.flow_var is None or (_finite(self.flow_var) and self.flow_var > 0),
                 "None or a finite number > 0")
        _require(self, "initial_var", _finite(self.initial_var) and self.initial_var >= 0, "a finite number >= 0")
        _require(self, "size_alpha", _finite(self.size_alpha) and 0 < self.size_alpha <= 1, "in (0, 1]")


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    """Track lifecycle: tentative -> confirmed -> coasting -> removed."""

    # Object corrections needed to confirm (birth counts as one): higher rejects association
    # flukes, but confirms later (the blobs already passed detect's persistency filter).
    confirm_hits: int = 2
    # Frames a tentative track has to collect them; it is removed if it fails: longer
    # tolerates gaps, keeps ghosts alive longer.
    window_frames: int = 3
    # Longest coast (seconds, real time): longer bridges occlusions, but a Kalman-only
    # prediction drifts and blocks births where it wanders.
    max_coast_s: float = 1.0
    # Longest time a track may live on search results alone (the P-N cascade, median flow)
    # without a motion detection: longer follows a stopped car further (it is lost, not
    # forgotten, and a new detection re-claims its ID), shorter ends sooner the false tracks
    # the cascade keeps finding on static texture (roof edges with parallax).
    max_undetected_s: float = 3.0
    # ... and a track whose last share_window_frames frames had a detection in fewer than
    # min_detected_share of them is removed (lost) too: a real car is detected most of the
    # time it moves, while a patch of roof the parallax flags now and then lives on searches
    # between its rare detections (orbit). Established tracks (established_share) are not
    # judged. 0 disables.
    min_detected_share: float = 0.15
    share_window_frames: int = 50
    # A younger track is judged over the frames it has once it has this many. Fewer ends
    # lane-mark phantoms sooner (orbit, 20 frames: full-system MOTA +0.08-0.11 on seeds 0 and
    # 1), but a real target detected in bursts goes with them: egtest01's car is detected for
    # 3 frames, then not for 19, and at 20 it was dropped (recall: full 1.00 -> 0.01, MTD 0.73 -> 0.01).
    # A restored track (a lost target claimed or re-found by a scan) always waits for the
    # whole window: it restarts its history as it re-enters the view, rarely detected at
    # first (out-of-view, 20 frames without this exemption: IDF1 0.79 -> 0.49). None: the
    # whole window, for every track.
    share_min_frames: int | None = None
    # A track the share rule removes while it lies inside a blob shared with another car
    # (Merge) is lost, its model kept for a claim, rather than dropped: two cars moving
    # together with touching boxes are one blob for seconds (occlusion's queue at the
    # junction) while the cascade follows each. 20 simulated runs (5 scenarios x seeds 0-3,
    # full system): occlusion's look-alike ID switches 50 -> 40, MOTA sum 8.970 -> 8.961,
    # IDF1 11.820 -> 11.822. False: dropped like a phantom.
    share_lost_in_merge: bool = True
    # A track motion detections measured in at least this share of its frames since birth is
    # established, no phantom: the share rule does not judge it (max_undetected_s still ends
    # it), and when it ends it is lost (its model kept for a claim), not dropped. Occlusion's
    # cars, followed by the search every frame after they stopped or went behind the near
    # lane's cars, were ended and dropped like phantoms, then came back under new IDs. Full
    # system, bench.track's 20 clips plus occlusion and pan-convoy seeds 4-7 (28 runs), None ->
    # 0.5: IDF1 summed 18.20 -> 18.63, ID switches 271 -> 235, look-alike switches 211 -> 183
    # (occlusion 64 -> 54, busy 140 -> 122), MOTA 15.03 -> 14.98. Only lost instead of dropped,
    # still judged: 0.3 / 0.5 / 0.7 gave IDF1 18.53 / 18.57 / 18.40, look-alike switches 199 /
    # 194 / 205; lost also when the duplicate rule drops it: look-alike switches 201 (kept
    # slivers' models claimed the look-alike beside them). None: every track judged and dropped.
    established_share: float | None = 0.5
    # A lost target the full-frame scan restored is on probation until a motion detection
    # measures it: if none does within this time, the restoration was a chance match and the
    # track is removed back to the lost targets (where it had been, model kept), not dropped.
    # Longer lets a restored car that stands still live on searches; 0 disables the probation.
    restore_probation_s: float = 1.0
    # For this many frames after a lost target is restored, while its box is at most
    # 1/restored_fragment_ratio of the area it had when lost (it came back through a fragment
    # of its car), a lone blob around it is judged a resize against that area, not its box's:
    # out-of-view seed 2, frame 545, car 2 came back turned round and was claimed from an 8x18
    # fragment; the whole car's blob (26x27) was then 4.9 times its box, a Merge, and its
    # model's search kept it at 8x18 for 13 frames: re-captured (IoU >= 0.3 under its old ID)
    # 17 frames after its return, 9 with this rule. 10 and 2 against 0 (44 clips: bench.track's
    # five scenarios over 4-16 seeds, full system): MOTA summed 21.98 -> 22.21, IDF1 27.20 ->
    # 27.33, re-captured within 15 frames 274 -> 276 (out-of-view 15 -> 16 of 16), but
    # look-alike switches 354 -> 361 (occlusion 92 -> 98).
    # That area judging its blobs for all 10 frames once it came back as a fragment (not only
    # while its box still is one): IDF1 27.20, look-alike switches 365. 0 disables.
    restored_resize_frames: int = 10
    restored_fragment_ratio: float = 2.0
    # Longest coast in frames (whichever limit comes first): bounds work at high frame rates.
    max_coast_frames: int = 30
    # Frames in a row a coasting track's search may look and miss before the track is unseen
    # (not published): the paper's single-target recall ends at the first frame without the
    # target's box, and a search misses a car now and then for a frame or two (egtest01, full
    # system, frames 1799-1801 with contain_resize: recall 1.00 -> 0.988 with 0, 0.989 with 2,
    # 1.00 with 3). Higher shows more predictions the model rejects: bench.track's clips, seeds
    # 0-3, full system, 0 -> 3: MOTA summed 10.87 -> 10.73, IDF1 12.84 -> 12.81.
    unseen_grace_frames: int = 3
    # A coasting track whose centroid is this far outside the image is removed: larger keeps
    # tracks grazing the edge (re-entry keeps the ID), smaller frees the ones that left.
    exit_margin_px: float = 0.0
    # Weight of each new velocity in a track's travel velocity (see ``Track.travel_velocity_px_s``),
    # updated only when a detection measures the whole box (a plain mean of the first 1/alpha):
    # smaller averages over more frames (the filter's velocity jumps with every box), larger
    # follows turns sooner. Out-of-view, seed 1: a returning car's carried position 6.2 -> 0.7
    # box lengths off after 3.5 s unseen, against the filter's velocity.
    travel_alpha: float = 0.1
    # A detection moving more than this many degrees away from a track's travel velocity (both
    # at least heading_min_speed_px px/frame) does not measure it: a look-alike driving the
    # other way through it (convoys passing); the track searches or coasts instead. Tentative
    # tracks have no travel velocity yet. 180: never judged. Full system, bench.track's clips,
    # seeds 0 / 1, 180 -> 90: look-alike ID switches pan-convoy 7 -> 6 / 5 -> 5, occlusion
    # 10 -> 7 / 7 -> 7, busy 51 -> 47 / 52 -> 51; MOTA summed over the ten runs 2.43 -> 2.50,
    # IDF1 4.85 -> 4.87 (orbit seed 1 IDF1 0.42 -> 0.39 the largest fall); egtest01, truck4
    # unchanged.
    max_heading_deg: float = 90.0
    heading_min_speed_px: float = 1.0
    # A fragment the track falls back on (a Split's best part, or a near blob far smaller or
    # larger than it, with no search result) moves the track only as far as its box must go to
    # hold the fragment (or to lie within the larger blob), size kept; off, the track's centre
    # is corrected to the fragment's. egtest01, MTD: a 7x10 px part of the 39x26 px car pulled
    # the track off it for 5 frames (recall 0.73 -> 1.00 with it on, mean IoU 0.59 -> 0.63).
    contain_fragments: bool = True
    # A lone resized blob (Resize: a Split or Merge nothing else claims) sets the size's new
    # smoothed value, and the centre moves only as far as a box of that size must to hold the
    # blob (or to lie within the larger blob); off, the centre is corrected to the blob's while
    # the size follows it only by size_alpha. bench.track's clips, seeds 0-3 (20 runs, full
    # system): MOTA summed 10.31 -> 10.87, IDF1 12.57 -> 12.84, look-alike ID switches 189 ->
    # 181 (busy 146 -> 138, occlusion 36 -> 30, but pan-convoy 7 -> 13: re-captures among its
    # eight identical cars after a pan away come out in another order). Only the shrinking
    # (Split) case: MOTA 10.33; only the growing (Merge) case: 10.54.
    contain_resize: bool = True
    # A lone resized blob shorter, along the track's travel, than this share of the track's
    # length, and with its rear at the track's rear, is most likely the car going behind
    # something (a bridge, a tree), nose first: only its rear is seen, and resizing to it
    # shrank the track and pulled its centre, so its velocity, back (occlusion seed 0, car 2,
    # frames 591-597: 29 -> 15 px, 75 -> 56 px/s, and the car came out 25 px ahead of its
    # coasting track under a new ID). The size is kept and the box moved only as far as it
    # must to hold the blob, as for a fragment, for as long as the car takes to travel its own
    # length at its travel speed; a blob still that short after it is the car's own length (a
    # track left too long by two cars in a line). None: every lone blob resizes. 44 runs (the
    # 28 usual, occlusion seeds 8-15, busy 4-7, pan-convoy 8-11; full system), None -> 0.6:
    # MOTA summed 21.55 -> 21.98 (occlusion 4.29 -> 5.00, busy 1.65 -> 1.59, orbit 2.08 ->
    # 1.89), IDF1 27.15 -> 27.20, re-captured within 15 frames 249 -> 274, look-alike switches
    # 352 -> 354; egtest01 and truck4 unchanged. Judged by area instead of length (a blob
    # under 0.6 of the track's area), it kept the size on busy seed 0 in 881 frames where the
    # blob lay on no partly hidden car (a car in full view, or none) against 14 where it did,
    # and tracks left too large stayed so (busy MOTA 1.65 -> 1.06).
    hide_shrink_ratio: float | None = 0.6
    # How near the track's rear the blob's must be, in track lengths: a track left too large
    # holds the car still detected anywhere in it (busy seed 0, frames 190-205: a 19x41 track
    # on an 11x18 car at its front).
    hide_rear_tolerance_boxes: float = 0.25
    # Two confirmed tracks whose overlap covers this share of the smaller box are one target:
    # the larger stays if it is at most association.resize_max_area_ratio times the smaller (a
    # vehicle, with a sliver of it or one passing it inside), else (a merge of several) the
    # one a detection measured, then the older; the other is dropped (not lost). Detected first
    # regardless of size, truck4 lost its truck to a white car passing it (full system recall
    # 0.10 against 1.00, mean IoU 0.48 against 0.70); 20 simulated runs (seeds 0-3): MOTA summed
    # 10.72 -> 10.84 (occlusion +0.13), IDF1 12.94 -> 12.95, look-alike switches 175 -> 181
    # (busy seed 3, 27 -> 33; pan-convoy and occlusion unchanged). Larger first at any ratio:
    # occlusion's merged-blob tracks dropped the cars inside them (MOTA 10.73, switches 179).
    # Lower merges neighbours in a tight convoy; > 1 disables (the paper has no such rule).
    duplicate_containment: float = 0.7
    # False: of two duplicates the one a detection measured stays, then the older, whatever
    # their sizes (the rule before the larger-stays one above).
    duplicate_keeps_whole: bool = True
    # A search's find (the cascade's, or median flow's) overlapping another confirmed track's
    # predicted box by at least this IoU is refused and the track coasts: it found the other
    # track's vehicle, a look-alike passing close, and taking it would make the two duplicates
    # and drop one. egtest01, full system with DetectConfig.refine_max_baseline 3: undetected
    # for a few frames, the annotated car's track searched onto the look-alike beside it at
    # frame 1363 and took over from that car's track, then lost it (recall 0.29 -> 1.00 with
    # this at 0.3, IoU 0.53 -> 0.64). Seeds 0 / 1 of bench.track's clips, off -> 0.3: MOTA
    # busy 0.15 -> 0.12 / 0.02 -> 0.02, occlusion 0.15 -> 0.15 / -0.07 -> 0.05, the rest
    # unchanged. Refusing only a find nearer the other track's prediction than its own kept
    # egtest01's failure (0.29). 0.5 refused too little to change any of these. None: never.
    search_exclusive_iou: float | None = 0.3
    # A search's find is refused (the track coasts, and its model counts as having looked and
    # missed) when it lies further from where the car would be had it kept its travel velocity
    # since its last detection (that centre carried through every homography) than
    # search_reckon_slack_boxes plus search_reckon_accel_boxes_s2 * t² / 2 box lengths, t the
    # time since that detection: a car does not get that far off its course, so the find is a
    # patch of the occluder or of the ground the car went behind, and taken it would carry the
    # track off with the ground. The slack is the position noise of a find right after a
    # detection: egtest01's car is found 0.3 box lengths off its track's prediction, and 0.3
    # refused it and lost it (recall 1.00 -> 0.54). Judging by the velocity a find would leave
    # in the filter instead (egtest01: one find 12 px off swung it by 150 px/s) did the same
    # (7181371, reverted). 28 runs (bench.track's 20 clips and occlusion / pan-convoy seeds
    # 4-7, full system), None -> 2 (slack 0.5): MOTA summed 14.98 -> 15.53 (occlusion 1.95 ->
    # 2.29, busy 0.72 -> 0.85), IDF1 18.63 -> 18.90, look-alike switches 183 -> 182, ID
    # switches 235 -> 239; egtest01's and busy's single targets unchanged. 1 raised MOTA to
    # 15.67 but lost egtest01's car (recall 0.54) and busy's (0.77); 4 gave 15.38. Finds that
    # slide off the car a little at a time stay within the slack and pull the filter along
    # (occlusion seed 0, frames 643-681: car 1's track rides off with a roadside tree, as
    # before); setting a refused track to its dead-reckoned centre and travel velocity fixed
    # that and cut occlusion's look-alike switches 54 -> 36, but put tracks of cars turning at
    # busy's crossings on the straight course (busy's single target: recall 1.00 -> 0.37) and
    # cost IDF1 (18.55): not done. None: never.
    search_reckon_accel_boxes_s2: float | None = 2.0
    search_reckon_slack_boxes: float = 0.5
    # A track left in a Merge (its car's blob merged with a neighbour's) takes a near detection
    # clear of that blob only where the same course allows (the search_reckon_* bound): further
    # ahead is the car in front. pan-convoy seed 4, frame 384: car 2's track, in a Merge for two
    # frames, took car 1's detection 1.6 box lengths ahead as it came back into view, and the
    # convoy's IDs shifted one car back (three switches). 28 runs against it off: look-alike
    # switches pan-convoy 8 -> 5 and occlusion 54 -> 48 over their 8 seeds, but busy 120 -> 129
    # (182 both), MOTA summed 15.53 -> 15.46, IDF1 18.90 -> 18.80, re-captured within 15 frames
    # 150 -> 147; egtest01, truck4 and busy's single target unchanged. Every near take, not only
    # a Merge's, lost egtest01's car (recall 0.10). Needs search_reckon_accel_boxes_s2.
    merge_near_on_course: bool = True
    # A lost target may claim a tentative track also in the frame that confirms it (it is
    # shown only from the end of that frame). Confirmation takes two detections, so without
    # this a returning car whose first box the lost model refused was shown under a new ID
    # after one claim (pan-convoy seed 0, frame 271: similarity 0.25 at birth, 0.45 next).
    # Over the 28 runs (bench.track's 20 clips and occlusion/pan-convoy seeds 4-7, full system):
    # look-alike switches 217 -> 211 (pan-convoy seeds 0-3: 3,0,0,1 -> 0,0,0,1), re-captured
    # within 15 frames 149 -> 153, MOTA sum 14.98 -> 15.03, IDF1 18.16 -> 18.20. False: only
    # while the track stays tentative.
    claim_when_confirmed: bool = True
    association: AssociationConfig = field(default_factory=AssociationConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)

    def __post_init__(self) -> None:
        _require(self, "confirm_hits", isinstance(self.confirm_hits, int) and self.confirm_hits >= 1, "an int >= 1")
        _require(self, "window_frames", isinstance(self.window_frames, int)
                 and self.window_frames >= self.confirm_hits, f"an int >= confirm_hits={self.confirm_hits}")
        _require(self, "max_coast_s", _finite(self.max_coast_s) and self.max_coast_s > 0, "a finite number > 0")
        _require(self, "max_undetected_s", _finite(self.max_undetected_s) and self.max_undetected_s > 0,
                 "a finite number > 0")
        _require(self, "min_detected_share", _finite(self.min_detected_share) and 0 <= self.min_detected_share <= 1,
                 "in [0, 1]")
        _require(self, "restore_probation_s", _finite(self.restore_probation_s) and self.restore_probation_s >= 0,
                 "a finite number >= 0 (0 disables)")
        _require(self, "restored_resize_frames", isinstance(self.restored_resize_frames, int)
                 and not isinstance(self.restored_resize_frames, bool) and self.restored_resize_frames >= 0,
                 "an int >= 0 (0 disables)")
        _require(self, "restored_fragment_ratio", _finite(self.restored_fragment_ratio) and self.restored_fragment_ratio >= 1,
                 "a finite number >= 1")
        _require(self, "share_window_frames", isinstance(self.share_window_frames, int) and self.share_window_frames >= 1,
                 "an int >= 1")
        _require(self, "established_share", self.established_share is None or (
                 _finite(self.established_share) and 0 <= self.established_share <= 1), "None or in [0, 1]")
        _require(self, "share_min_frames", self.share_min_frames is None or (
                 isinstance(self.share_min_frames, int) and 1 <= self.share_min_frames <= self.share_window_frames),
                 f"None or an int in [1, share_window_frames={self.share_window_frames}]")
        _require(self, "max_coast_frames", isinstance(self.max_coast_frames, int)
                 and self.max_coast_frames >= 1, "an int >= 1")
        _require(self, "unseen_grace_frames", isinstance(self.unseen_grace_frames, int)
                 and not isinstance(self.unseen_grace_frames, bool) and self.unseen_grace_frames >= 0, "an int >= 0")
        _require(self, "duplicate_keeps_whole", isinstance(self.duplicate_keeps_whole, bool), "a bool")
        _require(self, "claim_when_confirmed", isinstance(self.claim_when_confirmed, bool), "a bool")
        _require(self, "duplicate_containment", _finite(self.duplicate_containment) and self.duplicate_containment > 0,
                 "a finite number > 0 (> 1 disables)")
        _require(self, "contain_fragments", isinstance(self.contain_fragments, bool), "a bool")
        _require(self, "contain_resize", isinstance(self.contain_resize, bool), "a bool")
        _require(self, "hide_shrink_ratio", self.hide_shrink_ratio is None or (
                 _finite(self.hide_shrink_ratio) and 0 < self.hide_shrink_ratio < 1), "None or in (0, 1)")
        _require(self, "hide_rear_tolerance_boxes", _finite(self.hide_rear_tolerance_boxes)
                 and 0 <= self.hide_rear_tolerance_boxes <= 1, "in [0, 1]")
        _require(self, "search_exclusive_iou", self.search_exclusive_iou is None or (
                 _finite(self.search_exclusive_iou) and 0 < self.search_exclusive_iou <= 1), "None or in (0, 1]")
        _require(self, "search_reckon_accel_boxes_s2", self.search_reckon_accel_boxes_s2 is None or (
                 _finite(self.search_reckon_accel_boxes_s2) and self.search_reckon_accel_boxes_s2 >= 0),
                 "None or a finite number >= 0")
        _require(self, "search_reckon_slack_boxes", _finite(self.search_reckon_slack_boxes)
                 and self.search_reckon_slack_boxes >= 0, "a finite number >= 0")
        _require(self, "merge_near_on_course", isinstance(self.merge_near_on_course, bool), "a bool")
        _require(self, "max_heading_deg", _finite(self.max_heading_deg) and 0 <= self.max_heading_deg <= 180,
                 "in [0, 180]")
        _require(self, "heading_min_speed_px", _finite(self.heading_min_speed_px) and self.heading_min_speed_px >= 0,
                 "a finite number >= 0")
        _require(self, "travel_alpha", _finite(self.travel_alpha) and 0 < self.travel_alpha <= 1, "in (0, 1]")
        _require(self, "exit_margin_px", _finite(self.exit_margin_px) and self.exit_margin_px >= 0,
                 "a finite number >= 0")
