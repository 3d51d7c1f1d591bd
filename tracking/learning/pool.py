"""The per-target models of one pipeline: birth, learning, loss and re-capture (paper §5).

:class:`ModelPool` is the stateful shell the pipeline owns beside its tracker. Per frame:

1. ``search(grey, prev_grey)`` gives the tracker its ``SearchFn`` (cascade near the Kalman
   prediction, else median flow) for confirmed tracks the association did not correct;
2. ``claim(grey)`` gives it a ``ClaimFn``: before a detection gets a new ID it is compared
   with the lost targets (the nearest to where each would be now, if its box is similar
   enough, not a blob far larger than the target and not moving against the target's last
   heading; a local cascade around it decides; where it is distinctly where one of them
   should be, only that one may claim it;
   none where two look-alikes are about as far from it), so a returning target keeps its
   old ID. A scan's restoration no detection has confirmed is a candidate too: a chance
   match elsewhere in the frame does not keep the returning car from its ID;
3. ``update(grey, tracks, removed, t_ns)`` learns: a model is born when a track is first
   confirmed on a detection, every "Object" frame teaches it (P-expert: the associated
   detection; N-expert: the windows it wrongly accepts; the other live targets' boxes), and
   the model of a removed track becomes *lost*; lost models expire after ``lost_timeout_s``
   or beyond ``max_lost`` (oldest first). Births and lessons per frame are capped
   (``max_births_per_frame``, ``max_lessons_per_frame``; the targets that learnt longest ago
   go first), so a frame's cost does not grow with the number of targets in view;
4. ``recapture(grey, tracks)`` advances the full-frame scan of ``scans_per_frame`` lost
   targets by one chunk each (round robin) and returns the ones found away from live tracks,
   for the tracker to restore under their old IDs.

A lost target is only accepted where it could have got to: its last box is carried by the
frame-to-frame homographies (so a target that left the view is looked for where the ground it
stood on went) and the reach grows at ``max_speed_boxes_s`` box lengths per second unseen.
This is what keeps a look-alike that just left through the top from claiming a car in the
middle of the image. Its size follows the ground's stretch at the nearest image point (far
outside, an estimated homography's is meaningless), and one carried past the homography's
horizon is nowhere any more. A lost target is carried on at the track's travel velocity; one
lost again before its restored track had one keeps the velocity it was lost with the first time.
One that left the view drives on, at that velocity, on the ground when the telemetry maps the
image to it (``HomographyPrior.ground_from_image``), so it is looked for where perspective
brings it back, not where the image velocity it had at the edge would.

Nothing learns from a search result, a coasting track or a lost target (no learning while a
target is unseen). Each target's random generator is seeded from (config seed, track id).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from tracking.learning.cascade import LearnReport, TargetModel
from tracking.geometry import apply_homography, apply_homography_in_front, inside_image, moves_against
from tracking.kalman import homography_jacobian
from tracking.learning.config import LearningConfig, ReacquireConfig
from tracking.learning.experts import iou_with, should_learn
from tracking.learning.patches import PreparedFrame, prepare
from tracking.learning.search import search_fn
from tracking.tracker import ClaimFn, SearchFn, Track, TrackAction, TrackState

__all__ = ["LostTarget", "ModelPool"]


@dataclass(slots=True)
class LostTarget:
    """A lost target's model, and where it was last seen, carried into each new frame by the
    frame-to-frame homography (it may lie outside the image) together with its last image
    velocity: a car that drove out of view is looked for both where it was and where it would
    be had it kept going."""

    model: TargetModel
    lost_t_ns: int
    xywh_px: np.ndarray
    velocity_px_s: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    unseen_s: float = 0.0
    moved_px: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))  # velocity x time
    # Carried past the homography's horizon (the line it sends to infinity): where it is, is lost.
    beyond_horizon: bool = False
    # Where it was lost on the ground (north, east m) and its ground velocity (m/s), when the
    # telemetry gave the image-to-ground homography then: see ``carry``.
    ground_ne_m: np.ndarray | None = None
    ground_velocity_ne_m_s: np.ndarray | None = None

    def carry(self, h: np.ndarray | None, dt_s: float, image_wh_px: tuple[int, int] | None = None,
              image_from_ground: np.ndarray | None = None) -> None:
        """Into the next frame: the centre by ``h``; size, velocity and travel by ``h``'s
        derivative at the image point nearest the centre (given ``image_wh_px``). Far outside
        the image a frame-to-frame estimate says nothing of how the ground stretches: there its
        derivative, compounded frame after frame, blew a lost car's 12 px box up to 1660 px
        (truck4: off the bottom for 10 s), within reach of every detection.

        With the ground's position and velocity and this frame's ``image_from_ground`` (the
        inverse of the prior's ``ground_from_image``, so a positive scale of it), the
        travel is dead-reckoned on the ground instead: the image offset between where the loss
        point and where the car driving on from it project now. In the image a car's speed is
        not constant: driving into an oblique view it halves by the top, and carried at its
        speed at loss the lost car of pan-convoy was looked for 3-4.5 box lengths past where it
        came back."""
        self.unseen_s += dt_s
        if h is not None and not self.beyond_horizon:
            c = self.xywh_px[:2] + self.xywh_px[2:] / 2
            if float(h[2, :2] @ c + h[2, 2]) <= 0:
                self.beyond_horizon = True  # mapped through infinity onto the far side
                return
            q = apply_homography(h, c[None])[0]
            at = c if image_wh_px is None else np.clip(c, 0.0, np.asarray(image_wh_px, float) - 1.0)
            j = homography_jacobian(h, at)
            wh = self.xywh_px[2:] * np.linalg.norm(j, axis=0)
            self.xywh_px, self.velocity_px_s = np.concatenate([q - wh / 2, wh]), j @ self.velocity_px_s
            self.moved_px = j @ self.moved_px
        self.moved_px = self.moved_px + self.velocity_px_s * dt_s
        if image_from_ground is not None and self.ground_ne_m is not None and not self.beyond_horizon:
            ends = np.array([self.ground_ne_m, self.ground_ne_m + self.ground_velocity_ne_m_s * self.unseen_s])
            xy, front = apply_homography_in_front(image_from_ground, ends)
            if front.all():
                self.moved_px = xy[1] - xy[0]

    def put_on_ground(self, ground_from_image: np.ndarray, image_wh_px: tuple[int, int]) -> None:
        """Set where it was lost on the ground, and its velocity there: the image velocity by
        the derivative at the image point nearest its centre (inside the image, where the
        telemetry's mapping is trusted). Left unset where the centre maps beyond the horizon."""
        c = self.xywh_px[:2] + self.xywh_px[2:] / 2
        g, front = apply_homography_in_front(ground_from_image, c)
        if not front[0]:
            return
        at = np.clip(c, 0.0, np.asarray(image_wh_px, float) - 1.0)
        v = homography_jacobian(ground_from_image, at) @ self.velocity_px_s
        if np.all(np.isfinite(v)):
            self.ground_ne_m, self.ground_velocity_ne_m_s = g[0], v

    def distance_boxes(self, box_xywh_px: np.ndarray) -> float:
        """Centre distance of ``box_xywh_px`` from where the target would be had it kept its
        last velocity, in box lengths: what tells identical cars of a convoy apart."""
        b = np.asarray(box_xywh_px, float).reshape(4)
        size = max(float(np.max(self.xywh_px[2:])), float(np.max(b[2:])), 1.0)
        c = self.xywh_px[:2] + self.xywh_px[2:] / 2 + self.moved_px
        return float(np.linalg.norm((b[:2] + b[2:] / 2) - c) / size)

    def outgrown(self, box_xywh_px: np.ndarray, max_area_ratio: float) -> bool:
        """``box_xywh_px`` is more than ``max_area_ratio`` times the target's carried box: a
        blob of it and a neighbour, whose centre and size are neither's (smaller is fine: a
        part of it, or a carried box that was itself left oversized by a merge)."""
        b = np.asarray(box_xywh_px, float).reshape(4)
        return bool(b[2] * b[3] > max_area_ratio * max(float(self.xywh_px[2] * self.xywh_px[3]), 1e-9))

    def heads_away(self, flow_px: np.ndarray | None, dt_s: float, config: ReacquireConfig) -> bool:
        """Does a detection with residual flow ``flow_px`` (px/frame) move more than
        ``claim_max_heading_deg`` away from the target's last heading? Then it is another car
        (two convoys passing each other). Only judged where both move at least
        ``claim_heading_min_speed_px`` px/frame: below, the direction is noise."""
        return dt_s > 0 and moves_against(flow_px, self.velocity_px_s * dt_s, config.claim_max_heading_deg,
                                          config.claim_heading_min_speed_px)

    def reachable(self, box_xywh_px: np.ndarray, config: ReacquireConfig) -> bool:
        """Could the target have moved from where it was lost to ``box_xywh_px`` by now? The
        distance counts from the nearer of its carried box and that box moved on at its last
        velocity."""
        if self.beyond_horizon:
            return False
        b = np.asarray(box_xywh_px, float).reshape(4)
        size = max(float(np.max(self.xywh_px[2:])), float(np.max(b[2:])), 1.0)
        c = self.xywh_px[:2] + self.xywh_px[2:] / 2
        d = (b[:2] + b[2:] / 2) - c
        dist = min(np.linalg.norm(d), np.linalg.norm(d - self.moved_px)) / size
        return bool(dist <= config.reach_base_boxes + config.max_speed_boxes_s * self.unseen_s)


def _on_live(live_xywh_px: np.ndarray, box_xywh_px: np.ndarray, bar: float) -> bool:
    """Does the box overlap one of the live tracks' boxes by IoU >= ``bar``?"""
    return bool(len(live_xywh_px)) and float(iou_with(live_xywh_px, box_xywh_px).max()) >= bar


class ModelPool:
    """One :class:`TargetModel` per confirmed track, and the lost ones awaiting re-capture."""

    def __init__(self, config: LearningConfig | None = None) -> None:
        self.config = config or LearningConfig()
        self.models: dict[int, TargetModel] = {}
        self.lost: dict[int, LostTarget] = {}  # insertion order = order lost
        self._scan_cursor = 0
        self._frame = 0  # update() calls, the clock of ``_learnt_at``
        self._dt_s = 0.0  # this frame's time step (begin_frame): detections' flows are per frame
        self._h: np.ndarray | None = None  # last frame -> this frame's homography (begin_frame)
        self._ground: np.ndarray | None = None  # this frame's image -> ground homography (begin_frame)
        # IDs whose model's last box is not where the target was seen last frame (moved by
        # detections without a lesson: resized, split; or a search found nothing): median flow
        # from there must pass the Parzen gate and not move with the ground (``search.locate``).
        self._stale: set[int] = set()
        self._learnt_at: dict[int, int] = {}  # track ID -> frame of its last lesson (or birth)
        self.revived: list[int] = []  # IDs restored this frame (claims and scans), see begin_frame
        # Scan restorations no detection has confirmed yet: their lost state, still carried, to go
        # back to if the tracker ends the probation (``TrackerConfig.restore_probation_s``).
        self._probation: dict[int, LostTarget] = {}
        # Restored targets without a travel velocity of their own yet (Track.travel_velocity_px_s):
        # their lost state, still carried, whose velocity they keep if lost again.
        self._heritage: dict[int, LostTarget] = {}
        # Confirmed tracks without a model: the frame and box of their last lone Resize or Near
        # detection, to be born from if they leave the view (``birth_on_leaving_edge_px``).
        self._unborn: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def begin_frame(self, h_prev_to_cur: np.ndarray | None, dt_s: float,
                    ground_from_image: np.ndarray | None = None) -> None:
        """Call before the frame's tracker update: carries the lost targets' last boxes into
        this frame (those that left the view dead-reckoned on the ground given the telemetry's
        ``ground_from_image``, see :meth:`LostTarget.carry`); ``revived`` then collects this
        frame's restorations."""
        self.revived = []
        self._dt_s = float(dt_s)
        self._h = h_prev_to_cur
        self._ground = ground_from_image
        image_from_ground = None if ground_from_image is None else np.linalg.inv(ground_from_image)
        # Each once: a scan's restoration is both on probation and a heritage.
        for lt in {id(lt): lt for lt in (*self.lost.values(), *self._probation.values(),
                                         *self._heritage.values())}.values():
            lt.carry(h_prev_to_cur, dt_s, lt.model.image_wh_px, image_from_ground)

    def _rng(self, track_id: int) -> np.random.Generator:
        return np.random.default_rng([self.config.seed, int(track_id)])

    def _revive(self, track_id: int, box_xywh_px: np.ndarray) -> LostTarget:
        """Back in play at ``box_xywh_px``: a lost target, or a scan's unconfirmed restoration
        that a detection takes over (its model is already live)."""
        lt = self.lost.pop(track_id) if track_id in self.lost else self._probation.pop(track_id)
        lt.model.last_xywh_px = np.asarray(box_xywh_px, float).reshape(4)
        self.models[track_id] = lt.model
        self.revived.append(track_id)
        self._heritage[track_id] = lt
        return lt

    # ------------------------------------------------------------------ tracker seams

    def search(self, grey: np.ndarray, prev_grey: np.ndarray | None) -> SearchFn:
        return search_fn(self.models, grey, prev_grey, frozenset(self._stale), self._h, self._dt_s)

    def claim(self, grey: np.ndarray) -> ClaimFn:
        rc, nn_thr = self.config.reacquire, self.config.nn.threshold

        def claim(det_xywh_px: np.ndarray, det_flow_px: np.ndarray | None = None,
                  taken: frozenset[int] = frozenset()) -> int | None:
            # A scan's restoration no detection has confirmed yet is a candidate too (unless the
            # tracker says its ID is taken), judged from where it was lost: a chance match
            # elsewhere must not keep its car from its ID.
            pending = {**self.lost, **{tid: lt for tid, lt in self._probation.items() if tid not in taken}}
            if not pending or rc.claim_candidates == 0:
                return None
            # Look-alikes are told apart by where they should be: the nearest plausible lost
            # target (similar enough, within reach, heading the detection's way) is tried first.
            near = sorted((lt.distance_boxes(det_xywh_px), tid) for tid, lt in pending.items()
                          if lt.reachable(det_xywh_px, rc) and not lt.outgrown(det_xywh_px, rc.claim_max_area_ratio)
                          and not lt.heads_away(det_flow_px, self._dt_s, rc))
            cands = near[:rc.claim_candidates]
            if rc.claim_position_decides and cands and cands[0][0] <= rc.claim_near_boxes and (
                    len(cands) == 1 or rc.apart(cands[0][0], cands[1][0])):
                cands = cands[:1]  # where just this one should be: appearance may refuse, not outbid
            sims = [(pending[tid].model.similarity(grey, det_xywh_px), tid, d <= rc.claim_near_boxes, d)
                    for d, tid in cands]
            sims = [(sim, tid, at, d) for sim, tid, at, d in sims
                    if sim >= (rc.claim_near_min_similarity if at else rc.claim_min_similarity)]
            if not sims:
                return None
            # A clearly more similar candidate wins over a nearer one (two cars of different
            # colours returning together); among look-alikes, whose similarities differ by
            # chance, the nearest is tried first.
            best = max(sim for sim, _, _, _ in sims)
            alike = [(sim, tid, at, d) for sim, tid, at, d in sims if sim >= best - rc.claim_similarity_margin]
            if len(alike) > 1 and not rc.apart(alike[0][3], alike[1][3]):
                # Look-alikes both about as far from where they should be: position cannot
                # tell which this is, and a wrong claim costs two identities, not one.
                return None
            for sim, tid, at, _ in alike:  # nearest first
                if at or sim >= nn_thr or pending[tid].model.detect(
                        grey, np.asarray(det_xywh_px, float)).box_xywh_px is not None:
                    self._revive(tid, det_xywh_px)
                    return tid
            return None

        return claim

    # ------------------------------------------------------------------ learning and loss

    def update(self, grey: np.ndarray, tracks: tuple[Track, ...], removed: tuple[Track, ...],
               t_ns: int, dropped: tuple[Track, ...] = ()) -> dict[int, LearnReport]:
        """Births, one P-N lesson per "Object" track, and loss; returns the lessons by track ID.

        ``removed`` tracks' models become lost; ``dropped`` ones' are discarded."""
        for t in tracks:
            if t.id in self._probation and t.measured_xywh_px is not None and not t.searched:
                del self._probation[t.id]  # a detection confirmed the scan's restoration
        for t in (*dropped, *removed):
            if t.id in self._probation:  # an unconfirmed restoration: lost as it was before
                self.models.pop(t.id, None)
                self.lost[t.id] = self._probation.pop(t.id)
        for t in dropped:
            self.models.pop(t.id, None)
        for t in tracks:
            if t.travel_velocity_px_s is not None:
                self._heritage.pop(t.id, None)
        for t in removed:
            model = self.models.pop(t.id, None)
            heritage = self._heritage.pop(t.id, None)
            if model is None:
                model = self._born_leaving(t)
            if model is not None:
                # Carried on at its travel velocity: the filter's is noisy and slows at the border.
                # A target restored too recently to have one keeps the one it was lost with: a
                # few frames' filter velocity is far noisier (pan-convoy seed 0, car 1 back in
                # view for 7 frames: (109, 37) px/s against its (66, 9) and the truth's (70, 5)).
                v = (t.travel_velocity_px_s if t.travel_velocity_px_s is not None
                     else heritage.velocity_px_s if heritage is not None else t.velocity_px_s)
                lt = LostTarget(model, int(t_ns), np.asarray(t.xywh_px, float), np.asarray(v, float))
                edge_px = self.config.reacquire.ground_reckoning_edge_px
                if self._ground is not None and edge_px is not None and not inside_image(lt.xywh_px, model.image_wh_px, edge_px):
                    lt.put_on_ground(self._ground, model.image_wh_px)
                    if (t.travel_velocity_px_s is None and heritage is not None
                            and heritage.ground_velocity_ne_m_s is not None and lt.ground_ne_m is not None):
                        lt.ground_velocity_ne_m_s = heritage.ground_velocity_ne_m_s  # the one it was lost with
                self.lost[t.id] = lt
        rc = self.config.reacquire
        for tid in [tid for tid, lt in self.lost.items() if (t_ns - lt.lost_t_ns) * 1e-9 > rc.lost_timeout_s]:
            del self.lost[tid]
        while len(self.lost) > rc.max_lost:
            del self.lost[next(iter(self.lost))]

        self._frame += 1
        lessons: dict[int, LearnReport] = {}
        boxes = np.array([t.xywh_px for t in tracks], float).reshape(-1, 4)
        due = [i for i, t in enumerate(tracks) if t.state is TrackState.CONFIRMED and t.measured_xywh_px is not None
               and should_learn(t.action, t.searched)]
        births = [i for i in due if tracks[i].id not in self.models]
        taught = [i for i in due if tracks[i].id in self.models]
        cfg = self.config
        if cfg.max_births_per_frame:
            births = births[:cfg.max_births_per_frame]  # tracks come in ID order: the oldest first
        if cfg.max_lessons_per_frame and len(taught) > cfg.max_lessons_per_frame:
            taught = sorted(taught, key=lambda i: (self._learnt_at.get(tracks[i].id, -1), tracks[i].id))
            for i in taught[cfg.max_lessons_per_frame:]:  # not taught this frame, but seen
                self.models[tracks[i].id].observe(np.asarray(tracks[i].measured_xywh_px, float))
            taught = sorted(taught[:cfg.max_lessons_per_frame])
        for i in births:
            t = tracks[i]
            try:
                self.models[t.id] = TargetModel.init(grey, np.asarray(t.measured_xywh_px, float), self._rng(t.id), self.config)
                self._learnt_at[t.id] = self._frame
            except ValueError:  # box too small or not inside the image: try again next frame
                pass
        for i in taught:
            t = tracks[i]
            others = np.delete(boxes, i, axis=0)
            lessons[t.id] = self.models[t.id].learn(grey, np.asarray(t.measured_xywh_px, float), others,
                                                    np.asarray(t.xywh_px, float))
            self._learnt_at[t.id] = self._frame
        self._note_unborn(grey, tracks)
        seen = {tracks[i].id for i in due}  # taught, born or observed: last box seen this frame
        self._stale = {t.id for t in tracks if t.id in self.models and t.id not in seen and not t.searched}
        for tid in [tid for tid in self._learnt_at if tid not in self.models]:
            del self._learnt_at[tid]
        for tid in [tid for tid in self._heritage if tid not in self.models]:
            del self._heritage[tid]
        return lessons

    # ------------------------------------------------------------------ re-capture

    def _note_unborn(self, grey: np.ndarray, tracks: tuple[Track, ...]) -> None:
        """Remember this frame's whole detection of each confirmed track still without a model."""
        if self.config.birth_on_leaving_edge_px is None:
            return
        live = {t.id for t in tracks if t.id not in self.models}
        for tid in [tid for tid in self._unborn if tid not in live]:
            del self._unborn[tid]
        for t in tracks:
            if (t.id in live and t.state is TrackState.CONFIRMED and t.measured_xywh_px is not None
                    and not t.searched and t.action in (TrackAction.RESIZE, TrackAction.NEAR)):
                self._unborn[t.id] = (grey, np.asarray(t.measured_xywh_px, float))  # frames are not reused

    def _born_leaving(self, t: Track) -> TargetModel | None:
        """The model of a removed track that had none, if it left the view: born from its last
        whole detection (``birth_on_leaving_edge_px``)."""
        snap = self._unborn.pop(t.id, None)
        edge_px = self.config.birth_on_leaving_edge_px
        if snap is None or edge_px is None:
            return None
        grey, box = snap
        if inside_image(np.asarray(t.xywh_px, float), (grey.shape[1], grey.shape[0]), edge_px):
            return None  # ended inside the view (timed out): not a target to wait for
        try:
            return TargetModel.init(grey, box, self._rng(t.id), self.config)
        except ValueError:  # box too small or not inside the image
            return None

    def _nearer_lost(self, tid: int, box_xywh_px: np.ndarray, grey: np.ndarray | PreparedFrame) -> bool:
        """Is there another lost target that could be ``box_xywh_px`` (within reach, looking
        like it as a claim would need) and that should be ``claim_distinct_ratio`` times nearer
        to it than ``tid``? A scan looks for one target over the whole frame: the only
        look-alike back in view may be the car lost behind it, whose scan has not come round
        yet (or which a detection will claim)."""
        rc = self.config.reacquire
        d = self.lost[tid].distance_boxes(box_xywh_px)
        for oid, lt in self.lost.items():
            if oid == tid or not lt.reachable(box_xywh_px, rc) or lt.outgrown(box_xywh_px, rc.claim_max_area_ratio):
                continue
            d_o = lt.distance_boxes(box_xywh_px)
            if rc.apart(d_o, d):
                need = rc.claim_near_min_similarity if d_o <= rc.claim_near_boxes else rc.claim_min_similarity
                if lt.model.similarity(grey, box_xywh_px) >= need:
                    return True
        return False

    def recapture(self, grey: np.ndarray, tracks: tuple[Track, ...]) -> list[tuple[int, np.ndarray]]:
        """One chunk of full-frame scan for the next lost targets; ``[(id, box)]`` found away
        from the live tracks (already moved back among the live models)."""
        rc = self.config.reacquire
        if not self.lost or rc.scans_per_frame == 0:
            return []
        ids = list(self.lost)
        n = min(rc.scans_per_frame, len(ids))
        start = self._scan_cursor % len(ids)
        chosen = [ids[(start + k) % len(ids)] for k in range(n)]
        self._scan_cursor = start + n
        pf = prepare(grey, self.config.patch.fern_blur_sigma_px)
        live = np.array([t.xywh_px for t in tracks], float).reshape(-1, 4)
        found = []
        for tid in chosen:
            lt = self.lost[tid]
            res = lt.model.detect(pf, None)
            if res.box_xywh_px is None:
                continue
            # Of the windows the cascade accepted, the one nearest to where the target should be
            # (not the most similar: among look-alikes that is any of them), off the live tracks.
            cand = res.windows.xywh_px[res.nn_ok].astype(float)
            ok = [i for i, b in enumerate(cand) if lt.reachable(b, rc) and not _on_live(live, b, rc.live_iou)]
            if not ok:
                continue
            best = min(ok, key=lambda i: (lt.distance_boxes(cand[i]), i))
            near = iou_with(cand, cand[best]) >= lt.model.config.nn.merge_iou  # as detect averages
            box = cand[near].mean(axis=0)
            if _on_live(live, box, rc.live_iou):
                continue  # the average of the group reaches into a live track: that track's vehicle
            # The whole frame offers chance look-alikes: the box restored must look like the
            # target beyond the tracking bar. Only the nearest group is judged; trying the next
            # ones as well gave more chances to a chance match (more phantoms, measured).
            if rc.scan_min_similarity and lt.model.similarity(pf, box) < rc.scan_min_similarity:
                continue
            if rc.scan_defer_to_nearer and self._nearer_lost(tid, box, pf):
                continue
            self._probation[tid] = self._revive(tid, box)
            found.append((tid, box))
            live = np.vstack([live, box])
        return found
