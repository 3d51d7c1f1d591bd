"""Synthetic aerial-like scenes for the learning tests: textured ground, car-like patches."""

from __future__ import annotations

import cv2
import numpy as np


def ground(rng: np.random.Generator, shape: tuple[int, int] = (240, 320), sigma_px: float = 2.0,
           mean: float = 110.0, sd: float = 20.0) -> np.ndarray:
    """Smoothed noise: texture at a few-pixel scale, like tarmac or grass from altitude."""
    g = cv2.GaussianBlur(rng.normal(0.0, 1.0, shape).astype(np.float32), (0, 0), sigma_px)
    g = (g - g.mean()) / g.std() * sd + mean
    return np.clip(g, 0, 255).astype(np.uint8)


def car(rng: np.random.Generator, w: int = 30, h: int = 18, body: float = 60.0, glass: float = 200.0,
        roof: float = 150.0, noise: float = 8.0) -> np.ndarray:
    """A top-down car: dark body, bright windshield band, lighter roof, its own fine texture."""
    c = np.full((h, w), body, np.float32)
    c[:, int(w * 0.3):int(w * 0.45)] = glass
    c[2:-2, int(w * 0.7):-2] = roof
    c += cv2.GaussianBlur(rng.normal(0.0, noise, (h, w)).astype(np.float32), (0, 0), 0.7)
    return np.clip(c, 0, 255).astype(np.uint8)


def paste(background: np.ndarray, *items: tuple[np.ndarray, tuple[int, int]]) -> np.ndarray:
    """Copy of ``background`` with each (patch, (x, y)) pasted at its top-left corner."""
    f = background.copy()
    for p, (x, y) in items:
        f[y:y + p.shape[0], x:x + p.shape[1]] = p
    return f


def box(patch: np.ndarray, xy: tuple[int, int]) -> np.ndarray:
    return np.array([xy[0], xy[1], patch.shape[1], patch.shape[0]], float)


def lookalike(rng: np.random.Generator, w: int = 30, h: int = 18) -> np.ndarray:
    """The car's layout with a different, coarser texture: a neighbour of the same model."""
    c = car(rng, w, h, noise=0).astype(np.float32)
    blobs = cv2.GaussianBlur(rng.normal(0.0, 1.0, (h, w)).astype(np.float32), (0, 0), 2.0)
    c += blobs / blobs.std() * 35
    return np.clip(c, 0, 255).astype(np.uint8)
