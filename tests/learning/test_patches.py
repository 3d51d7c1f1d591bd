import cv2
import numpy as np

from tracking.learning.config import PatchConfig
from tracking.learning.patches import nn_patches, prepare, warp_images, window_mean_var


def test_region_blur_equals_full_frame_blur_cropped():
    img = np.random.default_rng(0).integers(0, 256, (60, 80), dtype=np.uint8)
    full = prepare(img, 1.5)
    for region in [(10, 7, 50, 40), (0, 0, 30, 25), (60, 40, 80, 60)]:
        pf = prepare(img, 1.5, region)
        x0, y0, x1, y1 = region
        assert pf.origin_px == (x0, y0) and pf.grey.shape == (y1 - y0, x1 - x0)
        np.testing.assert_array_equal(pf.blurred, full.blurred[y0:y1, x0:x1])


def test_nn_patch_is_area_average_zero_mean_unit_variance():
    img = np.random.default_rng(1).integers(0, 256, (60, 80), dtype=np.uint8)
    pf = prepare(img, 1.0)
    win = np.array([[7, 4, 30, 45]])  # cells of 2 x 3 px: area averaging is a block mean
    p = nn_patches(pf, win, 15, unit_variance=False)[0]
    block = img[4:49, 7:37].astype(float).reshape(15, 3, 15, 2).mean(axis=(1, 3))
    np.testing.assert_allclose(p, block - block.mean(), atol=1e-4)
    q = nn_patches(pf, win, 15, unit_variance=True)[0]
    assert abs(q.mean()) < 1e-5 and abs(q.std() - 1) < 1e-4
    small = nn_patches(pf, np.array([[0, 0, 9, 6]]), 15)  # smaller than the patch: every cell >= 1 px
    assert np.isfinite(small).all() and small.std() > 0


def test_window_mean_var_matches_numpy():
    img = np.random.default_rng(2).integers(0, 256, (40, 50), dtype=np.uint8)
    pf = prepare(img, 0.0, (5, 5, 45, 35))
    m, v = window_mean_var(pf, np.array([[5, 5, 10, 10], [20, 12, 25, 23]]))
    np.testing.assert_allclose(m, [img[5:15, 5:15].mean(), img[12:35, 20:45].mean()])
    np.testing.assert_allclose(v, [img[5:15, 5:15].astype(float).var(), img[12:35, 20:45].astype(float).var()])


def test_warps_are_seeded_and_identity_without_ranges():
    img = np.random.default_rng(3).integers(0, 256, (40, 50), dtype=np.uint8)
    cfg = PatchConfig()
    a = warp_images(img, (25, 20), (20, 10), 5, np.random.default_rng(7), cfg)
    b = warp_images(img, (25, 20), (20, 10), 5, np.random.default_rng(7), cfg)
    assert a.shape == (5, 40, 50) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[0], a[1])
    still = PatchConfig(warp_max_angle_deg=0, warp_max_scale=0, warp_max_shift=0, warp_noise_grey=0)
    np.testing.assert_array_equal(warp_images(img, (25, 20), (20, 10), 2, np.random.default_rng(0), still)[1], img)


def test_warp_rotates_about_the_box_centre():
    img = np.zeros((41, 41), np.uint8)
    img[20, 30] = 255  # 10 px right of the centre
    cfg = PatchConfig(warp_max_angle_deg=45, warp_max_scale=0, warp_max_shift=0, warp_noise_grey=0)
    rng = np.random.default_rng(0)
    angle = np.random.default_rng(0).uniform(-45, 45)
    out = warp_images(img, (20, 20), (10, 10), 1, rng, cfg)[0]
    y, x = np.unravel_index(np.argmax(out), out.shape)
    ref = cv2.getRotationMatrix2D((20, 20), angle, 1.0) @ np.array([30, 20, 1.0])
    assert abs(x - ref[0]) <= 1 and abs(y - ref[1]) <= 1
