"""The backend table (`litematch_sdk.backends.registry`) is the one place backend facts live: a row
added to it is picked by ``auto``, opened, pre-flighted, benchmarked and offered by the CLI, and no
other module lists backend names itself."""
from __future__ import annotations

import ast
import sys
import types
from dataclasses import replace
from pathlib import Path

import click
import numpy as np
import pytest

from helpers import echo_graph
from litematch_sdk import StereoMatcher
from litematch_sdk.backends import BackendError, registry
from litematch_sdk.cli import main
from litematch_sdk.evaluation import latency as bench

PACKAGE = Path(__file__).resolve().parents[1] / "litematch_sdk"


class FakeRuntime:
    """A graph runtime that returns disparity 2 everywhere."""

    pad_multiple, min_side, fixed_size, max_batch, meta = 32, 32, None, 1, {}

    def __init__(self, path: Path, request: registry.GraphRequest) -> None:
        self.path, self.request = path, request

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = (1, 1, *left.shape[2:])
        return np.full(shape, 2.0, np.float32), np.ones(shape, np.float32)

    def describe(self) -> dict[str, object]:
        return {"backend": "fake", "device": self.request.device, "precision": "f32"}


@pytest.fixture
def fake_row(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """A first-ranked row "fake" (module litematch_sdk.backends.fake_backend); returns its preflight calls."""
    calls: list[str] = []
    mod = types.ModuleType("litematch_sdk.backends.fake_backend")
    mod.FakeRuntime = FakeRuntime
    mod.open_graph = FakeRuntime
    mod.preflight = lambda device: calls.append(device)
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    row = replace(registry.spec("onnxruntime"), name="fake", module="fake_backend", cls="FakeRuntime",
                  probe="json", devices=("cpu",), precisions=("auto", "f32", "bf16"), takes_providers=False,
                  bench="ort_runner", bench_reference=False)
    monkeypatch.setattr(registry, "BACKENDS", (row, *registry.BACKENDS))
    return calls


def test_auto_opening_preflight_and_bench_read_the_table(fake_row: list[str], tmp_path: Path) -> None:
    assert registry.auto_backend("cpu", graph=True, random_init=False) == "fake"
    assert registry.auto_backend("cpu", graph=False, random_init=False, precision="bf16") == "fake"
    assert registry.auto_backend("cpu", graph=False, random_init=True) == "torch"    # it needs a graph
    assert registry.auto_backend("cuda", graph=True, random_init=False) == "onnxruntime"     # CPU only

    img = np.zeros((40, 50, 3), np.uint8)
    matcher = StereoMatcher(echo_graph(tmp_path / "echo.onnx"), backend="fake", threads=2)
    assert isinstance(matcher.backend, FakeRuntime) and matcher.backend.request.threads == 2
    assert matcher.info["backend"] == "fake" and np.all(matcher.predict(img, img, local_search=False).disparity == 2)
    assert isinstance(StereoMatcher(echo_graph(tmp_path / "echo2.onnx")).backend, FakeRuntime)    # auto
    with pytest.raises(BackendError, match="runs on the CPU, not 'cuda'"):
        StereoMatcher(tmp_path / "echo.onnx", backend="fake", device="cuda")
    with pytest.raises(BackendError, match="unknown backend 'nope'; use one of auto, torch, onnxruntime, "
                                           "openvino, fake"):
        StereoMatcher(tmp_path / "echo.onnx", backend="nope")

    fake_row.clear()
    registry.preflight("fake", "cpu")
    assert fake_row == ["cpu"]

    cfg = bench.BenchConfig(backends=("fake", "torch"), sizes=((64, 64),), precision="bf16")
    bench._check_config(cfg)
    assert bench.targets(cfg) == [("fake", "bf16"), ("torch", "bf16")]
    assert registry.bench_runner("fake") is registry.bench_runner("onnxruntime")


def test_a_checkpoint_preflights_the_named_backend_before_loading(fake_row: list[str], tiny_ckpt: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(device: str) -> None:
        raise BackendError(f"fake cannot run on {device}")

    monkeypatch.setattr(sys.modules["litematch_sdk.backends.fake_backend"], "preflight", refuse)
    monkeypatch.setattr("litematch_sdk.weights.load_model", lambda *a, **k: pytest.fail("weights were loaded"))
    with pytest.raises(BackendError, match="fake cannot run on cpu"):
        StereoMatcher(tiny_ckpt, backend="fake")


def test_cli_choices_and_help_come_from_the_table() -> None:
    def option(command: str, name: str = "backend"):
        cmd = main.get_command(click.Context(main), command)
        return next(p for p in cmd.params if p.name == name)

    for command in ("infer", "serve", "eval"):
        assert tuple(option(command).type.choices) == registry.choices()
        assert option(command).help == registry.help_text()
        if command != "eval":
            assert tuple(option(command, "device").type.choices) == registry.devices()
    assert tuple(option("bench").type.choices) == (*registry.names(), "all")
    assert tuple(option("export").type.choices) == registry.graph_backends()
    for row in registry.BACKENDS:
        assert row.name in registry.help_text() and row.summary in option("bench").help


def test_no_other_module_lists_backend_names() -> None:
    """A tuple, list or set naming two or more runtimes outside the registry is a second table."""
    names = set(registry.names())
    found = []
    for path in PACKAGE.rglob("*.py"):
        if path.name == "registry.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
                listed = [e.value for e in node.elts if isinstance(e, ast.Constant) and e.value in names]
                if len(listed) >= 2:
                    found.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {listed}")
    assert not found
