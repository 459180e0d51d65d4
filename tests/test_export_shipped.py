"""`litematch export` of a released checkpoint with the default options copies the graph its manifest
entry ships (checked against the entry) instead of tracing for minutes; any other weights or options trace."""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from litematch_sdk.cli import main
from litematch_sdk.exporting.export import ExportError

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "weights_manifest"


@pytest.fixture
def shipped_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The shipped manifest and an empty cache: a fresh install."""
    monkeypatch.setenv("LITEMATCH_MANIFEST_DIR", str(SHIPPED))
    monkeypatch.setenv("LITEMATCH_HOME", str(tmp_path / "home"))
    return tmp_path / "home"


@pytest.fixture
def traced(monkeypatch: pytest.MonkeyPatch) -> list[dict]:
    """Every call of the exporter, which stops there (tracing the shipped sizes takes minutes)."""
    calls: list[dict] = []

    def export_onnx(model, path, **kw):
        calls.append(kw)
        raise ExportError("traced")

    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", export_onnx)
    return calls


def _entry(name: str) -> dict:
    return json.loads((SHIPPED / f"{name}.json").read_text())


@pytest.mark.parametrize("args, name", [(["--variant", "ir", "--iters", "4"], "litematch-ir-synth-v5"),
                                        (["--variant", "base"], "litematch-base-synth-v6"),
                                        (["--weights", "litematch-base-synth-v5"], "litematch-base-synth-v5")])
def test_the_documented_export_copies_the_shipped_graph(args, name, shipped_home, traced, tmp_path):
    out = tmp_path / "out.onnx"
    start = time.perf_counter()
    res = CliRunner().invoke(main, ["export", *args, "-o", str(out)])
    seconds = time.perf_counter() - start
    assert res.exit_code == 0, res.output
    assert traced == []
    graph = SHIPPED / "files" / _entry(name)["graph"]["file"]
    assert out.read_bytes() == graph.read_bytes()
    assert f"copying the shipped, verified graph of {name}" in res.output
    assert f"a copy of the shipped graph of {name}" in res.output
    assert not (shipped_home / "onnx").exists()           # nothing traced into the cache
    assert seconds < 30, seconds


@pytest.mark.parametrize("args, traced_with", [
    (["--variant", "ir", "--iters", "2"], {"iters": 2}),                        # other iterations
    (["--variant", "base", "--height", "128", "--width", "256"], {"height": 128}),   # another trace size
    (["--variant", "base", "--precision", "f16"], {"fp16": True}),               # another precision
])
def test_other_options_trace_anew(args, traced_with, shipped_home, traced, tmp_path):
    res = CliRunner().invoke(main, ["export", *args, "-o", str(tmp_path / "out.onnx")])
    assert res.exit_code == 1 and "traced" in res.output, res.output
    assert "copying the shipped" not in res.output
    (kw,) = traced
    assert {k: kw[k] for k in traced_with} == traced_with
    assert not (tmp_path / "out.onnx").exists()


def test_a_damaged_shipped_graph_is_refused_not_copied(tmp_path, monkeypatch, traced):
    name = "litematch-base-synth-v6"                            # the entry --variant base names
    manifest = tmp_path / "manifest"
    (manifest / "files").mkdir(parents=True)
    shutil.copy(SHIPPED / f"{name}.json", manifest)
    shutil.copy(SHIPPED / "schema.json", manifest)
    graph = bytearray((SHIPPED / "files" / f"{name}.onnx").read_bytes())
    graph[len(graph) // 2] ^= 0xFF                              # same size, other bytes
    (manifest / "files" / f"{name}.onnx").write_bytes(bytes(graph))
    monkeypatch.setenv("LITEMATCH_MANIFEST_DIR", str(manifest))
    monkeypatch.setenv("LITEMATCH_HOME", str(tmp_path / "home"))
    res = CliRunner().invoke(main, ["export", "--variant", "base", "-o", str(tmp_path / "out.onnx")])
    assert res.exit_code == 1
    assert "sha256" in res.output, res.output
    assert not (tmp_path / "out.onnx").exists() and traced == []
