"""The OpenVINO backend: graph metadata, precision choice, parity with onnxruntime, errors (its
thread-safety test is with the others', in tests/test_backends.py).

The echo graph of tests/test_backends.py (disparity = left red channel) checks the plumbing
exactly; the tiny exported LiteMatch checks parity at odd sizes.
"""
from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from helpers import echo_graph, rgb
from litematch_sdk import StereoMatcher
from litematch_sdk.backends import BackendError
from litematch_sdk.backends import openvino_backend as ov_backend
from litematch_sdk.backends.openvino_backend import (
    OpenVinoBackend,
    PrecisionFallbackWarning,
    compiled_precision,
    fastest_precision,
    import_openvino,
    native_bf16,
    resolve_precision,
)
from litematch_sdk.backends.registry import auto_backend
from litematch_sdk.core.precision import BF16_MEASURED, CONTRACT_MEAN_PX, precision_note

pytestmark = [pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED"),
              pytest.mark.usefixtures("isolated_home")]


@pytest.fixture
def echo(tmp_path: Path) -> Path:
    return echo_graph(tmp_path / "echo.onnx")


def test_runs_the_graph_with_its_metadata(echo: Path) -> None:
    m = StereoMatcher(echo, backend="openvino", precision="f32", threads=1)
    left, right = rgb(61, 93, 1), rgb(61, 93, 2)
    res = m.predict(left, right)
    np.testing.assert_array_equal(res.disparity, left[:, :, 0].astype(np.float32))
    np.testing.assert_allclose(res.confidence, right[:, :, 1] / 255, rtol=1e-6)
    meta = res.metadata
    assert (meta["backend"], meta["device"], meta["precision"], meta["threads"]) == ("openvino", "cpu", "f32", 1)
    assert meta["padded_size"] == (64, 96) and meta["graph"] == str(echo) and meta["random_init"] is False


@pytest.mark.parametrize("native", [True, False], ids=["native-bf16", "no-native-bf16"])
@pytest.mark.parametrize("asked", ["auto", "bf16"])
def test_auto_is_f32_and_bf16_is_compiled_only_where_native(echo: Path, monkeypatch: pytest.MonkeyPatch,
                                                            native: bool, asked: str) -> None:
    """The CPU's bf16 capability is monkeypatched both ways, so this holds on every CPU: auto compiles f32
    with or without native bf16 (bf16 misses the accuracy contract on the shipped weights) and says
    nothing; a forced bf16 compiles bf16 where native, with a `precision_note` on every result, and f32
    elsewhere (with a warning) whatever OpenVINO would accept (it emulates bf16 on Skylake-SP). The
    backend reports what OpenVINO compiled, read back from the compiled model."""
    monkeypatch.setattr(ov_backend, "native_bf16", lambda core: native)
    assert resolve_precision("auto") == "f32" and resolve_precision("f16") == "f16"
    assert fastest_precision(None) == ("bf16" if native else "f32")
    hints: list[str] = []
    compile_once = ov_backend._compile_once
    monkeypatch.setattr(ov_backend, "_compile_once", lambda core, model, config, path: (
        hints.append(config["INFERENCE_PRECISION_HINT"]), compile_once(core, model, config, path))[1])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        backend = OpenVinoBackend(echo, asked)
    fallbacks = [str(w.message) for w in caught if issubclass(w.category, PrecisionFallbackWarning)]
    facts = backend.describe()
    ran = facts["precision"]
    assert ran == compiled_precision(backend.compiled) == StereoMatcher.from_backend(backend).info["precision"]
    assert facts.get("precision_note") == precision_note("openvino", ran)
    if asked == "auto" or not native:
        assert hints == ["f32"] and ran == "f32" and "precision_note" not in facts
        said = ("OpenVINO compiled echo.onnx in f32, not the bf16 asked for (this CPU has no native bf16 "
                "(AMX-BF16 / AVX512-BF16), where emulated bf16 is slower than f32)")
        assert fallbacks == ([] if asked == "auto" else [said])
    else:
        assert hints == ["bf16"]
        if native_bf16(import_openvino().Core()):                   # what OpenVINO reports of this CPU
            assert ran == "bf16" and fallbacks == [] and "0.02 px" in facts["precision_note"]
        else:                                                       # OpenVINO may still compile f32: it says so
            assert (ran == "bf16") == (fallbacks == [])


def test_auto_precision_is_not_one_measured_outside_the_contract() -> None:
    """`auto` is the fastest precision within the contract: bf16's measured error on the shipped weights
    is over it in every runtime, so no runtime's auto resolves to bf16 (re-measure with
    benchmarks/precision_contract.py before changing either)."""
    assert all(max(m.values()) > CONTRACT_MEAN_PX for m in BF16_MEASURED.values())
    assert ov_backend.AUTO_PRECISION == "f32" and precision_note("openvino", "f32") is None
    assert str(max(BF16_MEASURED["openvino"].values())) in precision_note("openvino", "bf16")
    assert "not verified" in precision_note("openvino", "f16")


