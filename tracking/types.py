"""Small typed values that join the pipeline stages (units in names)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Frame", "Detections", "MotionEstimate"]


@dataclass(frozen=True, slots=True)
class Frame:
    """One image with its source index and capture time (monotonic clock of the source)."""

    index: int
    t_ns: int
    image_bgr: np.ndarray

    def __post_init__(self) -> None:
        img = self.image_bgr
        if not isinstance(img, np.ndarray) or img.ndim not in (2, 3) or img.dtype != np.uint8:
            raise ValueError(
                "Frame.image_bgr: expected a uint8 array of shape (h, w) or (h, w, 3), got "
                f"{getattr(img, 'dtype', type(img))} {getattr(img, 'shape', '')}"
            )


@dataclass(frozen=True, slots=True)
class Detections:
    """Structure of arrays: one row per detected moving blob."""

    xywh_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    score: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_points: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    # Mean residual flow of each blob's corners (px/frame): its own motion over the ground, in
    # the image. None where nothing measured it; a NaN row for a box carried, not measured.
    flow_px: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.xywh_px)
        if np.shape(self.xywh_px) != (n, 4):
            raise ValueError(f"Detections.xywh_px: expected shape (n, 4), got {np.shape(self.xywh_px)}")
        if self.flow_px is not None and np.shape(self.flow_px) != (n, 2):
            raise ValueError(f"Detections.flow_px: expected shape ({n}, 2) or None, got {np.shape(self.flow_px)}")
        for name in ("score", "n_points"):
            if np.shape(getattr(self, name)) != (n,):
                raise ValueError(
                    f"Detections.{name}: expected shape ({n},), got {np.shape(getattr(self, name))}"
                )

    def __len__(self) -> int:
        return len(self.xywh_px)


@dataclass(frozen=True, slots=True)
class MotionEstimate:
    """Frame-to-frame background motion and the correspondences it was judged on.

    ``H`` maps previous-image pixels to current-image pixels (None: no usable estimate, then
    ``ok`` is False). Row i of ``points_prev_px``/``points_cur_px`` is one tracked corner;
    ``residual_px`` is its transfer error under ``H`` and ``outlier_mask`` marks residuals above
    k·sigma (eq. 1): the moving-target candidates. ``status`` is a ``tracking.motion.MotionStatus``
    (why vision did or did not produce ``H``), ``prior_used`` a ``tracking.motion.PriorUse``.
    ``structure`` (None: not measured) is row i's gradient structure in the previous image: the
    unit direction of its largest eigenvalue (the normal of an edge through it) and λmin/λmax
    (0 on a straight edge, 1 on an isotropic corner), as (n, 3) ``nx, ny, ratio``: along which
    direction LK could slide, what detection judges a cluster's motion by.
    """

    H: np.ndarray | None
    n_features: int
    n_inliers: int
    points_prev_px: np.ndarray
    points_cur_px: np.ndarray
    residual_px: np.ndarray
    outlier_mask: np.ndarray
    sigma_px: float
    prior_used: str
    status: str
    ok: bool
    structure: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.points_prev_px)
        shapes = {"points_prev_px": (n, 2), "points_cur_px": (n, 2), "residual_px": (n,),
                  "outlier_mask": (n,)}
        if self.structure is not None:
            shapes["structure"] = (n, 3)
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(
                    f"MotionEstimate.{name}: expected shape {shape}, got {np.shape(getattr(self, name))}"
                )
        if self.ok != (self.H is not None):
            raise ValueError(f"MotionEstimate.ok: must be True exactly when H is set, got ok={self.ok}")

    @property
    def outliers_cur_px(self) -> np.ndarray:
        """Current-frame positions of the outlier corners, (m, 2)."""
        return self.points_cur_px[self.outlier_mask]
