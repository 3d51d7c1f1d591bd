"""Motion compensation on synthetic frame pairs whose true homography is known."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from tracking.config import DetectConfig, MotionConfig
from tracking.detect import detect_moving
from tracking.geometry import apply_homography, iou_matrix
from tracking.motion import (
    HomographyPrior,
    MotionStatus,
    PriorUse,
    corner_cap,
    detect_corners,
    estimate_motion,
    mean_displacement_px,
    robust_sigma,
)

W, H_PX = 640, 480
SIZE = (W, H_PX)
CFG = MotionConfig()


def texture(rng: np.random.Generator, h: int = H_PX, w: int = W) -> np.ndarray:
    """Multi-scale smoothed noise: corners everywhere, like a field seen from above."""
    img = np.zeros((h, w), np.float32)
    for s in (3, 6, 12, 24, 48):
        n = rng.random((h // s + 2, w // s + 2)).astype(np.float32)
        img += cv2.resize(n, (w, h), interpolation=cv2.INTER_CUBIC)[:h, :w] * s**0.5
    img = (img - img.mean()) / img.std()
    return np.clip(128 + 40 * img, 0, 255).astype(np.uint8)


def homography(
    tx: float, ty: float, rot_deg: float = 0.0, scale: float = 1.0, persp: float = 0.0
) -> np.ndarray:
    """Rotation/scale about the image centre, a touch of perspective, then a translation."""
    a = np.radians(rot_deg)
    c, s = scale * np.cos(a), scale * np.sin(a)
    centre = np.array([[1, 0, W / 2], [0, 1, H_PX / 2], [0, 0, 1.0]])
    m = np.array([[c, -s, 0], [s, c, 0], [persp, 0, 1.0]])
    return np.array([[1, 0, tx], [0, 1, ty], [0, 0, 1.0]]) @ centre @ m @ np.linalg.inv(centre)


def warp(img: np.ndarray, h: np.ndarray) -> np.ndarray:
    return cv2.warpPerspective(img, h, SIZE, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


Patch = tuple[int, int, int, int, int, int]  # x, y, w, h, dx, dy


def scene(rng: np.random.Generator, h: np.ndarray, patches: list[Patch]):
    """Background warped by ``h``; each patch (x, y, w, h, dx, dy) is a textured block that
    follows ``h`` plus its own (dx, dy). Returns (frame0, frame1, frame-1 patch boxes)."""
    f0 = texture(rng)
    f1 = warp(f0, h)
    boxes = []
    for x, y, pw, ph, dx, dy in patches:
        car = cv2.GaussianBlur(rng.integers(0, 256, (ph, pw)).astype(np.uint8), (3, 3), 0)
        f0[y : y + ph, x : x + pw] = car
        cx, cy = apply_homography(h, [[x + pw / 2, y + ph / 2]])[0] + (dx, dy)
        x1, y1 = int(round(cx - pw / 2)), int(round(cy - ph / 2))
        f1[y1 : y1 + ph, x1 : x1 + pw] = car
        boxes.append((x1, y1, pw, ph))
    return f0, f1, np.array(boxes, float).reshape(-1, 4)


def random_patches(rng: np.random.Generator, n: int, size: tuple[int, int]) -> list[Patch]:
    """``n`` patches spread over the image (one per column band), moving 3–5 px in random directions."""
    out = []
    for k in range(n):
        ang, speed = rng.uniform(0, 2 * np.pi), rng.uniform(3, 5)
        x = 60 + k * (W - 120) // n + int(rng.integers(0, 20))
        y = int(rng.integers(60, H_PX - 60 - size[1]))
        out.append((x, y, size[0], size[1], int(round(speed * np.cos(ang))), int(round(speed * np.sin(ang)))))
    return out


def inside(pts: np.ndarray, box: np.ndarray, slack_px: float = 2.0) -> np.ndarray:
    x, y, w, h = box
    return (pts[:, 0] >= x - slack_px) & (pts[:, 0] < x + w + slack_px) & (pts[:, 1] >= y - slack_px) & (
        pts[:, 1] < y + h + slack_px
    )


@pytest.mark.parametrize(
    "seed, h_true",
    [
        (0, homography(3.0, -2.0)),
        (1, homography(-6.5, 4.25, rot_deg=1.0, scale=1.02)),
        (2, homography(2.0, 5.0, rot_deg=-0.7, scale=0.98, persp=2e-5)),
    ],
)
@pytest.mark.parametrize("colour", [False, True])
def test_known_homography_is_recovered(seed: int, h_true: np.ndarray, colour: bool) -> None:
    f0 = texture(np.random.default_rng(seed))
    f1 = warp(f0, h_true)
    if colour:
        f0, f1 = cv2.cvtColor(f0, cv2.COLOR_GRAY2BGR), cv2.cvtColor(f1, cv2.COLOR_GRAY2BGR)
    m = estimate_motion(f0, f1, CFG)
    assert m.ok and m.status == MotionStatus.OK and m.prior_used == PriorUse.NONE
    assert m.n_features >= 500 and len(m.points_prev_px) >= 0.8 * m.n_features
    mapped = apply_homography(m.H, m.points_prev_px)
    assert np.mean(np.linalg.norm(mapped - apply_homography(h_true, m.points_prev_px), axis=1)) < 0.5
    assert mean_displacement_px(m.H, h_true, SIZE) < 0.5
    assert m.outlier_mask.mean() < 0.03  # a static scene has next to no movers


def test_robust_sigma_is_equation_1() -> None:
    rng = np.random.default_rng(3)
    r = rng.normal(0.0, 1.0, 101)
    expected = 1.4826 * (1 + 5 / 97) * np.sqrt(np.median(r**2))
    assert robust_sigma(r) == pytest.approx(expected)
    assert robust_sigma(3.0 * r) == pytest.approx(3.0 * expected)
    assert np.isnan(robust_sigma(r[:4]))
    # On Gaussian residuals it estimates their standard deviation.
    assert robust_sigma(rng.normal(0.0, 0.7, 20000)) == pytest.approx(0.7, rel=0.05)


def test_corners_are_bucketed_and_capped() -> None:
    g = texture(np.random.default_rng(4))
    for cfg in (CFG, MotionConfig(cell_px=16, per_cell=3, max_features=5000), MotionConfig(max_features=300)):
        pts = detect_corners(g, cfg)
        cells = (pts[:, 1] // cfg.cell_px).astype(int) * 1000 + (pts[:, 0] // cfg.cell_px).astype(int)
        assert len(pts) <= cfg.max_features
        assert np.bincount(np.unique(cells, return_inverse=True)[1]).max() <= cfg.per_cell
    # Uncapped, the corners cover most of a textured image's cells.
    cfg = MotionConfig(cell_px=16, max_features=100000)
    pts = detect_corners(g, cfg)
    assert len(pts) > 0.8 * (W // 16) * (H_PX // 16)


def test_a_larger_image_is_covered_by_corners_as_densely() -> None:
    big = texture(np.random.default_rng(5), 720, 1280)
    assert corner_cap(CFG, 1280, 720) == 3000 and corner_cap(CFG, 320, 240) == CFG.max_features
    n_big = len(detect_corners(big, CFG))
    assert 2 * CFG.max_features < n_big <= 3000
    n_vga = len(detect_corners(np.ascontiguousarray(big[:480, :640]), CFG))
    assert n_vga == CFG.max_features  # the same texture on a third of the area: the base cap
    fixed = MotionConfig(max_features_area_px=None)
    assert len(detect_corners(big, fixed)) == fixed.max_features
    with pytest.raises(ValueError, match="max_features_area_px"):
        MotionConfig(max_features_area_px=0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_planted_movers_are_outliers_and_become_boxes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    h_true = homography(*rng.uniform(-5, 5, 2), rot_deg=0.5)
    f0, f1, boxes = scene(rng, h_true, random_patches(rng, 5, (22, 22)))
    m = estimate_motion(f0, f1, CFG)
    assert m.ok
    on_patch = np.zeros(len(m.points_cur_px), bool)
    for b in boxes:
        here = inside(m.points_cur_px, b)
        on_patch |= here
        assert np.count_nonzero(m.outlier_mask & here) >= 3
    assert np.mean(m.outlier_mask[~on_patch]) < 0.01
    det = detect_moving(m, DetectConfig(), SIZE)
    assert len(det) == len(boxes)
    # Corners on a patch's outline move partly with it, so a box may overhang it by a few px,
    # and flow-weighted clustering can leave a patch's odd corner out: the benchmark's IoU 0.3.
    best = iou_matrix(boxes, det.xywh_px).max(axis=1)
    assert np.all(best >= 0.3) and best.mean() >= 0.55


def _flicker(rng: np.random.Generator, f1: np.ndarray, box: tuple[int, int, int, int]) -> None:
    """New texture in ``box`` of the second frame: nothing there can be tracked, any flow found is false."""
    x, y, w, h = box
    f1[y : y + h, x : x + w] = texture(rng)[y : y + h, x : x + w]


@pytest.mark.parametrize("seed", [20, 21])
def test_only_tracks_that_could_be_outliers_need_the_backward_check(seed: int) -> None:
    """By default only the tracks that could be outliers are checked forward-backward: the same
    homography and outliers as checking all, and the false tracks in a changed region still go."""
    rng = np.random.default_rng(seed)
    h_true = homography(*rng.uniform(-5, 5, 2), rot_deg=0.4)
    f0, f1, boxes = scene(rng, h_true, random_patches(rng, 4, (22, 22)))
    flicker = (260, 380, 120, 60)
    _flicker(rng, f1, flicker)
    full = estimate_motion(f0, f1, MotionConfig(fb_check_all=True))
    some = estimate_motion(f0, f1, CFG)
    assert full.ok and some.ok
    assert mean_displacement_px(some.H, full.H, SIZE) < 0.05
    assert mean_displacement_px(some.H, h_true, SIZE) < 0.1
    key = lambda m: {tuple(p) for p in np.round(m.points_prev_px[m.outlier_mask], 3)}  # noqa: E731
    assert key(some) == key(full)
    for b in boxes:
        assert np.count_nonzero(some.outlier_mask & inside(some.points_cur_px, b)) >= 3
    # The changed region's tracks are false: the check removes most, without it they are outliers.
    in_flicker = lambda m: np.count_nonzero(m.outlier_mask & inside(m.points_prev_px, flicker, 0.0))  # noqa: E731
    unchecked = in_flicker(estimate_motion(f0, f1, MotionConfig(fb_max_px=1e9)))
    assert unchecked >= max(3 * in_flicker(some), 10)


@pytest.mark.parametrize("frame", [264, 536])
def test_a_fast_pan_with_many_bad_tracks_is_fitted_as_with_every_track_checked(frame: int) -> None:
    """out-of-view at a quarter of its frame rate (~120 px per pair), LK seeded with the last
    pair's motion as the pipeline does: many forward tracks are bad there, and fitting among them
    lost these pairs (no estimate, or 1.7 px off) until such fits fall back to the full check."""
    from sitl import scenarios
    from sitl.render import Simulator

    sim = Simulator(scenarios.build("out-of-view", seed=0))
    g0, g1 = (cv2.cvtColor(sim.render(k).image_bgr, cv2.COLOR_BGR2GRAY) for k in (frame, frame + 4))
    seed = HomographyPrior(sim.true_frame_homography(frame - 4, frame))
    h_true = sim.true_frame_homography(frame, frame + 4)
    assert mean_displacement_px(np.eye(3), h_true, SIZE) > 100.0
    full = estimate_motion(g0, g1, MotionConfig(fb_check_all=True), seed)
    some = estimate_motion(g0, g1, CFG, seed)
    assert full.ok and some.ok
    assert mean_displacement_px(some.H, h_true, SIZE) < 0.5
    assert mean_displacement_px(some.H, full.H, SIZE) < 0.01


def test_small_vehicles_get_enough_outliers() -> None:
    """10x20 px cars at 640x480: the bucketing must leave DBSCAN (min 2 points) something."""
    hit = total = 0
    for seed in range(4):
        rng = np.random.default_rng(100 + seed)
        pats = random_patches(rng, 6, (20, 20))
        pats = [p[:2] + ((10, 20) if k % 2 else (20, 10)) + p[4:] for k, p in enumerate(pats)]
        f0, f1, boxes = scene(rng, homography(*rng.uniform(-5, 5, 2)), pats)
        m = estimate_motion(f0, f1, CFG)
        for b in boxes:
            hit += np.count_nonzero(m.outlier_mask & inside(m.points_cur_px, b)) >= 2
            total += 1
    assert hit / total >= 0.9


@pytest.mark.parametrize("seed", [5, 6])
def test_large_pan_is_recovered_only_with_the_prior(seed: int) -> None:
    h_true = homography(120.0, 40.0)
    f0 = texture(np.random.default_rng(seed))
    f1 = warp(f0, h_true)
    plain = estimate_motion(f0, f1, CFG)
    assert not plain.ok or mean_displacement_px(plain.H, h_true, SIZE) > 10.0
    seeded = estimate_motion(f0, f1, CFG, HomographyPrior(h_true, confident=False))
    assert seeded.ok and seeded.prior_used == PriorUse.SEEDED
    assert mean_displacement_px(seeded.H, h_true, SIZE) < 0.5
    assert len(seeded.points_prev_px) > 3 * len(plain.points_prev_px)


def test_a_rough_prior_still_seeds_a_precise_estimate() -> None:
    h_true = homography(120.0, 40.0)
    f0 = texture(np.random.default_rng(7))
    m = estimate_motion(f0, warp(f0, h_true), CFG, HomographyPrior(homography(114.0, 44.0), confident=True))
    assert m.ok and m.prior_used == PriorUse.SEEDED
    assert mean_displacement_px(m.H, h_true, SIZE) < 0.5


@pytest.mark.parametrize("error_px", [(40.0, 0.0), (0.0, -90.0)])
def test_wrong_confident_prior_does_not_override_a_good_estimate(error_px: tuple[float, float]) -> None:
    h_true = homography(4.0, -3.0, rot_deg=0.5)
    f0, f1, _ = scene(np.random.default_rng(8), h_true, [])
    wrong = homography(4.0 + error_px[0], -3.0 + error_px[1], rot_deg=0.5)
    m = estimate_motion(f0, f1, CFG, HomographyPrior(wrong, confident=True))
    assert m.ok and m.status == MotionStatus.OK and m.prior_used == PriorUse.REJECTED
    assert mean_displacement_px(m.H, h_true, SIZE) < 0.5


def test_confident_prior_vetoes_lmeds_following_a_large_mover() -> None:
    """When most corners are on one big moving object, LMedS fits the object; the prior knows better."""
    rng = np.random.default_rng(9)
    h_bg, h_obj = homography(3.0, 2.0), homography(-15.0, 6.0)
    f0 = texture(rng)
    obj = np.zeros((H_PX, W), bool)
    obj[:, : int(0.7 * W)] = True
    f1 = np.where(warp(obj.astype(np.uint8), h_obj) > 0, warp(f0, h_obj), warp(f0, h_bg))
    alone = estimate_motion(f0, f1, CFG)
    assert alone.ok and mean_displacement_px(alone.H, h_obj, SIZE) < 1.0  # the breakdown is real
    m = estimate_motion(f0, f1, CFG, HomographyPrior(h_bg, confident=True))
    assert m.ok and m.prior_used == PriorUse.VETOED_ESTIMATE_USED_PRIOR
    np.testing.assert_allclose(m.H, h_bg)
    on_obj = apply_homography(h_obj, m.points_prev_px)[:, 0] < 0.7 * W - 20
    assert m.outlier_mask[on_obj].mean() > 0.95 and m.outlier_mask[~on_obj].mean() < 0.2
    # The same prior, not trusted, only seeds: LMedS keeps the object's motion.
    seeded = estimate_motion(f0, f1, CFG, HomographyPrior(h_bg, confident=False))
    assert seeded.prior_used == PriorUse.SEEDED and mean_displacement_px(seeded.H, h_obj, SIZE) < 1.0


def _blank_pairs() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(10)
    tex = texture(rng)
    ramp = np.tile(np.linspace(60, 200, W, dtype=np.float32), (H_PX, 1))
    smooth = np.clip(ramp + rng.normal(0, 0.5, (H_PX, W)), 0, 255).astype(np.uint8)
    black = np.zeros((H_PX, W), np.uint8)
    grey = np.full((H_PX, W, 3), (40, 160, 90), np.uint8)
    return {
        "black": (black, black),
        "single_colour_bgr": (grey, grey),
        "no_texture": (smooth, np.roll(smooth, 3, axis=1)),
        "textured_then_black": (tex, black),
        "different_sizes": (tex, cv2.resize(tex, (320, 240))),
    }


@pytest.mark.parametrize("name", list(_blank_pairs()))
def test_no_texture_gives_a_clean_no_estimate(name: str) -> None:
    f0, f1 = _blank_pairs()[name]
    m = estimate_motion(f0, f1, CFG)
    assert not m.ok and m.H is None and m.status != MotionStatus.OK
    assert not m.outlier_mask.any() and np.isnan(m.sigma_px)
    expected = {
        "black": MotionStatus.TOO_FEW_FEATURES,
        "single_colour_bgr": MotionStatus.TOO_FEW_FEATURES,
        "no_texture": MotionStatus.TOO_FEW_FEATURES,
        "different_sizes": MotionStatus.SIZE_MISMATCH,
    }
    if name in expected:
        assert m.status == expected[name]


def test_confident_prior_stands_in_without_texture_and_a_doubtful_one_does_not() -> None:
    black = np.zeros((H_PX, W), np.uint8)
    h_prior = homography(5.0, 1.0, rot_deg=0.3)
    m = estimate_motion(black, black, CFG, HomographyPrior(h_prior, confident=True))
    assert m.ok and m.prior_used == PriorUse.STOOD_IN and m.status == MotionStatus.TOO_FEW_FEATURES
    np.testing.assert_allclose(m.H, h_prior)
    m = estimate_motion(black, black, CFG, HomographyPrior(h_prior, confident=False))
    assert not m.ok and m.H is None and m.prior_used == PriorUse.SEEDED


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match="uint8"):
        estimate_motion(np.zeros((48, 64), np.float32), np.zeros((48, 64), np.float32), CFG)
    with pytest.raises(ValueError, match="HomographyPrior.H"):
        HomographyPrior(np.eye(2))


def test_each_tracked_corner_reports_along_which_direction_it_could_slide() -> None:
    """``MotionEstimate.structure``: per tracked corner its edge normal and λmin/λmax. FAST fires
    on the pixel staircase of a slanted straight edge, where the ratio is small and the normal
    crosses the edge; corners in texture are nearer isotropic."""
    rng = np.random.default_rng(3)
    f0 = texture(rng)
    cv2.fillConvexPoly(f0, np.array([[100, 200], [540, 244], [540, 324], [100, 280]], np.int32), 60)  # slope 0.1
    m = estimate_motion(f0, warp(f0, homography(2.0, 1.0)), CFG)
    s, p = m.structure, m.points_prev_px
    assert s.shape == (len(p), 3)
    np.testing.assert_allclose(np.linalg.norm(s[:, :2], axis=1), 1.0, atol=1e-9)
    assert (s[:, 2] >= 0).all() and (s[:, 2] <= 1).all()
    on_edge = (np.abs(p[:, 1] - (200 + 0.1 * (p[:, 0] - 100))) < 2) & (p[:, 0] > 130) & (p[:, 0] < 510)
    textured = (p[:, 1] < 150) | (p[:, 1] > 380)
    assert on_edge.sum() >= 3  # measured 5
    across = np.array([-0.1, 1.0]) / np.hypot(0.1, 1.0)
    assert np.median(np.abs(s[on_edge, :2] @ across)) > 0.9  # measured 0.96
    assert np.median(s[on_edge, 2]) < 0.35 < np.median(s[textured, 2])  # measured 0.26 and 0.54
    with pytest.raises(ValueError, match="MotionEstimate.structure"):
        replace(m, structure=s[:-1])
