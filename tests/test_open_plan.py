"""One opening plan: the backend table turns an `OpenRequest` into one frozen `OpenPlan` (runtime, source,
precision, device, why) that `runtime.opening` carries out without deciding again; `litematch info --open`
and every result's metadata show it."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from helpers import echo_graph
from litematch_sdk import StereoMatcher
from litematch_sdk.backends import BackendError, registry
from litematch_sdk.backends.planning import OpenRequest, plan
from litematch_sdk.cli import main
from litematch_sdk.runtime import opening

SHIPPED = Path(__file__).resolve().parents[1] / "weights_manifest"
pytestmark = [pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED")]


def test_the_plan_names_runtime_source_precision_and_why(tmp_path, isolated_home, tiny_ckpt):
    graph = echo_graph(tmp_path / "echo.onnx")
    given = plan(OpenRequest(graph, backend="onnxruntime"))
    assert (given.runtime, given.source, given.precision) == ("onnxruntime", "given graph", "auto")
    assert "exported .onnx graph" in given.why and "backend='onnxruntime' was asked for" in given.why

    torch_plan = plan(OpenRequest(tiny_ckpt, backend="torch", precision="bfloat16"))
    assert (torch_plan.runtime, torch_plan.source, torch_plan.precision) == ("torch", "torch", "bf16")

    cached = plan(OpenRequest(tiny_ckpt, backend="openvino"))
    assert (cached.source, cached.precision) == ("cached export", "f32")        # the row's auto precision
    assert "exported once into <home>/onnx" in cached.why

    random = plan(OpenRequest("base", random_init=True))
    assert (random.runtime, random.source) == ("torch", "torch") and "random weights" in random.why
    with pytest.raises(dataclasses.FrozenInstanceError):
        given.runtime = "torch"                                             # type: ignore[misc]


def test_a_released_name_plans_its_shipped_graph(monkeypatch, tmp_path):
    monkeypatch.setenv("LITEMATCH_MANIFEST_DIR", str(SHIPPED))
    monkeypatch.setenv("LITEMATCH_HOME", str(tmp_path / "home"))
    shipped = plan(OpenRequest("ir", backend="onnxruntime"))
    assert (shipped.source, shipped.precision) == ("shipped graph", "f32")
    assert shipped.entry["name"] == "litematch-ir-synth-v5"
    other = plan(OpenRequest("ir", backend="onnxruntime", iters=2))
    assert other.source == "cached export" and "iters=2" in other.why
    assert plan(OpenRequest("ir", backend="torch")).source == "torch"


def test_bad_requests_are_refused_when_planned(tmp_path):
    graph = echo_graph(tmp_path / "echo.onnx")
    with pytest.raises(BackendError, match="only .* runs"):
        plan(OpenRequest(graph, backend="torch"))
    with pytest.raises(BackendError, match="random_init does not apply"):
        plan(OpenRequest(graph, random_init=True))
    with pytest.raises(BackendError, match="unknown precision"):
        plan(OpenRequest(graph, precision="int3"))


def test_opening_carries_the_plan_out_without_deciding_again(tmp_path, monkeypatch):
    """Once planned, the table's choosers are not asked again: opening runs with them broken."""
    p = plan(OpenRequest(echo_graph(tmp_path / "echo.onnx"), backend="auto"))

    def asked_again(*args, **kw):
        raise AssertionError("opening decided again")

    monkeypatch.setattr(registry, "auto_backend", asked_again)
    monkeypatch.setattr("litematch_sdk.backends.planning.plan", asked_again)
    impl, facts = opening.open_plan(p)
    assert facts["open_plan"] == p.as_dict()
    assert impl.describe()["backend"] == p.runtime


def test_the_result_metadata_holds_the_plan(tmp_path):
    graph = echo_graph(tmp_path / "echo.onnx")
    matcher = StereoMatcher(graph, backend="onnxruntime")
    img = np.zeros((40, 60, 3), np.uint8)
    meta = matcher.predict(img, img).metadata
    assert meta["open_plan"] == plan(OpenRequest(graph, backend="onnxruntime")).as_dict()
    json.dumps(meta["open_plan"])


def test_an_export_failure_under_auto_records_the_fallback(tiny_ckpt, isolated_home, monkeypatch):
    def broken(*args, **kw):
        raise RuntimeError("no exporter here")

    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", broken)
    with pytest.warns(UserWarning, match="using the torch backend"):
        matcher = StereoMatcher(tiny_ckpt)
    recorded = matcher.info["open_plan"]
    assert (recorded["runtime"], recorded["source"]) == ("torch", "torch")
    assert "exporting failed (RuntimeError)" in recorded["why"]


def test_info_open_prints_the_plan(tmp_path):
    graph = echo_graph(tmp_path / "echo.onnx")
    res = CliRunner().invoke(main, ["info", "--open", str(graph), "--backend", "onnxruntime", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output) == plan(OpenRequest(graph, backend="onnxruntime")).as_dict()
    text = CliRunner().invoke(main, ["info", "--open", str(graph), "--backend", "onnxruntime"]).output
    assert "source:    given graph" in text and "why:" in text
    bad = CliRunner().invoke(main, ["info", "--open", str(graph), "--backend", "torch"])
    assert bad.exit_code == 1 and "only" in bad.output
    both = CliRunner().invoke(main, ["info", "--open", str(graph), "--variant", "base"])
    assert both.exit_code == 2 and "give one of GRAPH" in both.output