def test_auto_picks_openvino_on_cpu_then_onnxruntime_then_torch(monkeypatch: pytest.MonkeyPatch) -> None:
    assert auto_backend("cpu", graph=False, random_init=False) == "openvino"
    assert auto_backend("cpu", graph=True, random_init=False) == "openvino"
    assert auto_backend("cpu", graph=False, random_init=True) == "torch"        # random weights are not exported
    assert auto_backend("cpu", graph=False, random_init=False, providers="cpu") == "onnxruntime"
    monkeypatch.setitem(sys.modules, "openvino", None)
    assert auto_backend("cpu", graph=False, random_init=False) == "onnxruntime"
    assert auto_backend("cpu", graph=False, random_init=False, precision="bf16") == "torch"
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    assert auto_backend("cpu", graph=False, random_init=False) == "torch"
    assert auto_backend("cuda", graph=False, random_init=False) == "torch"      # no CUDA provider either


def test_missing_openvino_names_the_extra(echo: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "openvino", None)
    with pytest.raises(BackendError, match=r"pip install 'litematch-sdk\[openvino\]'"):
        StereoMatcher(echo, backend="openvino")
    assert StereoMatcher(echo).info["backend"] == "onnxruntime"


def test_bad_options_are_explained(echo: Path, tmp_path: Path) -> None:
    with pytest.raises(BackendError, match="unknown precision 'fp8'; use one of auto, bf16, f16, f32"):
        StereoMatcher(echo, backend="openvino", precision="fp8")
    with pytest.raises(BackendError, match="threads must be >= 1"):
        StereoMatcher(echo, backend="openvino", threads=0)
    with pytest.raises(BackendError, match="runs on the CPU, not 'cuda'"):
        StereoMatcher(echo, backend="openvino", device="cuda")
    with pytest.raises(BackendError, match="onnxruntime with the f32 graph .* runs precision auto or f32"):
        StereoMatcher(echo, backend="onnxruntime", precision="bf16")
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    with pytest.raises(BackendError, match="OpenVINO cannot load .*junk.onnx .*corrupt or not an ONNX graph"):
        StereoMatcher(tmp_path / "junk.onnx", backend="openvino")


def test_a_run_error_is_a_clear_backend_error(tmp_path: Path) -> None:
    backend = OpenVinoBackend(echo_graph(tmp_path / "static.onnx", size=(64, 128)), "f32", cache_dir=None)
    with pytest.raises(BackendError, match=r"OpenVINO failed to run .*static.onnx on a \(1, 3, 32, 32\) float32 "
                                           r"input .*re-export"):
        backend.run(np.zeros((1, 3, 32, 32), np.float32), np.zeros((1, 3, 32, 32), np.float32))


@pytest.mark.parametrize("size", [(61, 93), (97, 130)])
def test_f32_matches_onnxruntime_at_odd_sizes(tiny_graph: Path, size: tuple[int, int]) -> None:
    left = rgb(*size, 3)
    right = np.roll(left, -4, axis=1)
    a = StereoMatcher(tiny_graph, backend="onnxruntime").predict(left, right)
    b = StereoMatcher(tiny_graph, backend="openvino", precision="f32").predict(left, right)
    assert b.metadata["weights_sha256"] == a.metadata["weights_sha256"] is not None
    assert np.abs(a.disparity - b.disparity).max() <= 1e-3
    assert np.abs(a.confidence - b.confidence).max() <= 1e-3


def test_a_fresh_home_only_compiles_the_shipped_ir_graph(isolated_home: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The first ``--variant ir`` prediction of a fresh light install costs a compile, not an export
    (`benchmarks/first_run.py` times it against a steady one): the graph shipped in weights_manifest/files runs
    as it is, nothing is exported into the empty cache, and a second process loads OpenVINO's compiled blobs."""
    from litematch_sdk.weights.manifest import find_entry, shipped_dir

    monkeypatch.delenv("LITEMATCH_MANIFEST_DIR")                    # the package's own manifest
    first = StereoMatcher("ir", backend="openvino", threads=1)
    assert first.info["graph"] == str(shipped_dir() / "files" / find_entry("ir")["graph"]["file"])
    assert not (isolated_home / "onnx").exists() and first.info["precision"] == "f32"
    assert first.backend.compiled.get_property("LOADED_FROM_CACHE") is False
    assert OpenVinoBackend(first.info["graph"], threads=1).compiled.get_property("LOADED_FROM_CACHE") is True
    assert first.predict(rgb(64, 96, 1), rgb(64, 96, 2)).disparity.shape == (64, 96)
