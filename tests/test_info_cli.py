"""`litematch info`: params and GMACs of a variant; metadata, I/O and ops of an .onnx file."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import onnx
import pytest
from click.testing import CliRunner

from litematch_sdk.cli import main
from litematch_sdk.core.config import variant_config
from litematch_sdk.core.onnx_meta import build_metadata, write_metadata
from litematch_sdk.model import build_model

CLI_DIR = Path(__file__).resolve().parents[1] / "litematch_sdk" / "cli"


def _info(*args: str) -> dict:
    result = CliRunner().invoke(main, ["info", *args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


@pytest.fixture
def tiny_graph(tmp_path) -> Path:
    """A two-node stand-in with LiteMatch's I/O names and a static-size metadata block."""
    def io(name: str, channels: int) -> onnx.ValueInfoProto:
        return onnx.helper.make_tensor_value_info(name, onnx.TensorProto.FLOAT, [1, channels, 64, 128])

    nodes = [onnx.helper.make_node("ReduceMean", ["left"], ["disparity"], axes=[1]),
             onnx.helper.make_node("ReduceMean", ["right"], ["confidence"], axes=[1])]
    graph = onnx.helper.make_graph(nodes, "tiny", [io("left", 3), io("right", 3)],
                                   [io("disparity", 1), io("confidence", 1)])
    model = onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 17)])
    write_metadata(model, build_metadata(variant_config("ir", 3), weights_sha256="ab" * 32, random_init=False,
                                         opset=17, precision="fp16", height=64, width=128, batch=1))
    path = tmp_path / "tiny.onnx"
    onnx.save(model, str(path))
    return path


def test_variant_params_and_gmacs():
    info = _info("--variant", "base", "--size", "64x128")
    assert info["params"] == sum(p.numel() for p in build_model("base").parameters())
    assert info["variant"] == "base" and info["iters"] is None
    assert info["gmacs_64x128"] > 0.5


def test_ir_iterations_add_macs():
    two, four = (_info("--variant", "ir", "--iters", n, "--size", "64x96") for n in ("2", "4"))
    assert two["params"] == four["params"] == sum(p.numel() for p in build_model("ir").parameters())
    assert (two["iters"], four["iters"]) == (2, 4)
    assert four["gmacs_64x96"] > two["gmacs_64x96"] > _info("--variant", "base", "--size", "64x96")["gmacs_64x96"]
    # one iteration (what Table 3 counts) and the cost of each further one, beside the default's
    assert two["gmacs_64x96_at_1_iter"] == four["gmacs_64x96_at_1_iter"] < two["gmacs_64x96"]
    assert two["gmacs_64x96"] == pytest.approx(two["gmacs_64x96_at_1_iter"] + two["gmacs_64x96_per_iter"], abs=2e-3)
    assert four["gmacs_64x96"] == pytest.approx(four["gmacs_64x96_at_1_iter"] + 3 * four["gmacs_64x96_per_iter"],
                                                abs=4e-3)
    assert two["paper_gmacs_384x1248"] == 179.0


@pytest.mark.parametrize("args, message", [
    ([], "give one of GRAPH (an .onnx file), --variant base|ir, --calib FILE or --open MODEL"),
    (["--variant", "base", "--iters", "2"], "--iters applies only to --variant ir"),
    (["--variant", "base", "--size", "100x128"], "H and W must be multiples of 32"),
    (["--variant", "base", "--size", "64by128"], "is not HxW"),
])
def test_bad_options(args, message):
    result = CliRunner().invoke(main, ["info", *args])
    assert result.exit_code == 2 and message in result.output, result.output


def test_graph_metadata_io_and_ops(tiny_graph):
    info = _info(str(tiny_graph))
    meta = info["metadata"]
    assert (meta["variant"], meta["iters"], meta["precision"], meta["dynamic"]) == ("ir", 3, "fp16", False)
    assert (meta["height"], meta["width"], meta["weights_sha256"]) == (64, 128, "ab" * 32)
    assert meta["config"]["ir_iters"] == 3 and info["missing_metadata"] == []
    assert info["inputs"] == [{"name": n, "dtype": "float32", "shape": [1, 3, 64, 128]} for n in ("left", "right")]
    assert [o["name"] for o in info["outputs"]] == ["disparity", "confidence"]
    assert (info["node_count"], info["op_histogram"]) == (2, {"ReduceMean": 2})
    assert info["size_bytes"] == tiny_graph.stat().st_size


def test_graph_text_output_and_foreign_file(tiny_graph, tmp_path):
    text = CliRunner().invoke(main, ["info", str(tiny_graph)]).output
    assert '  variant               "ir"' in text and "nodes: 2" in text and "ops:   ReduceMean 2" in text
    for i, junk in enumerate((b"not a graph", b"xx")):      # a decode error; an empty message
        bogus = tmp_path / f"bogus{i}.onnx"
        bogus.write_bytes(junk)
        result = CliRunner().invoke(main, ["info", str(bogus)])
        assert result.exit_code == 1 and f"cannot read {bogus} as an ONNX graph" in result.output


def test_graph_info_imports_no_torch(tiny_graph):
    """The info subcommand alone (its sibling subcommands are not loaded) reads a graph without torch."""
    code = (
        "import sys, types\n"
        "pkg = types.ModuleType('litematch_sdk.cli'); pkg.__path__ = [sys.argv[1]]\n"
        "sys.modules['litematch_sdk.cli'] = pkg\n"
        "from click.testing import CliRunner\n"
        "from litematch_sdk.cli.info_cmd import command\n"
        "r = CliRunner().invoke(command, [sys.argv[2], '--json'])\n"
        "assert r.exit_code == 0, r.output\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'torch'))\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(CLI_DIR), str(tiny_graph)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
