"""Every warning the SDK raises names the caller's line, not a line inside litematch_sdk:
`litematch_sdk.core.caller.warn` counts the package's frames instead of a hand-set stacklevel."""
from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import pytest

from helpers import echo_graph, rgb
from litematch_sdk import StereoMatcher
from litematch_sdk.backends.ort_backend import ProviderFallbackWarning
from litematch_sdk.exporting.cache import graph_identity, onnx_cache_dir, onnx_cache_key, write_record
from litematch_sdk.io.cache import CacheWarning
from litematch_sdk.runtime.disparity_range import DisparityRangeWarning
from litematch_sdk.weights import sha256_file

pytestmark = pytest.mark.usefixtures("isolated_home")


class Constant:
    """A backend returning one disparity value (NaN included) everywhere."""

    pad_multiple, min_side, fixed_size = 32, 32, None

    def __init__(self, value: float) -> None:
        self.value = value

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = (1, 1, *left.shape[2:])
        disp = np.full(shape, self.value, np.float32)
        disp[..., 0, 0] = 1.0                                   # one finite pixel: not "all broken"
        return disp, np.full(shape, 0.5, np.float32)

    def describe(self) -> dict[str, Any]:
        return {"backend": "constant", "device": "cpu"}


def caught(call: Callable[[], Any], category: type[Warning]) -> tuple[warnings.WarningMessage, int]:
    """The warning of `category` that `call` raises, and the line of this file that made the call."""
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        call()
    ours = [w for w in seen if issubclass(w.category, category)]
    assert ours, f"no {category.__name__}"
    return ours[0], inspect.getsourcelines(call)[1]


def at_caller(w: warnings.WarningMessage, line: int) -> None:
    assert (Path(w.filename).resolve(), w.lineno) == (Path(__file__).resolve(), line), (w.filename, w.lineno)


def test_untrained_nonfinite_and_range_warnings_point_at_predict(tiny_ckpt: Path) -> None:
    img = rgb(64, 96)
    random = StereoMatcher("base", backend="torch", random_init=True)
    at_caller(*caught(lambda: random.predict(img, img), UserWarning))
    nan = StereoMatcher.from_backend(Constant(float("nan")))
    at_caller(*caught(lambda: nan.predict(img, img), UserWarning))
    wide = rgb(64, 256)                                          # 190 px is inside it, at the network's limit
    far = StereoMatcher.from_backend(Constant(190.0))
    at_caller(*caught(lambda: far.predict(wide, wide), DisparityRangeWarning))
    far_batch = StereoMatcher.from_backend(Constant(190.0))
    at_caller(*caught(lambda: list(far_batch.predict_batch([(wide, wide)])), DisparityRangeWarning))


def test_export_fallback_points_at_the_constructor(tiny_ckpt: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*_: Any, **__: Any) -> None:
        raise RuntimeError("exporter exploded")

    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", broken)
    at_caller(*caught(lambda: StereoMatcher(tiny_ckpt), UserWarning))


@pytest.mark.skipif("CUDAExecutionProvider" in ort.get_available_providers(), reason="needs a CPU-only onnxruntime")
def test_provider_fallback_points_at_the_constructor(tmp_path: Path) -> None:
    graph = echo_graph(tmp_path / "echo.onnx")
    at_caller(*caught(lambda: StereoMatcher(graph, providers="cuda"), ProviderFallbackWarning))


def test_a_discarded_cache_points_at_the_constructor(tiny_ckpt: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sha = sha256_file(tiny_ckpt)
    path = onnx_cache_dir() / f"{onnx_cache_key(sha, 'base', None)}.onnx"
    path.parent.mkdir(parents=True, exist_ok=True)
    identity = graph_identity(sha, "base", None)
    echo_graph(path, weights_sha256=identity["weights_sha256"])
    write_record(path, {**identity, "weights_sha256": "cd" * 32})
    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", lambda model, p, **kw: echo_graph(
        Path(p), weights_sha256=kw["weights_sha256"], random_init=kw["random_init"], variant="base", iters=None))
    at_caller(*caught(lambda: StereoMatcher(tiny_ckpt, backend="onnxruntime"), CacheWarning))
