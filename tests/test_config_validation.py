"""A checkpoint's config is validated on load, with messages naming the field."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from litematch_sdk.core.config import MAX_WIDTH, LiteMatchConfig, config_errors
from litematch_sdk.weights import WeightsError, load_model, read_checkpoint
from litematch_sdk.weights.checkpoint import FORMAT


@pytest.mark.parametrize("field, value, message", [
    ("downsample", 0, "downsample must be a whole number >= 1, got 0"),
    ("downsample", 8, "downsample must be 4 (the encoders reach 1/4 resolution), got 8"),
    ("e1_heads", 0, "e1_heads must be a whole number >= 1, got 0"),
    ("e1_heads", 5, "e1_heads (5) must divide feat_dim (96)"),
    ("feat_dim", "abc", "feat_dim must be a whole number >= 1, got 'abc'"),
    ("feat_dim", 2 ** 20, f"feat_dim must be a whole number of at most {MAX_WIDTH} channels, got 1048576"),
    ("max_disp", -4, "max_disp must be a whole number >= 1, got -4"),
    ("max_disp", 190, "max_disp must be a multiple of 4 up to 1024 px, got 190"),
    ("variant", "xyz", "variant must be one of base, ir, got 'xyz'"),
    ("stem_dims", [32], "stem_dims must be a list of 2 whole numbers, got (32,)"),
    ("refine_heads", [2, 5, 4], "each of refine_heads (2, 5, 4) must divide its refine_dims (64, 96, 128)"),
    ("ffn_expansion", float("inf"), "ffn_expansion must be a positive number, got inf"),
    ("e1_blocks", True, "e1_blocks must be a whole number >= 1, got True"),
    ("ir_iters", 1000, "ir_iters must be at most 32, got 1000"),
])
def test_from_dict_names_the_bad_field(field: str, value: Any, message: str) -> None:
    with pytest.raises(ValueError, match=r"^invalid LiteMatch config: .*" + _escape(message)):
        LiteMatchConfig.from_dict({**LiteMatchConfig().to_dict(), field: value})


def _escape(text: str) -> str:
    import re

    return re.escape(text)


def test_the_shipped_defaults_and_both_variants_are_valid() -> None:
    assert config_errors(LiteMatchConfig()) == []
    assert config_errors(LiteMatchConfig(variant="ir")) == []


def checkpoint_with(tmp_path: Path, **changes: Any) -> Path:
    """A checkpoint file whose config was edited after saving (as a tampered or foreign file would be)."""
    path = tmp_path / "edited.pt"
    torch.save({"format": FORMAT, "config": {**LiteMatchConfig().to_dict(), **changes}, "state_dict": {},
                "meta": {}}, path)
    return path


@pytest.mark.parametrize("changes, message", [
    ({"downsample": 0}, "downsample must be a whole number >= 1"),
    ({"variant": "xyz"}, "variant must be one of base, ir, got 'xyz'"),
    ({"feat_dim": "abc"}, "feat_dim must be a whole number >= 1, got 'abc'"),
])
def test_a_checkpoint_with_a_bad_config_is_refused_before_building(tmp_path: Path, changes: dict,
                                                                  message: str) -> None:
    path = checkpoint_with(tmp_path, **changes)
    with pytest.raises(WeightsError, match=rf"edited\.pt: invalid model config \(invalid LiteMatch config: "
                                           rf"{_escape(message)}"):
        read_checkpoint(path)
    with pytest.raises(WeightsError, match=_escape(message)):
        load_model(path)
