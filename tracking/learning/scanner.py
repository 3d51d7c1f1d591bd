"""Sliding-window grid over scales and positions (paper §5.1, TLD-like).

Built once per target (birth box size) and image size: level k has windows of
``round(birth_wh * scale_step^k)`` on a lattice with steps of ``step_frac`` of the window
size. Each level keeps only its x and y lattices, so a grid covering a whole frame costs a few
kilobytes and :func:`restrict` to a region is two ``searchsorted`` per level, not a scan of
every window. Windows on one lattice are the same in every frame, which keeps fern leaves
comparable from frame to frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tracking.learning.config import ScannerConfig
from tracking.learning.patches import PreparedFrame, window_mean_var

__all__ = [
    "ScaleLevel",
    "WindowGrid",
    "Windows",
    "build_grid",
    "nearest_level",
    "level_range",
    "restrict",
    "restrict_chunk",
    "count_windows",
    "chunk",
    "n_chunks",
    "expand_box",
    "window_variance",
]


@dataclass(frozen=True, slots=True)
class ScaleLevel:
    """One scale: window size, steps and the lattice of top-left corners (frame px)."""

    k: int
    w_px: int
    h_px: int
    step_x_px: int
    step_y_px: int
    xs_px: np.ndarray
    ys_px: np.ndarray

    @property
    def n_windows(self) -> int:
        return len(self.xs_px) * len(self.ys_px)


@dataclass(frozen=True, slots=True)
class WindowGrid:
    """All scale levels for one target size in one image size, smallest windows first."""

    base_wh_px: tuple[int, int]
    image_wh_px: tuple[int, int]
    levels: tuple[ScaleLevel, ...]

    @property
    def n_windows(self) -> int:
        return sum(lv.n_windows for lv in self.levels)


@dataclass(frozen=True, slots=True)
class Windows:
    """A set of grid windows: ``xywh_px`` (n, 4) int, ``level`` (n,) index into ``grid.levels``."""

    xywh_px: np.ndarray
    level: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.xywh_px)
        if np.shape(self.xywh_px) != (n, 4) or np.shape(self.level) != (n,):
            raise ValueError(f"Windows: expected xywh_px (n, 4) and level (n,), got "
                             f"{np.shape(self.xywh_px)} and {np.shape(self.level)}")

    def __len__(self) -> int:
        return len(self.xywh_px)

    def take(self, idx: np.ndarray) -> "Windows":
        return Windows(self.xywh_px[idx], self.level[idx])

    @staticmethod
    def empty() -> "Windows":
        return Windows(np.zeros((0, 4), np.int32), np.zeros(0, np.int16))


def build_grid(box_wh_px: tuple[float, float], image_wh_px: tuple[int, int], config: ScannerConfig) -> WindowGrid:
    """The grid for a target of birth size ``box_wh_px`` in images of ``image_wh_px``."""
    bw, bh = float(box_wh_px[0]), float(box_wh_px[1])
    iw, ih = int(image_wh_px[0]), int(image_wh_px[1])
    if not (bw > 0 and bh > 0 and iw > 0 and ih > 0):
        raise ValueError(f"build_grid: box and image sizes must be > 0, got {box_wh_px} and {image_wh_px}")
    levels = []
    for k in range(config.k_min, config.k_max + 1):
        s = config.scale_step ** k
        w, h = int(round(bw * s)), int(round(bh * s))
        if min(w, h) < config.min_window_px or w > iw or h > ih:
            continue
        sx, sy = max(1, int(round(config.step_frac * w))), max(1, int(round(config.step_frac * h)))
        xs = np.arange(0, iw - w + 1, sx, dtype=np.int32)
        ys = np.arange(0, ih - h + 1, sy, dtype=np.int32)
        levels.append(ScaleLevel(k, w, h, sx, sy, xs, ys))
    return WindowGrid((int(round(bw)), int(round(bh))), (iw, ih), tuple(levels))


def nearest_level(grid: WindowGrid, wh_px: tuple[float, float]) -> int:
    """Index of the level whose window area is closest (in log scale) to ``wh_px``'s."""
    if not grid.levels:
        raise ValueError("nearest_level: the grid has no levels (box smaller than min_window_px?)")
    a = math.log(max(float(wh_px[0]) * float(wh_px[1]), 1e-9))
    return int(np.argmin([abs(math.log(lv.w_px * lv.h_px) - a) for lv in grid.levels]))


def level_range(grid: WindowGrid, wh_px: tuple[float, float], each_side: int) -> range:
    """Levels within ``each_side`` of the one nearest ``wh_px``."""
    c = nearest_level(grid, wh_px)
    return range(max(0, c - each_side), min(len(grid.levels), c + each_side + 1))


def expand_box(xywh_px: np.ndarray | tuple[float, ...], factor: float,
               image_wh_px: tuple[int, int] | None = None) -> np.ndarray:
    """The box scaled by ``factor`` about its centre (clipped to the image if given), xywh."""
    x, y, w, h = (float(v) for v in np.asarray(xywh_px, float).reshape(4))
    cx, cy, nw, nh = x + w / 2, y + h / 2, w * factor, h * factor
    x0, y0, x1, y1 = cx - nw / 2, cy - nh / 2, cx + nw / 2, cy + nh / 2
    if image_wh_px is not None:
        x0, y0 = max(0.0, x0), max(0.0, y0)
        x1, y1 = min(float(image_wh_px[0]), x1), min(float(image_wh_px[1]), y1)
    return np.array([x0, y0, max(0.0, x1 - x0), max(0.0, y1 - y0)])


