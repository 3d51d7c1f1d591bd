import dataclasses

import pytest

from tracking.learning.config import (ExpertConfig, FernConfig, FlowConfig, LearningConfig, NNConfig,
                                      PatchConfig, ReacquireConfig, ScannerConfig)


def test_defaults_are_valid_and_frozen():
    cfg = LearningConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.min_var_frac = 0.1  # type: ignore[misc]


@pytest.mark.parametrize("cls, field, value, allowed", [
    (PatchConfig, "nn_patch_px", 2, "[4, 64]"),
    (PatchConfig, "n_nn_warps", 50, "n_warps=20"),
    (ScannerConfig, "step_frac", 0.0, "(0, 1]"),
    (ScannerConfig, "scale_step", 1.0, "(1, 2]"),
    (FernConfig, "depth", 0, "[1, 16]"),
    (NNConfig, "form", "cosine", "'ratio' or 'distance'"),
    (NNConfig, "n_protected", 100, "max_positives=100"),
    (ExpertConfig, "n_iou", 0.7, "p_iou=0.6"),
    (ExpertConfig, "birth_n_iou", 0.7, "p_iou=0.6"),
    (FlowConfig, "win_px", 8, "odd"),
    (FlowConfig, "ground_speed_ratio", 1.0, "in (0, 1) or None"),
    (FlowConfig, "ground_min_travel_px_s", -1.0, "a finite number >= 0"),
    (LearningConfig, "min_var_frac", 1.5, "[0, 1]"),
    (LearningConfig, "max_lessons_per_frame", -1, "0 = no limit"),
    (LearningConfig, "max_births_per_frame", 1.5, "an int >= 0"),
    (LearningConfig, "birth_on_leaving_edge_px", -1.0, "a finite number >= 0 or None"),
    (ReacquireConfig, "scan_min_similarity", 1.0, "[0, 1)"),
    (ReacquireConfig, "scan_defer_to_nearer", 1, "a bool"),
    (ReacquireConfig, "claim_similarity_margin", -0.1, "a number >= 0"),
    (ReacquireConfig, "claim_near_boxes", float("inf"), "a finite number >= 0"),
    (ReacquireConfig, "claim_near_min_similarity", 1.0, "in [0, 1)"),
    (ReacquireConfig, "claim_distinct_ratio", 0.5, "a finite number >= 1"),
    (ReacquireConfig, "claim_position_decides", 1, "a bool"),
    (ReacquireConfig, "claim_max_area_ratio", 0.5, "a number >= 1"),
    (ReacquireConfig, "claim_max_heading_deg", 200.0, "in [0, 180]"),
    (ReacquireConfig, "claim_heading_min_speed_px", float("nan"), "a finite number >= 0"),
    (ReacquireConfig, "ground_reckoning_edge_px", -1.0, "None or a finite number >= 0"),
    (ReacquireConfig, "ground_reckoning_edge_px", float("inf"), "None or a finite number >= 0"),
])
def test_errors_name_field_value_and_range(cls, field, value, allowed):
    with pytest.raises(ValueError) as e:
        cls(**{field: value})
    msg = str(e.value)
    assert f"{cls.__name__}.{field}" in msg and repr(value) in msg and allowed in msg
