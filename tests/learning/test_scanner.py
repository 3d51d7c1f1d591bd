import numpy as np
import pytest

from tracking.learning.config import ScannerConfig
from tracking.learning.patches import prepare
from tracking.learning.scanner import (build_grid, chunk, count_windows, expand_box, level_range, n_chunks,
                                       nearest_level, restrict, restrict_chunk, window_variance)

CFG = ScannerConfig(k_min=-2, k_max=1, min_window_px=8)


def all_windows(grid):
    out = []
    for lv in grid.levels:
        for y in lv.ys_px:
            for x in lv.xs_px:
                out.append((x, y, lv.w_px, lv.h_px))
    return np.array(out)


def test_grid_sizes_steps_and_counts():
    g = build_grid((20, 10), (100, 80), CFG)
    # k=-2: 13.9 x 6.9 -> 14 x 7 is below min_window_px and dropped.
    assert [lv.k for lv in g.levels] == [-1, 0, 1]
    assert [(lv.w_px, lv.h_px) for lv in g.levels] == [(17, 8), (20, 10), (24, 12)]
    assert [(lv.step_x_px, lv.step_y_px) for lv in g.levels] == [(2, 1), (2, 1), (2, 1)]
    assert [(len(lv.xs_px), len(lv.ys_px)) for lv in g.levels] == [(42, 73), (41, 71), (39, 69)]
    assert g.n_windows == 42 * 73 + 41 * 71 + 39 * 69
    big = build_grid((50, 40), (400, 300), ScannerConfig(k_min=-3, k_max=3))
    for lv in big.levels:
        assert lv.step_x_px == round(0.1 * lv.w_px) and lv.step_y_px == round(0.1 * lv.h_px)
        assert lv.w_px == round(50 * 1.2 ** lv.k) and lv.h_px == round(40 * 1.2 ** lv.k)
        assert lv.xs_px[-1] + lv.w_px <= 400 and lv.xs_px[-1] + lv.step_x_px + lv.w_px > 400


def test_nearest_level_and_range():
    g = build_grid((20, 10), (100, 80), CFG)
    assert g.levels[nearest_level(g, (20, 10))].k == 0
    assert g.levels[nearest_level(g, (25, 12))].k == 1
    assert list(level_range(g, (20, 10), 1)) == [0, 1, 2]
    assert list(level_range(g, (24, 12), 1)) == [1, 2]


def test_restrict_equals_brute_force_filter():
    g = build_grid((20, 10), (100, 80), CFG)
    full = all_windows(g)
    region = np.array([13.5, 20.2, 41.0, 30.0])
    w = restrict(g, region)
    inside = ((full[:, 0] >= region[0]) & (full[:, 1] >= region[1])
              & (full[:, 0] + full[:, 2] <= region[0] + region[2]) & (full[:, 1] + full[:, 3] <= region[1] + region[3]))
    assert len(w) > 0
    assert set(map(tuple, w.xywh_px.tolist())) == set(map(tuple, full[inside].tolist()))
    assert len(restrict(g, None)) == g.n_windows
    assert set(restrict(g, region, levels=[1]).level.tolist()) == {1}
    capped = restrict(g, None, max_windows=100)
    assert len(capped) == 100 and len(np.unique(capped.xywh_px, axis=0)) == 100


def test_chunks_partition_the_windows():
    g = build_grid((20, 10), (100, 80), CFG)
    w = restrict(g, None)
    n = n_chunks(len(w), 1000)
    assert n == -(-len(w) // 1000)
    parts = [chunk(w, k, n) for k in range(n)]
    assert all(len(p) <= 1000 for p in parts)
    joined = np.concatenate([p.xywh_px for p in parts])
    assert len(joined) == len(w) and len(np.unique(joined, axis=0)) == len(w)
    with pytest.raises(ValueError):
        chunk(w, n, n)


@pytest.mark.parametrize("region", [None, (13.5, 20.2, 41.0, 30.0), (90.0, 70.0, 5.0, 5.0)])
@pytest.mark.parametrize("levels", [None, range(1, 3), [2]])
def test_a_chunk_built_alone_is_the_chunk_of_all_windows(region, levels):
    """What the full-frame scan builds each frame: the same windows, in the same order, with
    the same levels, as cutting the chunk out of every window of the region; the count too."""
    g = build_grid((20, 10), (100, 80), CFG)
    w = restrict(g, region, levels)
    assert count_windows(g, region, levels) == len(w)
    for n in (1, 3, 7, len(w) + 2):
        for k in range(n):
            part, direct = chunk(w, k, n), restrict_chunk(g, region, levels, k, n)
            assert np.array_equal(direct.xywh_px, part.xywh_px) and np.array_equal(direct.level, part.level)
            assert direct.xywh_px.dtype == part.xywh_px.dtype and direct.level.dtype == part.level.dtype
    with pytest.raises(ValueError):
        restrict_chunk(g, region, levels, 3, 3)


def test_integral_variance_equals_numpy_var():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (80, 100), dtype=np.uint8)
    g = build_grid((20, 10), (100, 80), CFG)
    region = (10, 5, 90, 70)
    pf = prepare(img, 1.0, region)
    w = restrict(g, np.array([10, 5, 80, 65]))
    var = window_variance(pf, w)
    ref = np.array([img[y:y + h, x:x + ww].astype(float).var() for x, y, ww, h in w.xywh_px])
    np.testing.assert_allclose(var, ref, rtol=1e-9, atol=1e-6)
    with pytest.raises(ValueError):
        window_variance(pf, np.array([[0, 0, 20, 10]]))


def test_expand_box_clips_to_image():
    b = expand_box(np.array([0, 0, 10, 10]), 3.0, (100, 100))
    np.testing.assert_allclose(b, [0, 0, 20, 20])