def _spans(grid: WindowGrid, region_xywh_px: np.ndarray | tuple[float, ...] | None,
           levels: range | list[int] | None) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Per level of ``levels`` with windows wholly inside the region: (level, xs, ys) lattices."""
    if region_xywh_px is None:
        rx0, ry0, rx1, ry1 = 0.0, 0.0, float(grid.image_wh_px[0]), float(grid.image_wh_px[1])
    else:
        x, y, w, h = (float(v) for v in np.asarray(region_xywh_px, float).reshape(4))
        rx0, ry0, rx1, ry1 = x, y, x + w, y + h
    out = []
    for i in range(len(grid.levels)) if levels is None else levels:
        lv = grid.levels[i]
        xs = lv.xs_px[np.searchsorted(lv.xs_px, rx0, "left"):np.searchsorted(lv.xs_px, rx1 - lv.w_px, "right")]
        ys = lv.ys_px[np.searchsorted(lv.ys_px, ry0, "left"):np.searchsorted(lv.ys_px, ry1 - lv.h_px, "right")]
        if len(xs) and len(ys):
            out.append((i, xs, ys))
    return out


def restrict(grid: WindowGrid, region_xywh_px: np.ndarray | tuple[float, ...] | None = None,
             levels: range | list[int] | None = None, max_windows: int | None = None) -> Windows:
    """Windows of ``levels`` (None: all) lying wholly inside the region (None: the whole frame),
    level by level, each row by row (y, then x).

    ``max_windows`` caps the result by an even stride over it (coarser sampling everywhere,
    rather than dropping a part of the region).
    """
    boxes, lv_ids = [], []
    for i, xs, ys in _spans(grid, region_xywh_px, levels):
        lv = grid.levels[i]
        b = np.empty((len(ys), len(xs), 4), np.int32)
        b[..., 0] = xs[None, :]
        b[..., 1] = ys[:, None]
        b[..., 2] = lv.w_px
        b[..., 3] = lv.h_px
        boxes.append(b.reshape(-1, 4))
        lv_ids.append(np.full(len(xs) * len(ys), i, np.int16))
    if not boxes:
        return Windows.empty()
    out = Windows(np.concatenate(boxes), np.concatenate(lv_ids))
    if max_windows is not None and len(out) > max_windows:
        out = out.take(np.linspace(0, len(out) - 1, max_windows).round().astype(np.intp))
    return out


def count_windows(grid: WindowGrid, region_xywh_px: np.ndarray | tuple[float, ...] | None = None,
                  levels: range | list[int] | None = None) -> int:
    """``len(restrict(grid, region_xywh_px, levels))``, without building the windows."""
    return sum(len(xs) * len(ys) for _, xs, ys in _spans(grid, region_xywh_px, levels))


def restrict_chunk(grid: WindowGrid, region_xywh_px: np.ndarray | tuple[float, ...] | None,
                   levels: range | list[int] | None, k: int, n_chunks_total: int) -> Windows:
    """``chunk(restrict(grid, region_xywh_px, levels), k, n_chunks_total)``, building only that
    chunk's windows: for a car (20x10 px at 640x480) the frame holds ~440k windows on three
    levels, 73 chunks of 6000, and making them all each frame cost more than scanning the chunk."""
    if n_chunks_total < 1 or not 0 <= k < n_chunks_total:
        raise ValueError(f"restrict_chunk: need 0 <= k < n_chunks, got k={k}, n_chunks={n_chunks_total}")
    spans = _spans(grid, region_xywh_px, levels)
    starts = np.cumsum([0] + [len(xs) * len(ys) for _, xs, ys in spans])
    g = np.arange(k, starts[-1], n_chunks_total)  # indices into what restrict would return
    out = np.empty((len(g), 4), np.int32)
    lv_ids = np.empty(len(g), np.int16)
    cut = np.searchsorted(g, starts)
    for (i, xs, ys), a, b, s0 in zip(spans, cut[:-1], cut[1:], starts[:-1]):
        yi, xi = np.divmod(g[a:b] - s0, len(xs))
        out[a:b, 0], out[a:b, 1] = xs[xi], ys[yi]
        out[a:b, 2], out[a:b, 3] = grid.levels[i].w_px, grid.levels[i].h_px
        lv_ids[a:b] = i
    return Windows(out, lv_ids)


def n_chunks(n_windows: int, max_per_chunk: int) -> int:
    """How many chunks of at most ``max_per_chunk`` windows cover ``n_windows``."""
    return max(1, -(-int(n_windows) // int(max_per_chunk)))


def chunk(windows: Windows, k: int, n_chunks_total: int) -> Windows:
    """The k-th of ``n_chunks_total`` interleaved chunks (every n-th window from k).

    Interleaving spreads each chunk over the whole frame and all scales, so a target anywhere
    has a chance in every frame of a multi-frame scan, and the n chunks together are all windows.
    """
    if n_chunks_total < 1 or not 0 <= k < n_chunks_total:
        raise ValueError(f"chunk: need 0 <= k < n_chunks, got k={k}, n_chunks={n_chunks_total}")
    return windows.take(np.arange(k, len(windows), n_chunks_total))


def window_variance(pf: PreparedFrame, windows: Windows | np.ndarray) -> np.ndarray:
    """Grey-level variance of each window (integral images of ``pf``)."""
    b = windows.xywh_px if isinstance(windows, Windows) else windows
    return window_mean_var(pf, b)[1]
