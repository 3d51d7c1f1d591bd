"""Config defaults follow PAPER.md, and bad values are refused with a message naming them."""

from __future__ import annotations

import dataclasses
import re

import pytest

from tracking.config import DetectConfig, MotionConfig


def test_defaults_are_the_papers() -> None:
    m, d = MotionConfig(), DetectConfig()
    assert m.k_sigma == 2.5
    assert (d.min_size_px, d.max_size_px) == (5.0, 150.0)
    # Measured deviations from the authors' eps 30 px / min points 2 (see DetectConfig).
    assert (d.eps_px, d.min_points) == (20.0, 3) and d.flow_weight > 0
    assert 5.0 <= d.border_margin_px <= 20.0
    assert d.confirm_hits == 4 and d.max_misses == 3  # "confirmed after > 3 frames, dropped after 3 missed"


@pytest.mark.parametrize(
    "cls, field, value, allowed",
    [
        (MotionConfig, "k_sigma", -1, "> 0"),
        (MotionConfig, "k_sigma", float("nan"), "> 0"),
        (MotionConfig, "fast_threshold", 0, "> 0"),
        (MotionConfig, "lk_win_px", 10, "odd"),
        (MotionConfig, "lk_max_level", -1, ">= 0"),
        (MotionConfig, "min_features", 4, ">= 5"),
        (MotionConfig, "min_tracked", 30, "min_features=20"),
        (MotionConfig, "max_sigma_px", 0.1, "min_sigma_px"),
        (MotionConfig, "prior_min_support", 1.5, "(0, 1]"),
        (DetectConfig, "eps_px", 0.0, "> 0"),
        (DetectConfig, "min_points", 0, ">= 1"),
        (DetectConfig, "pad_px", -2.0, ">= 0"),
        (DetectConfig, "max_size_px", 4.0, "min_size_px=5.0"),
        (DetectConfig, "window_frames", 3, "confirm_hits=4"),
        (DetectConfig, "match_dist_px", -5.0, "> 0"),
    ],
)
def test_bad_value_names_field_value_and_range(cls: type, field: str, value: object, allowed: str) -> None:
    with pytest.raises(ValueError) as err:
        cls(**{field: value})
    msg = str(err.value)
    assert msg.startswith(f"{cls.__name__}.{field} must be ")
    assert allowed in msg and msg.endswith(f"got {value!r}")


def test_configs_are_frozen_and_slotted() -> None:
    for cfg in (MotionConfig(), DetectConfig()):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(cfg, dataclasses.fields(cfg)[0].name, 1)
        assert not hasattr(cfg, "__dict__")
        assert dataclasses.replace(cfg) == cfg


def test_every_field_has_a_tradeoff_comment() -> None:
    import inspect

    import tracking.config as module

    src = inspect.getsource(module)
    for cls in (MotionConfig, DetectConfig):
        for f in dataclasses.fields(cls):
            assert re.search(rf"# [^\n]+\n\s+{f.name}:", src), f"{cls.__name__}.{f.name} has no comment"
