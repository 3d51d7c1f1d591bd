"""Camera image effects: exposure over time, vignetting, blur, sensor noise, compression."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["EffectsConfig", "vignette_map", "exposure_gain", "apply_effects"]


@dataclass(frozen=True, slots=True)
class EffectsConfig:
    """Sensor and optics; all zero gives the clean render the ground-truth tests compare."""

    noise_sigma: float = 2.0  # grey levels, Gaussian per pixel and channel
    blur_sigma_px: float = 0.5  # optics; raising it removes the fine texture FAST relies on
    vignetting: float = 0.25  # fractional darkening in the image corners
    exposure_knots: tuple[tuple[float, float], ...] = ((0.0, 1.0),)  # (t_s, gain), cosine-eased
    exposure_time_s: float = 0.004  # shutter time, for motion blur under fast pans
    jpeg_quality: int = 0  # 0 = no compression in the render itself

    def __post_init__(self) -> None:
        for name in ("noise_sigma", "blur_sigma_px", "exposure_time_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"EffectsConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.vignetting < 1:
            raise ValueError(f"EffectsConfig.vignetting must be in [0, 1), got {self.vignetting}")
        if not (self.jpeg_quality == 0 or 1 <= self.jpeg_quality <= 100):
            raise ValueError(f"EffectsConfig.jpeg_quality must be 0 or 1..100, got {self.jpeg_quality}")
        if any(g <= 0 for _, g in self.exposure_knots):
            raise ValueError("EffectsConfig.exposure_knots: gains must be > 0")

    @classmethod
    def clean(cls) -> "EffectsConfig":
        return cls(noise_sigma=0.0, blur_sigma_px=0.0, vignetting=0.0, exposure_time_s=0.0)


def vignette_map(width_px: int, height_px: int, strength: float) -> np.ndarray:
    """Per-pixel gain (h, w, 1), 1 at the centre falling to ``1 - strength`` in the corners."""
    y, x = np.mgrid[0:height_px, 0:width_px].astype(np.float32)
    r2 = ((x - width_px / 2) ** 2 + (y - height_px / 2) ** 2) / ((width_px / 2) ** 2 + (height_px / 2) ** 2)
    return (1.0 - strength * r2)[..., None].astype(np.float32)


def exposure_gain(cfg: EffectsConfig, t_s: float) -> float:
    ts = np.array([k[0] for k in cfg.exposure_knots])
    gs = np.array([k[1] for k in cfg.exposure_knots])
    if len(ts) == 1 or t_s <= ts[0]:
        return float(gs[0])
    if t_s >= ts[-1]:
        return float(gs[-1])
    i = int(np.searchsorted(ts, t_s) - 1)
    f = 0.5 - 0.5 * np.cos(np.pi * (t_s - ts[i]) / (ts[i + 1] - ts[i]))
    return float(gs[i] + f * (gs[i + 1] - gs[i]))


def _motion_kernel(blur_px: np.ndarray) -> np.ndarray | None:
    length = float(np.hypot(*blur_px))
    if length < 1.5:
        return None
    n = int(np.ceil(length)) | 1
    k = np.zeros((n, n), np.float32)
    c = n // 2
    d = blur_px / length
    for s in np.linspace(-length / 2, length / 2, 2 * n):
        k[int(round(c + s * d[1])), int(round(c + s * d[0]))] = 1.0
    return k / k.sum()


def apply_effects(
    image_bgr: np.ndarray,
    cfg: EffectsConfig,
    t_s: float,
    rng: np.random.Generator,
    vignette: np.ndarray | None,
    motion_blur_px: np.ndarray | None = None,
) -> np.ndarray:
    """The sensor's view of a clean render; deterministic given ``rng``."""
    img = image_bgr
    if motion_blur_px is not None:
        k = _motion_kernel(np.asarray(motion_blur_px, dtype=float))
        if k is not None:
            img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REFLECT)
    if cfg.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), cfg.blur_sigma_px)
    gain = exposure_gain(cfg, t_s)
    f = img.astype(np.float32)
    if vignette is not None:
        f *= vignette * gain
    elif gain != 1.0:
        f *= gain
    if cfg.noise_sigma > 0:
        f += rng.standard_normal(f.shape, dtype=np.float32) * np.float32(cfg.noise_sigma)
    out = np.clip(f, 0, 255).astype(np.uint8)
    if cfg.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out
