"""P-N learning per target (paper §5): patches, scanner, ferns, NN/Parzen, experts, cascade.

Pure functions and scikit-learn-style learners; no I/O. The pipeline owns one
:class:`TargetModel` per track and plugs :func:`search_fn` into ``Tracker.update``.
"""

from tracking.learning.cascade import CascadeResult, LearnReport, TargetModel, snap_box
from tracking.learning.config import (
    ExpertConfig,
    FernConfig,
    FlowConfig,
    LearningConfig,
    NNConfig,
    PatchConfig,
    ScannerConfig,
)
from tracking.learning.experts import (
    iou_with,
    n_expert,
    near_other_windows,
    nearest_others,
    other_target_negatives,
    p_expert,
    should_learn,
    training_set,
)
from tracking.learning.ferns import FernEnsemble
from tracking.learning.flow import median_flow
from tracking.learning.nn import NNClassifier, PatchSet, parzen_weight, relative_similarity
from tracking.learning.patches import PreparedFrame, nn_patches, prepare, warp_images, window_mean_var
from tracking.learning.scanner import WindowGrid, Windows, build_grid, chunk, restrict, window_variance
from tracking.learning.search import locate, recapture, search_fn

__all__ = [
    "CascadeResult", "LearnReport", "TargetModel", "snap_box",
    "ExpertConfig", "FernConfig", "FlowConfig", "LearningConfig", "NNConfig", "PatchConfig", "ScannerConfig",
    "iou_with", "n_expert", "near_other_windows", "nearest_others", "other_target_negatives", "p_expert",
    "should_learn", "training_set",
    "FernEnsemble", "median_flow", "NNClassifier", "PatchSet", "parzen_weight", "relative_similarity",
    "PreparedFrame", "nn_patches", "prepare", "warp_images", "window_mean_var",
    "WindowGrid", "Windows", "build_grid", "chunk", "restrict", "window_variance",
    "locate", "recapture", "search_fn",
]
