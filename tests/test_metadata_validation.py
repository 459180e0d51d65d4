"""Tampered ONNX metadata and runtime run errors give clear errors, not tracebacks.

Every graph backend (onnxruntime, OpenVINO) validates the metadata when it loads a graph
(`onnx_meta.metadata_errors`, `backends.graph_facts.graph_facts`) and wraps the runtime's run errors.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest
from click.testing import CliRunner
from PIL import Image

from helpers import echo_graph, rgb
from litematch_sdk import StereoMatcher
from litematch_sdk.backends import BackendError
from litematch_sdk.cli import main
from litematch_sdk.core.config import LiteMatchConfig
from litematch_sdk.core.onnx_meta import build_metadata, metadata_errors

pytestmark = [pytest.mark.usefixtures("isolated_home")]
GRAPH_BACKENDS = ["onnxruntime", "openvino"]


def sound() -> dict:
    return build_metadata(LiteMatchConfig(), weights_sha256="ab" * 32, random_init=False, opset=18,
                          precision="fp32", height=None, width=None, batch=1)


def test_sound_metadata_has_no_errors() -> None:
    assert metadata_errors(sound()) == []
    static = build_metadata(LiteMatchConfig(variant="ir"), weights_sha256=None, random_init=True, opset=18,
                            precision="fp16", height=64, width=128, batch=None)
    assert metadata_errors(static) == []


@pytest.mark.parametrize("change, message", [
    ({"pad_multiple": 0}, r"pad_multiple=0 \(must be a positive power of two; this SDK exports 32\)"),
    ({"pad_multiple": 7}, r"pad_multiple=7 \(must be a positive power of two"),
    ({"pad_multiple": "32"}, r"pad_multiple='32'"),
    ({"pad_multiple": True}, r"pad_multiple=True"),
    ({"min_side": -1}, r"min_side=-1 \(must be a positive integer\)"),
    ({"dynamic": False}, r"height=None \(a static graph needs a positive height"),
    ({"dynamic": False, "height": 64, "width": 100}, r"width=100 \(a static graph needs .* a multiple of pad_multiple"),
    ({"dynamic": "no"}, r"dynamic='no' \(must be true or false\)"),
    ({"variant": "xyz"}, r"variant='xyz' is not one of base, ir"),
    ({"variant": "ir", "iters": 0}, r"iters=0 \(an ir graph needs an iteration count >= 1\)"),
    ({"iters": 3}, r"iters=3 \(a base graph has none\)"),
    ({"batch": 0}, r"batch=0 \(must be a positive integer, or null"),
    ({"random_init": "false"}, r"random_init='false' \(must be true or false\)"),
    ({"precision": "int4"}, r"precision='int4' \(must be one of fp32, fp16\)"),
    ({"weights_sha256": "not-a-hash"}, r"weights_sha256='not-a-hash' \(must be 64 hex digits or null\)"),
])
def test_each_tampered_value_is_named(change: dict, message: str) -> None:
    errors = metadata_errors({**sound(), **change})
    assert len(errors) == (2 if change == {"dynamic": False} else 1), errors      # height and width
    assert re.search(message, errors[0]), errors


@pytest.mark.parametrize("backend", GRAPH_BACKENDS)
@pytest.mark.parametrize("change", [{"pad_multiple": 0}, {"pad_multiple": 7}, {"dynamic": False}])
def test_a_tampered_graph_is_refused_on_load(tmp_path: Path, backend: str, change: dict) -> None:
    graph = echo_graph(tmp_path / "tampered.onnx", **change)
    with pytest.raises(BackendError, match=r"tampered.onnx has invalid LiteMatch metadata: .*(pad_multiple|height)"
                                           r".*re-export the checkpoint"):
        StereoMatcher(graph, backend=backend)


@pytest.mark.parametrize("backend", GRAPH_BACKENDS)
def test_metadata_naming_inputs_the_graph_lacks_is_refused(tmp_path: Path, backend: str) -> None:
    graph = echo_graph(tmp_path / "renamed.onnx", input_names=["L", "R"])
    with pytest.raises(BackendError, match=r"inputs \['L', 'R'\] .* by its metadata, but the graph has inputs "
                                           r"\['left', 'right'\]"):
        StereoMatcher(graph, backend=backend)


@pytest.mark.parametrize("backend", GRAPH_BACKENDS)
def test_a_run_error_is_wrapped(tmp_path: Path, backend: str) -> None:
    """A static 64x128 graph whose metadata claims dynamic shapes: the runtime refuses the 64x96 input."""
    graph = echo_graph(tmp_path / "liar.onnx", size=(64, 128), dynamic=True, height=None, width=None)
    m = StereoMatcher(graph, backend=backend)
    with pytest.raises(BackendError, match=r"(onnxruntime|OpenVINO) failed to run .*liar.onnx on a "
                                           r"\(1, 3, 64, 96\) float32 input \(.+\); the graph may be damaged"):
        m.predict(rgb(61, 93), rgb(61, 93))


def test_the_cli_reports_a_run_error_without_a_traceback(tmp_path: Path) -> None:
    graph = echo_graph(tmp_path / "liar.onnx", size=(64, 128), dynamic=True, height=None, width=None)
    for name in ("l.png", "r.png"):
        Image.fromarray(rgb(61, 93)).save(tmp_path / name)
    out = tmp_path / "out.png"
    res = CliRunner().invoke(main, ["infer", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--model",
                                    str(graph), "--backend", "onnxruntime", "-o", str(out)])
    assert res.exit_code == 1 and "failed to run" in res.output and "Traceback" not in res.output
    assert not out.exists()
