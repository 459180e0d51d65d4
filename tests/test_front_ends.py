"""One way in: the CLI, video, Ray, serve and eval build their matcher with
`MatcherSpec.build()` and call ``predict`` with one frozen `PredictOptions`, nothing else."""
from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from litematch_sdk import StereoMatcher
from litematch_sdk.runtime.matcher import MatcherSpec
from litematch_sdk.runtime.options import PREDICT_FIELDS, PredictOptions

PACKAGE = Path(__file__).resolve().parents[1] / "litematch_sdk"
FRONT_ENDS = [*sorted((PACKAGE / "cli").glob("*.py")), PACKAGE / "video.py", *sorted((PACKAGE / "serve").glob("*.py")),
              *sorted((PACKAGE / "ray_inference").glob("*.py")), PACKAGE / "evaluation" / "evaluate.py"]


def calls(path: Path) -> list[ast.Call]:
    return [n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Call)]


def name(call: ast.Call) -> str:
    f = call.func
    return f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")


def test_front_ends_build_with_the_spec_and_predict_with_the_options() -> None:
    constructed, keyword_predicts = [], []
    for path in FRONT_ENDS:
        for call in calls(path):
            where = f"{path.relative_to(PACKAGE)}:{call.lineno}"
            if name(call) == "StereoMatcher":
                constructed.append(where)
            if name(call) in ("predict", "predict_batch") and call.keywords:
                keyword_predicts.append(where)
    assert not constructed, "front ends build matchers with MatcherSpec(...).build()"
    assert not keyword_predicts, "front ends pass one PredictOptions to predict"


def test_options_are_frozen_and_name_predicts_parameters() -> None:
    options = PredictOptions(scale=0.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.scale = 1.0                                            # type: ignore[misc]
    import inspect

    params = inspect.signature(StereoMatcher.predict).parameters
    assert set(PREDICT_FIELDS) <= set(params) and "options" in params


class Flat:
    pad_multiple, min_side, fixed_size = 32, 32, None

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = (1, 1, *left.shape[2:])
        return np.full(shape, 3.0, np.float32), np.full(shape, 0.2, np.float32)

    def describe(self) -> dict[str, object]:
        return {"backend": "flat", "device": "cpu"}


def test_options_and_keywords_give_one_result_and_do_not_mix() -> None:
    matcher = StereoMatcher.from_backend(Flat())
    img = np.zeros((40, 60, 3), np.uint8)
    by_kw = matcher.predict(img, img, max_side=48, min_confidence=0.5)
    by_options = matcher.predict(img, img, PredictOptions(max_side=48, min_confidence=0.5))
    np.testing.assert_array_equal(by_kw.disparity, by_options.disparity)
    np.testing.assert_array_equal(by_kw.valid, by_options.valid)
    assert not by_options.valid.any()                              # confidence 0.2 < 0.5
    with pytest.raises(TypeError, match="not both"):
        matcher.predict(img, img, PredictOptions(), scale=0.5)
    batch = list(matcher.predict_batch([(img, img)] * 2, PredictOptions(max_side=48), batch_size=2))
    assert [r.metadata["network_size"] for r in batch] == [by_kw.metadata["network_size"]] * 2


def test_the_spec_builds_the_matcher_it_describes(tiny_ckpt: Path) -> None:
    matcher = MatcherSpec(str(tiny_ckpt), backend="torch", threads=1, precision="fp32").build()
    assert (matcher.info["backend"], matcher.info["precision"], matcher.info["threads"]) == ("torch", "f32", 1)
