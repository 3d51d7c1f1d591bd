"""Prepared images, normalised patches and warped positives (paper §5.1).

A :class:`PreparedFrame` is a grey region of the frame (or the whole frame) with what the
cascade reads from it: the Gaussian-blurred image the ferns compare pixels in, and integral
images for window variances and area-resampled NN patches. Preparing only the search region
around each target costs tens of microseconds, where a full 640x480 frame costs ~1 ms.

All windows are integer ``xywh_px`` in frame pixels; a prepared region knows its origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from tracking.learning.config import PatchConfig

__all__ = [
    "PreparedFrame",
    "blur_margin_px",
    "prepare",
    "window_mean_var",
    "nn_patches",
    "warp_images",
]


@dataclass(frozen=True, slots=True)
class PreparedFrame:
    """A region of a grey frame, ready for scanning.

    ``origin_px`` is the region's top-left corner in frame pixels and ``frame_wh_px`` the whole
    frame's size. ``blurred`` equals the whole frame blurred and then cropped (the crop was
    blurred with a margin). ``isum``/``isqsum`` are ``cv2.integral2`` of ``grey``.
    """

    origin_px: tuple[int, int]
    frame_wh_px: tuple[int, int]
    grey: np.ndarray
    blurred: np.ndarray
    isum: np.ndarray
    isqsum: np.ndarray

    @property
    def xyxy_px(self) -> tuple[int, int, int, int]:
        """The region covered, in frame pixels (exclusive end)."""
        h, w = self.grey.shape
        return self.origin_px[0], self.origin_px[1], self.origin_px[0] + w, self.origin_px[1] + h

    def covers(self, windows_xywh_px: np.ndarray) -> bool:
        """Whether every window lies inside the prepared region."""
        b = np.asarray(windows_xywh_px).reshape(-1, 4)
        if len(b) == 0:
            return True
        x0, y0, x1, y1 = self.xyxy_px
        lo, hi = b[:, :2].min(axis=0), (b[:, :2] + b[:, 2:]).max(axis=0)
        return bool(lo[0] >= x0 and lo[1] >= y0 and hi[0] <= x1 and hi[1] <= y1)

    def covers_each(self, windows_xywh_px: np.ndarray) -> np.ndarray:
        """Per window: does it lie inside the prepared region? (n,) bool."""
        b = np.asarray(windows_xywh_px).reshape(-1, 4)
        x0, y0, x1, y1 = self.xyxy_px
        return (b[:, 0] >= x0) & (b[:, 1] >= y0) & (b[:, 0] + b[:, 2] <= x1) & (b[:, 1] + b[:, 3] <= y1)


def blur_margin_px(sigma_px: float) -> int:
    """Half the Gaussian kernel used for ``sigma_px`` (0: no blur)."""
    return 0 if sigma_px <= 0 else int(math.ceil(3.0 * sigma_px))


def prepare(grey: np.ndarray, blur_sigma_px: float,
            region_xyxy_px: tuple[int, int, int, int] | np.ndarray | None = None) -> PreparedFrame:
    """Blur and integrate ``grey`` (uint8, (h, w)) inside ``region_xyxy_px`` (None: everywhere).

    The region is clipped to the frame and rounded outwards to whole pixels.
    """
    g = np.asarray(grey)
    if g.ndim != 2 or g.dtype != np.uint8:
        raise ValueError(f"prepare: expected a uint8 (h, w) grey image, got {g.dtype} {g.shape}")
    fh, fw = g.shape
    if region_xyxy_px is None:
        x0, y0, x1, y1 = 0, 0, fw, fh
    else:
        r = np.asarray(region_xyxy_px, dtype=float).reshape(4)
        x0, y0 = max(0, int(math.floor(r[0]))), max(0, int(math.floor(r[1])))
        x1, y1 = min(fw, int(math.ceil(r[2]))), min(fh, int(math.ceil(r[3])))
        x1, y1 = max(x1, x0), max(y1, y0)
    crop = g[y0:y1, x0:x1]
    m = blur_margin_px(blur_sigma_px)
    if m == 0 or crop.size == 0:
        blurred = crop.copy()
    else:
        # Blur a crop with margin, so the result equals the full frame blurred, then cropped
        # (at the frame border both reflect the same pixels).
        bx0, by0, bx1, by1 = max(0, x0 - m), max(0, y0 - m), min(fw, x1 + m), min(fh, y1 + m)
        k = 2 * m + 1
        big = cv2.GaussianBlur(g[by0:by1, bx0:bx1], (k, k), blur_sigma_px, borderType=cv2.BORDER_REFLECT_101)
        blurred = np.ascontiguousarray(big[y0 - by0:y1 - by0, x0 - bx0:x1 - bx0])
    crop = np.ascontiguousarray(crop)
    if crop.size:
        isum, isqsum = cv2.integral2(crop, sdepth=cv2.CV_32S, sqdepth=cv2.CV_64F)
    else:
        isum = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.int32)
        isqsum = np.zeros_like(isum, dtype=np.float64)
    return PreparedFrame((x0, y0), (fw, fh), crop, blurred, isum, isqsum)


def _box_sums(table: np.ndarray, x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray) -> np.ndarray:
    """Sums over [x0, x1) x [y0, y1) from an integral table (any broadcastable index shapes)."""
    flat = table.ravel()
    s = table.shape[1]
    return (flat[y1 * s + x1].astype(np.float64) - flat[y0 * s + x1] - flat[y1 * s + x0] + flat[y0 * s + x0])


def _local(pf: PreparedFrame, windows_xywh_px: np.ndarray) -> tuple[np.ndarray, ...]:
    b = np.asarray(windows_xywh_px).reshape(-1, 4).astype(np.intp)
    x0, y0 = b[:, 0] - pf.origin_px[0], b[:, 1] - pf.origin_px[1]
    return x0, y0, b[:, 2], b[:, 3]


def window_mean_var(pf: PreparedFrame, windows_xywh_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grey-level mean and (population) variance of each window, from the integral images."""
    if not pf.covers(windows_xywh_px):
        raise ValueError("window_mean_var: windows reach outside the prepared region")
    x0, y0, w, h = _local(pf, windows_xywh_px)
    area = np.maximum(w * h, 1).astype(np.float64)
    mean = _box_sums(pf.isum, x0, y0, x0 + w, y0 + h) / area
    sq = _box_sums(pf.isqsum, x0, y0, x0 + w, y0 + h) / area
    return mean, np.maximum(sq - mean * mean, 0.0)


