"""The torch and onnxruntime backends, provider fallback, the ONNX cache and torch/onnxruntime parity
(OpenVINO has its own module, tests/test_openvino_backend.py).

Most onnxruntime tests use a hand-built "echo" graph (disparity = left red channel, confidence =
right green / 255) carrying real LiteMatch metadata; one tiny LiteMatch is exported for parity.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from helpers import SHA, TINY, echo_graph, rgb
from litematch_sdk import StereoMatcher
from litematch_sdk.backends import BackendError
from litematch_sdk.backends.ort_backend import CPU, ProviderFallbackWarning, provider_names
from litematch_sdk.backends.torch_backend import TorchBackend
from litematch_sdk.core.config import LiteMatchConfig
from litematch_sdk.exporting.cache import onnx_cache_dir, onnx_cache_key
from litematch_sdk.model import build_model
from litematch_sdk.weights import sha256_file

pytestmark = [pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED"),
              pytest.mark.usefixtures("isolated_home")]

HAS_CUDA_EP = "CUDAExecutionProvider" in ort.get_available_providers()


@pytest.fixture
def echo(tmp_path: Path) -> Path:
    return echo_graph(tmp_path / "echo.onnx")


# --------------------------------------------------------------------------- onnxruntime backend

def test_provider_aliases() -> None:
    assert provider_names(None) == [CPU]
    assert provider_names("cuda") == ["CUDAExecutionProvider"]
    assert provider_names(["TensorRT", "cuda", "CUDAExecutionProvider"]) == ["TensorrtExecutionProvider",
                                                                             "CUDAExecutionProvider"]
    with pytest.raises(BackendError, match="unknown onnxruntime provider 'gpu'; use one of cpu, cuda"):
        provider_names("gpu")


def test_onnx_model_runs_on_onnxruntime_with_graph_metadata(echo: Path) -> None:
    m = StereoMatcher(echo, backend="onnxruntime")
    left, right = rgb(61, 93, 1), rgb(61, 93, 2)
    res = m.predict(left, right, local_search=False)          # the graph's own output
    np.testing.assert_array_equal(res.disparity, left[:, :, 0].astype(np.float32))
    np.testing.assert_allclose(res.confidence, right[:, :, 1] / 255, rtol=1e-6)
    meta = res.metadata
    assert (meta["backend"], meta["providers"], meta["device"]) == ("onnxruntime", [CPU], "cpu")
    assert (meta["variant"], meta["weights_sha256"], meta["random_init"]) == ("base", SHA, False)
    assert meta["padded_size"] == (64, 96) and meta["model"] == str(echo)


@pytest.mark.skipif(HAS_CUDA_EP, reason="needs an onnxruntime build without the CUDA provider")
@pytest.mark.parametrize("kw", [{"providers": "cuda"}, {"device": "cuda"}])
def test_missing_provider_falls_back_to_cpu_with_a_warning(echo: Path, kw: dict) -> None:
    with pytest.warns(ProviderFallbackWarning, match=r"CUDAExecutionProvider not available.*falling back to "
                                                     r"CPUExecutionProvider.*pip install onnxruntime-gpu"):
        m = StereoMatcher(echo, backend="onnxruntime", **kw)
    assert m.info["providers"] == [CPU] and m.info["device"] == "cpu"


@pytest.mark.skipif(HAS_CUDA_EP, reason="needs an onnxruntime build without the CUDA provider")
def test_strict_providers_refuse_the_fallback(echo: Path) -> None:
    with pytest.raises(BackendError, match="CUDAExecutionProvider not available.*strict_providers=True"):
        StereoMatcher(echo, providers=["cuda"], strict_providers=True)


def test_static_graph_pads_up_to_its_size_and_refuses_larger(tmp_path: Path) -> None:
    m = StereoMatcher(echo_graph(tmp_path / "static.onnx", size=(64, 128)))
    left = rgb(61, 93)
    res = m.predict(left, left, local_search=False)
    assert res.metadata["padded_size"] == (64, 128) and res.metadata["dynamic"] is False
    np.testing.assert_array_equal(res.disparity, left[:, :, 0].astype(np.float32))
    with pytest.raises(ValueError, match=r"fixed size of 128x64 \(WxH\) and cannot run 93x65"):
        m.predict(rgb(65, 93), rgb(65, 93))


def test_graph_facts_come_from_its_metadata(tmp_path: Path) -> None:
    m = StereoMatcher(echo_graph(tmp_path / "p64.onnx", pad_multiple=64, min_side=64))
    assert m.predict(rgb(64, 96), rgb(64, 96)).metadata["padded_size"] == (64, 128)
    with pytest.raises(ValueError, match="each side must be at least 64 px"):
        m.predict(rgb(61, 93), rgb(61, 93))


@pytest.mark.parametrize("meta, msg", [
    ({"input_range": [0.0, 1.0]}, r"input_range=\[0.0, 1.0\] \(this SDK feeds \[0.0, 255.0\]\)"),
    ({"color_order": "BGR"}, "color_order='BGR'"),
])
def test_graph_with_other_input_conventions_is_refused(tmp_path: Path, meta: dict, msg: str) -> None:
    with pytest.raises(BackendError, match=msg):
        StereoMatcher(echo_graph(tmp_path / "odd.onnx", **meta))


def test_graph_without_litematch_metadata_is_refused(tmp_path: Path, echo: Path) -> None:
    model = onnx.load(echo)
    del model.metadata_props[:]
    onnx.save(model, tmp_path / "bare.onnx")
    with pytest.raises(BackendError, match="not a LiteMatch graph written by `litematch export`"):
        StereoMatcher(tmp_path / "bare.onnx")


def test_onnx_errors(tmp_path: Path, echo: Path) -> None:
    with pytest.raises(BackendError, match="ONNX graph not found"):
        StereoMatcher(tmp_path / "nope.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    with pytest.raises(BackendError, match="cannot load .*junk.onnx .*corrupt or not an ONNX graph"):
        StereoMatcher(tmp_path / "junk.onnx")
    with pytest.raises(BackendError, match="exported with variant='base', not 'ir'"):
        StereoMatcher(echo, variant="ir")
    with pytest.raises(BackendError, match="exported with iters=None, not 3"):
        StereoMatcher(echo, iters=3)


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_package_import_is_light_and_graph_paths_need_no_torch(echo: Path, backend: str) -> None:
    code = ("import sys, numpy as np, litematch_sdk; assert 'cv2' not in sys.modules, 'heavy import'; "
            "from litematch_sdk import StereoMatcher; "
            f"m = StereoMatcher({str(echo)!r}, backend={backend!r}); "
            "r = m.predict(np.ones((64, 96, 3)), np.ones((64, 96, 3))); "
            f"assert r.metadata['backend'] == {backend!r}; assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})


# --------------------------------------------------------------------------- backend selection and cache

@pytest.fixture
def fake_export(monkeypatch: pytest.MonkeyPatch) -> list[dict]:
    """Replace export_onnx by one writing the echo graph; returns the log of its calls."""
    calls: list[dict] = []

    def export(model: Any, path: Any, **kw: Any) -> None:
        calls.append({"path": Path(path), **kw})
        echo_graph(Path(path), weights_sha256=kw["weights_sha256"], random_init=kw["random_init"],
                   variant=model.cfg.variant, iters=kw["iters"])

    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", export)
    return calls


def test_auto_exports_trained_weights_once_into_the_cache(tiny_ckpt: Path, fake_export: list[dict]) -> None:
    sha = sha256_file(tiny_ckpt)
    first = StereoMatcher(tiny_ckpt)
    cached = onnx_cache_dir() / f"{onnx_cache_key(sha, 'base', None)}.onnx"
    assert first.info["backend"] == "openvino" and first.info["graph"] == str(cached)
    assert [c["path"] for c in fake_export] == [cached] and cached.is_file()
    assert fake_export[0]["dynamic"] is True and fake_export[0]["weights_sha256"] == sha
    second = StereoMatcher(tiny_ckpt, backend="onnxruntime")
    assert second.info["backend"] == "onnxruntime" and len(fake_export) == 1
    assert second.info["weights_sha256"] == sha and second.info["random_init"] is False


def test_cache_key_covers_weights_variant_iters_and_version() -> None:
    keys = {onnx_cache_key(SHA, "ir", 4), onnx_cache_key(SHA, "ir", 3), onnx_cache_key("cd" * 32, "ir", 4),
            onnx_cache_key(SHA, "base", None)}
    assert len(keys) == 4 and all(len(k) == 64 for k in keys)


def test_random_weights_are_never_cached(fake_export: list[dict]) -> None:
    assert StereoMatcher("base", random_init=True).info["backend"] == "torch" and fake_export == []
    m = StereoMatcher("base", backend="onnxruntime", random_init=True)
    assert m.info["backend"] == "onnxruntime" and m.info["random_init"] is True
    assert len(fake_export) == 1 and list(onnx_cache_dir().glob("*")) == []
    with pytest.warns(UserWarning, match="UNTRAINED random weights"):
        m.predict(rgb(64, 96), rgb(64, 96))


def test_auto_uses_onnxruntime_then_torch_when_openvino_is_missing(tiny_ckpt: Path, fake_export: list[dict],
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "openvino", None)
    assert StereoMatcher(tiny_ckpt).info["backend"] == "onnxruntime" and len(fake_export) == 1
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    assert StereoMatcher(tiny_ckpt).info["backend"] == "torch" and len(fake_export) == 1


@pytest.mark.skipif(HAS_CUDA_EP, reason="needs an onnxruntime build without the CUDA provider")
def test_auto_keeps_strict_providers_strict(tiny_ckpt: Path, fake_export: list[dict]) -> None:
    with pytest.raises(BackendError, match="strict_providers=True"):
        StereoMatcher(tiny_ckpt, providers="cuda", strict_providers=True)


def test_failed_export_falls_back_to_torch_in_auto_only(tiny_ckpt: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*_: Any, **__: Any) -> None:
        raise RuntimeError("exporter exploded")

    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", broken)
    with pytest.warns(UserWarning, match="exporter exploded.*using the torch backend"):
        m = StereoMatcher(tiny_ckpt)
    assert m.info["backend"] == "torch" and list(onnx_cache_dir().glob("*")) == []
    with pytest.raises(BackendError, match="exporting .*tiny.pt to ONNX failed.*use backend='torch'"):
        StereoMatcher(tiny_ckpt, backend="onnxruntime")


def test_torch_backend_threads_and_description() -> None:
    net = build_model("base", config=LiteMatchConfig(variant="base", **TINY))
    with pytest.raises(BackendError, match="threads must be >= 1"):
        TorchBackend(net, "cpu", threads=0)
    assert TorchBackend(net, "cpu").describe() == {"backend": "torch", "device": "cpu", "providers": None,
                                                   "precision": "f32", "threads": 1, "variant": "base",
                                                   "iters": None}


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_graph_runtimes_honour_omp_num_threads_and_threads(echo: Path, backend: str,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """onnxruntime and OpenVINO take one thread per core by themselves; under
    OMP_NUM_THREADS=1 (threads=None) they run 1, and an explicit `threads` wins over the variable."""
    pytest.importorskip(backend)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    m = StereoMatcher(echo, backend=backend, precision="f32")
    assert m.info["threads"] == 1
    if backend == "onnxruntime":
        assert m.backend.session.get_session_options().intra_op_num_threads == 1
    assert StereoMatcher(echo, backend=backend, precision="f32", threads=2).info["threads"] == 2


def test_infer_threads_reaches_the_matcher(tmp_path: Path, echo: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from click.testing import CliRunner

    from helpers import write_pair
    from litematch_sdk.cli import main
    from litematch_sdk.runtime.matcher import MatcherSpec

    built = []
    real = MatcherSpec.build
    monkeypatch.setattr(MatcherSpec, "build", lambda self, threads=None: built.append(self) or real(self, threads))
    write_pair(tmp_path / "l.png", tmp_path / "r.png", 64, 96)
    args = ["infer", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(tmp_path / "d.png"), "--model",
            str(echo), "--backend", "onnxruntime", "--threads", "1"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert [s.threads for s in built] == [1]
    res = CliRunner().invoke(main, ["infer", "--left-dir", "L", "--right-dir", "R", "-o", "o", "--ray", "local",
                                    "--threads", "2"])
    assert res.exit_code == 2 and "--cpus-per-worker" in res.output


# --------------------------------------------------------------------------- real export: parity

@pytest.mark.parametrize("size", [(64, 96), (61, 93), (97, 130)])
def test_torch_and_onnxruntime_agree(tiny_ckpt: Path, tiny_graph: Path, size: tuple[int, int]) -> None:
    left = rgb(*size, 3)
    right = np.roll(left, -4, axis=1)
    a = StereoMatcher(tiny_ckpt, backend="torch").predict(left, right)
    b = StereoMatcher(tiny_graph, backend="onnxruntime").predict(left, right)
    assert b.metadata["backend"] == "onnxruntime" and b.metadata["weights_sha256"] == sha256_file(tiny_ckpt)
    assert np.abs(a.disparity - b.disparity).max() <= 1e-3
    assert np.abs(a.confidence - b.confidence).max() <= 1e-3


@pytest.mark.parametrize("backend", ["torch", "onnxruntime", "openvino"])
def test_eight_threads_match_sequential(tiny_graph: Path, backend: str) -> None:
    """One matcher, 8 threads x 2 predictions: torch results are identical, onnxruntime's and OpenVINO's
    (an infer request per thread) within 1e-5 px."""
    m = (StereoMatcher("base", backend="torch", random_init=True) if backend == "torch"
         else StereoMatcher(tiny_graph, backend=backend, precision="f32"))
    pairs = [(rgb(64, 96, 2 * i), rgb(64, 96, 2 * i + 1)) for i in range(16)]
    expected = [m.predict(l, r).disparity for l, r in pairs]
    got: dict[int, np.ndarray] = {}

    def work(t: int) -> None:
        for i in (2 * t, 2 * t + 1):
            got[i] = m.predict(*pairs[i]).disparity

    threads = [threading.Thread(target=work, args=(t,)) for t in range(8)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert sorted(got) == list(range(16))
    for i, want in enumerate(expected):
        np.testing.assert_allclose(got[i], want, rtol=0, atol=0 if backend == "torch" else 1e-5)
