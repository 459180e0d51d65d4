"""One precision vocabulary (`litematch_sdk.core.precision`): fp32 / fp16 are accepted wherever a
precision is, and the SDK reports f32 / f16 / bf16 everywhere."""
from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from helpers import echo_graph
from litematch_sdk import StereoMatcher
from litematch_sdk.backends import BackendError
from litematch_sdk.cli import main
from litematch_sdk.core.precision import PRECISIONS, canonical

pytestmark = pytest.mark.usefixtures("isolated_home")


@pytest.mark.parametrize("given, want", [("fp32", "f32"), ("F32", "f32"), ("float16", "f16"), ("fp16", "f16"),
                                         ("bfloat16", "bf16"), ("auto", "auto")])
def test_aliases_take_one_spelling(given: str, want: str) -> None:
    assert canonical(given) == want and want in PRECISIONS


def test_unknown_is_refused_with_the_spellings() -> None:
    with pytest.raises(ValueError, match="unknown precision 'fp8'; use one of auto, bf16, f16, f32"):
        canonical("fp8")


def test_the_matcher_takes_fp32_and_reports_f32(tmp_path: Path) -> None:
    matcher = StereoMatcher(echo_graph(tmp_path / "echo.onnx"), backend="onnxruntime", precision="fp32")
    assert matcher.info["precision"] == "f32"
    with pytest.raises(BackendError, match="unknown precision 'fp8'"):
        StereoMatcher(tmp_path / "echo.onnx", backend="onnxruntime", precision="fp8")


def test_every_precision_option_accepts_the_aliases() -> None:
    import click

    ctx = click.Context(main)
    for name in ("infer", "eval", "bench", "serve", "export", "train"):
        option = next(p for p in main.get_command(ctx, name).params if p.name == "precision")
        assert option.type.convert("fp32", option, ctx) == "f32", name
        assert "fp32" not in option.type.choices, name           # one spelling is passed on


def test_train_takes_f32() -> None:
    from litematch_sdk.training.train import resolve_precision

    assert resolve_precision("f32", "cpu") == resolve_precision("fp32", "cpu") == "f32"


def test_serve_has_a_precision_option() -> None:
    result = CliRunner().invoke(main, ["serve", "--help"])
    assert result.exit_code == 0 and "--precision" in result.output
    assert "--fp16" not in CliRunner().invoke(main, ["export", "--help"]).output     # one flag