def _cell_edges(start: np.ndarray, size: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-window cell bounds [lo, hi) splitting ``size`` pixels into ``n`` cells, each >= 1 px."""
    i = np.arange(n + 1)
    e = start[:, None] + (i[None, :] * size[:, None]) // n
    lo = e[:, :-1]
    hi = np.maximum(e[:, 1:], lo + 1)
    return lo, np.minimum(hi, (start + np.maximum(size, 1))[:, None])


def nn_patches(pf: PreparedFrame, windows_xywh_px: np.ndarray, side_px: int = 15,
               unit_variance: bool = True) -> np.ndarray:
    """Windows resampled to ``side_px`` squares by area averaging, zero-mean, (n, side, side).

    Area averaging through the integral image is exact (no aliasing on large windows) and costs
    four look-ups per cell, vectorised over all windows; ``unit_variance`` also divides by the
    standard deviation (flat patches stay all zero).
    """
    if not pf.covers(windows_xywh_px):
        raise ValueError("nn_patches: windows reach outside the prepared region")
    x0, y0, w, h = _local(pf, windows_xywh_px)
    n = len(x0)
    if n == 0:
        return np.zeros((0, side_px, side_px), np.float32)
    xl, xh = _cell_edges(x0, w, side_px)
    yl, yh = _cell_edges(y0, h, side_px)
    sums = _box_sums(pf.isum, xl[:, None, :], yl[:, :, None], xh[:, None, :], yh[:, :, None])
    area = (xh - xl)[:, None, :] * (yh - yl)[:, :, None]
    p = sums / area
    p -= p.mean(axis=(1, 2), keepdims=True)
    if unit_variance:
        sd = p.std(axis=(1, 2), keepdims=True)
        p = np.divide(p, sd, out=np.zeros_like(p), where=sd > 1e-9)
    return p.astype(np.float32)


def warp_images(grey: np.ndarray, center_xy_px: tuple[float, float], box_wh_px: tuple[float, float],
                n: int, rng: np.random.Generator, config: PatchConfig) -> np.ndarray:
    """``n`` random similarity warps of ``grey`` about the box centre, plus noise, (n, h, w) uint8.

    The box stays where it was, its content rotated, scaled and shifted: the windows around the
    box in each warp are positives for a target seen in slightly different poses. One
    ``cv2.warpAffine`` per sample on a region the caller cropped (a few dozen per birth).
    """
    g = np.asarray(grey, dtype=np.uint8)
    h, w = g.shape
    out = np.empty((n, h, w), np.uint8)
    if n == 0:
        return out
    angle = rng.uniform(-config.warp_max_angle_deg, config.warp_max_angle_deg, n)
    scale = 1.0 + rng.uniform(-config.warp_max_scale, config.warp_max_scale, n)
    shift = rng.uniform(-1.0, 1.0, (n, 2)) * config.warp_max_shift * np.asarray(box_wh_px, float)
    noise = rng.normal(0.0, config.warp_noise_grey, (n, h, w)) if config.warp_noise_grey > 0 else None
    c = (float(center_xy_px[0]), float(center_xy_px[1]))
    for i in range(n):
        m = cv2.getRotationMatrix2D(c, float(angle[i]), float(scale[i]))
        m[:, 2] += shift[i]
        warped = cv2.warpAffine(g, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        if noise is not None:
            warped = np.clip(warped + noise[i], 0, 255).astype(np.uint8)
        out[i] = warped
    return out
