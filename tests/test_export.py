"""ONNX export: base and IR graphs (each exported once per module), checks, parity, metadata, CLI.

Both graphs are of the tiny configuration of tests/test_backends.py (`TINY`), traced at 64x128:
what is tested here does not depend on the model's size, and the shipped-size exports took 2.4 (base)
and 3 minutes (IR) on 2 cores. Base is the session's `tiny_export` (tests/conftest.py: the tiny
checkpoint, trained-weights metadata, shared with the backend tests), IR a random-init export with
2 iterations. The dynamo exporter takes about a minute per graph; everything else here takes seconds.
"""
from __future__ import annotations

import dataclasses
import functools
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from click.testing import CliRunner

from litematch_sdk.cli import main
from litematch_sdk.core.config import DISPARITY_CONVENTION, PAD_MULTIPLE, LiteMatchConfig
from litematch_sdk.core.onnx_meta import (
    INPUT_NAMES,
    METADATA_KEYS,
    OUTPUT_NAMES,
    build_metadata,
    missing_keys,
    read_metadata,
)
from litematch_sdk.exporting.export import (
    FP32_MAX_ABS_TOL,
    ExportError,
    Parity,
    assert_plain_ops,
    check_size,
    export_onnx,
    fixture_pair,
    to_fp16,
    verify_graph,
)
from litematch_sdk.model import build_model
from litematch_sdk.weights import sha256_file

EXPORT_SIZE, OTHER_SIZE = (64, 128), (96, 160)
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def base(tiny_export):
    return tiny_export


@pytest.fixture(scope="module")
def ir(tmp_path_factory):
    from test_backends import TINY

    torch.manual_seed(0)
    model = build_model("ir", config=LiteMatchConfig(variant="ir", **TINY)).eval()
    for conv in (model.ir.disp_head.conv2, model.ir.mask_head.conv2):   # zero-initialised: make the head act
        torch.nn.init.normal_(conv.weight, std=0.05)
    path = tmp_path_factory.mktemp("ir") / "ir.onnx"
    return model, export_onnx(model, path, height=EXPORT_SIZE[0], width=EXPORT_SIZE[1], iters=2)


@pytest.fixture(params=["base", "ir"])
def exported(request):
    return request.getfixturevalue(request.param)


@functools.cache
def _session(path: Path) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def _torch(model, pair, iters=None) -> tuple[np.ndarray, np.ndarray]:
    with torch.no_grad():
        d, c = model.infer(*(torch.from_numpy(a) for a in pair), iters=iters)
    return d.numpy(), c.numpy()


# --------------------------------------------------------------------------- the two graphs

def test_graph_passes_checker_and_has_only_plain_ops(exported):
    _, report = exported
    onnx.checker.check_model(str(report.path), full_check=True)
    graph = onnx.load(str(report.path))
    ops = {n.op_type for n in graph.graph.node}
    assert "DFT" not in ops and {"MatMul", "Sin", "Conv"} <= ops
    # shape arithmetic (the high-pass width) stays integer: a floor division of a size would be exported
    # as Cast/Div/Floor in float, which a bf16 runtime rounds above 256 (docs/precision.md); a Floor
    # is allowed only on data (the IR lookup's disparity), i.e. downstream of a convolution
    producer = {out: n for n in graph.graph.node for out in n.output}

    def on_data(node) -> bool:
        seen, todo = set(), list(node.input)
        while todo:
            name = todo.pop()
            if name in seen or name not in producer:
                continue
            seen.add(name)
            if producer[name].op_type == "Conv":
                return True
            todo += producer[name].input
        return False
    assert all(on_data(n) for n in graph.graph.node if n.op_type == "Floor")
    assert {n.domain for n in graph.graph.node} <= {"", "ai.onnx"} and not graph.functions
    assert [o.version for o in graph.opset_import if o.domain in ("", "ai.onnx")] == [18]
    dims = {v.name: [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]
            for v in [*graph.graph.input, *graph.graph.output]}
    assert list(dims) == [*INPUT_NAMES, *OUTPUT_NAMES]
    assert dims["left"] == [1, 3, "32*h32", "32*w32"] and dims["disparity"] == [1, 1, "32*h32", "32*w32"]


def test_onnxruntime_matches_torch_at_two_sizes(exported):
    model, report = exported
    session = _session(report.path)
    iters = model.cfg.ir_iters if model.cfg.variant == "ir" else None
    for h, w in (EXPORT_SIZE, OTHER_SIZE):
        pair = fixture_pair(h, w, seed=7)
        d, c = session.run(list(OUTPUT_NAMES), dict(zip(INPUT_NAMES, pair, strict=True)))
        d_ref, c_ref = _torch(model, pair, iters)
        assert d.shape == c.shape == (1, 1, h, w)
        assert np.abs(d - d_ref).max() <= FP32_MAX_ABS_TOL
        assert np.abs(c - c_ref).max() <= FP32_MAX_ABS_TOL
        assert 0 <= c.min() and c.max() <= 1


def test_report_describes_the_file(exported):
    _, report = exported
    graph = onnx.load(str(report.path))
    assert report.size_bytes == report.path.stat().st_size > 1_000_000
    assert report.node_count == len(graph.graph.node) == sum(report.op_histogram.values())
    assert report.op_histogram["Conv"] == sum(n.op_type == "Conv" for n in graph.graph.node)
    assert [(p.height, p.width) for p in report.parity] == [EXPORT_SIZE, OTHER_SIZE]
    assert all(p.max_abs_disparity <= FP32_MAX_ABS_TOL and p.max_abs_confidence <= FP32_MAX_ABS_TOL
               for p in report.parity)
    assert report.seconds > 0 and report.verify_seconds > 0
    assert not list(report.path.parent.glob(".*tmp*")), "the temporary file must be renamed away"


def test_metadata_round_trip(exported, tiny_ckpt):
    model, report = exported
    session = _session(report.path)
    meta = read_metadata(report.path)
    assert meta == read_metadata(session) == read_metadata(session.get_modelmeta().custom_metadata_map)
    assert missing_keys(meta) == [] and set(meta) == set(METADATA_KEYS)
    assert LiteMatchConfig.from_dict(meta["config"]) == model.cfg
    assert meta["variant"] == model.cfg.variant
    assert meta["iters"] == (2 if model.cfg.variant == "ir" else None)
    assert (meta["pad_multiple"], meta["disp_bins"], meta["max_disp"]) == (PAD_MULTIPLE, model.cfg.disp_bins,
                                                                           model.cfg.max_disp)
    assert meta["input_names"] == ["left", "right"] and meta["output_names"] == ["disparity", "confidence"]
    assert meta["disparity_convention"] == DISPARITY_CONVENTION and meta["color_order"] == "RGB"
    weights = None if model.cfg.variant == "ir" else sha256_file(tiny_ckpt)     # IR: random init; base: tiny_ckpt
    assert (meta["random_init"], meta["weights_sha256"], meta["precision"], meta["opset"]) == (
        weights is None, weights, "fp32", 18)
    assert (meta["dynamic"], meta["height"], meta["width"], meta["batch"]) == (True, None, None, 1)


def test_ir_iterations_are_fixed_in_the_graph(ir):
    model, report = ir
    pair = fixture_pair(*EXPORT_SIZE, seed=3)
    d, _ = _session(report.path).run(list(OUTPUT_NAMES), dict(zip(INPUT_NAMES, pair, strict=True)))
    assert np.abs(d - _torch(model, pair, iters=1)[0]).max() > 10 * FP32_MAX_ABS_TOL   # 2 iterations, not 1


def _weight_bytes(graph: onnx.ModelProto) -> int:
    floats = (onnx.TensorProto.FLOAT, onnx.TensorProto.FLOAT16)
    return sum(len(t.raw_data) for t in graph.graph.initializer if t.data_type in floats)


def test_fp16_conversion_keeps_float32_io_and_quality(base, tmp_path):
    model, report = base
    half = to_fp16(onnx.load(str(report.path)))
    assert_plain_ops(half)
    io_types = [v.type.tensor_type.elem_type for v in [*half.graph.input, *half.graph.output]]
    assert io_types == [onnx.TensorProto.FLOAT] * 4
    assert any(t.data_type == onnx.TensorProto.FLOAT16 for t in half.graph.initializer)
    path = tmp_path / "half.onnx"
    onnx.save(half, str(path))
    (parity,) = verify_graph(path, model, sizes=[EXPORT_SIZE], batch=1, precision="fp16")
    assert parity.mean_abs_disparity <= 0.05
    # the weights take 60 % at most of their float32 bytes (the tiny graph's file is mostly graph, not weights)
    assert _weight_bytes(half) < 0.6 * _weight_bytes(onnx.load(str(report.path)))
    assert path.stat().st_size < report.size_bytes


def test_verification_rejects_a_graph_of_other_weights(base):
    _, report = base
    torch.manual_seed(1)
    other = build_model("base", config=base[0].cfg).eval()            # the same architecture, other weights
    with pytest.raises(ExportError, match=r"fp32 graph disagrees with the torch model: 64x128: max \|disparity diff\|"):
        verify_graph(report.path, other, sizes=[EXPORT_SIZE], batch=1, precision="fp32")


# --------------------------------------------------------------------------- the onnx-only example

def test_onnx_only_example_runs_without_torch(base, tmp_path):
    model, report = base
    h, w = 60, 120                                     # not multiples of 32: the example pads and crops
    left, right = (a[0].transpose(1, 2, 0).astype(np.uint8) for a in fixture_pair(h, w, seed=4))
    for name, img in (("l.png", left), ("r.png", right)):
        cv2.imwrite(str(tmp_path / name), img[:, :, ::-1])
    out = subprocess.run([sys.executable, "-X", "importtime", str(REPO / "examples" / "onnx_only.py"),
                          str(report.path), str(tmp_path / "l.png"), str(tmp_path / "r.png"),
                          "-o", str(tmp_path / "d.png"), "--raw", str(tmp_path / "d.npy")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    imported = {line.rsplit("|", 1)[-1].strip() for line in out.stderr.splitlines() if line.startswith("import time:")}
    assert "onnxruntime" in imported and not {m for m in imported if m.split(".")[0] == "torch"}
    assert cv2.imread(str(tmp_path / "d.png")).shape == (h, w, 3)
    padded = [np.pad(a.astype(np.float32), ((0, 64 - h), (0, 128 - w), (0, 0)), mode="edge")
              .transpose(2, 0, 1)[None].copy() for a in (left, right)]
    expected = _torch(model, padded)[0][0, 0, :h, :w]
    assert np.abs(np.load(tmp_path / "d.npy") - expected).max() <= FP32_MAX_ABS_TOL


# --------------------------------------------------------------------------- arguments

def test_bad_arguments_are_refused_before_tracing():
    model = build_model("base")
    with pytest.raises(ValueError, match="iters=2 applies only to the 'ir' variant"):
        export_onnx(model, "unused.onnx", iters=2)
    with pytest.raises(ValueError, match="static export needs both height and width"):
        export_onnx(model, "unused.onnx", dynamic=False, height=64)
    with pytest.raises(ValueError, match="cannot be combined with dynamic_batch"):
        export_onnx(model, "unused.onnx", batch=2, dynamic_batch=True)
    with pytest.raises(ValueError, match="opset must be >= 18"):
        export_onnx(model, "unused.onnx", opset=17)
    with pytest.raises(ValueError, match="height must be a multiple of 32 and at least 64 to trace a dynamic graph"):
        check_size(32, 128, dynamic=True)
    with pytest.raises(ValueError, match="width must be a multiple of 32 and at least 32, got 100"):
        check_size(64, 100, dynamic=False)
    check_size(32, 32, dynamic=False)
    assert not Path("unused.onnx").exists()


def test_metadata_reader_and_builder_edge_cases(tmp_path):
    assert read_metadata({"iters": "2", "producer": "not json"}) == {"iters": 2, "producer": "not json"}
    with pytest.raises(FileNotFoundError, match="ONNX graph not found"):
        read_metadata(tmp_path / "missing.onnx")
    with pytest.raises(TypeError, match="cannot read ONNX metadata from int"):
        read_metadata(42)
    cfg = build_model("base").cfg
    with pytest.raises(ValueError, match="precision must be one of fp32, fp16"):
        build_metadata(cfg, weights_sha256=None, random_init=True, opset=18, precision="bf16", height=None,
                       width=None, batch=1)
    with pytest.raises(ValueError, match="give both height and width"):
        build_metadata(cfg, weights_sha256=None, random_init=True, opset=18, precision="fp32", height=64,
                       width=None, batch=1)


def test_forbidden_and_custom_ops_are_detected():
    def graph(node: onnx.NodeProto) -> onnx.ModelProto:
        x = onnx.helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [4])
        y = onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [4])
        return onnx.helper.make_model(onnx.helper.make_graph([node], "g", [x], [y]))

    assert_plain_ops(graph(onnx.helper.make_node("Relu", ["x"], ["y"])))
    with pytest.raises(ExportError, match=r"contains \['DFT'\]"):
        assert_plain_ops(graph(onnx.helper.make_node("DFT", ["x"], ["y"])))
    with pytest.raises(ExportError, match=r"custom-domain ops \['com.microsoft::FusedConv'\]"):
        assert_plain_ops(graph(onnx.helper.make_node("FusedConv", ["x"], ["y"], domain="com.microsoft")))


def test_parity_tolerances():
    ok = Parity(64, 128, 5e-4, 1e-4, 1e-6)
    assert ok.failure("fp32") is None
    assert "max |confidence diff| 0.002" in dataclasses.replace(ok, max_abs_confidence=2e-3).failure("fp32")
    assert dataclasses.replace(ok, max_abs_disparity=float("nan")).failure("fp32") is not None
    assert dataclasses.replace(ok, max_abs_disparity=0.5).failure("fp16") is None
    assert "mean |disparity diff| 0.06" in dataclasses.replace(ok, mean_abs_disparity=0.06).failure("fp16")


# --------------------------------------------------------------------------- CLI

@pytest.mark.parametrize("args, message", [
    ([], "give --variant base|ir"),
    (["--variant", "base", "--iters", "2"], "--iters applies only to --variant ir"),
    (["--variant", "base", "--static", "--height", "64"], "--static needs --height H and --width W"),
    (["--variant", "base", "--static", "--height", "100", "--width", "128"], "height must be a multiple of 32"),
    (["--variant", "base", "--batch", "2", "--dynamic-batch"], "cannot be combined with --dynamic-batch"),
    (["--variant", "base", "--random-weights", "--weights", "x.pt"], "exclude each other"),
    (["--random-weights"], "give --variant base|ir"),
    (["--variant", "base", "--opset", "17"], "17 is not in the range x>=18"),
])
def test_cli_refuses_conflicting_options(args, message):
    result = CliRunner().invoke(main, ["export", *args])
    assert result.exit_code == 2 and message in result.output, result.output


def test_cli_exports_random_weights_loudly(base, tmp_path, monkeypatch):
    _, report = base
    calls = []

    def fake_export(model, path, **kw):
        calls.append((model.cfg, Path(path), kw))
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_bytes(report.path.read_bytes())
        return dataclasses.replace(report, path=Path(path))

    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", fake_export)
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(main, ["export", "--variant", "ir", "--iters", "3", "--random-weights",
                                       "--precision", "fp16"])
    assert result.exit_code == 0, result.output
    (cfg, path, kw), = calls
    assert (cfg.variant, cfg.ir_iters, path) == ("ir", 3, Path("export/litematch-ir-it3-fp16.onnx"))
    assert (kw["random_init"], kw["weights_sha256"], kw["iters"]) == (True, None, 3)
    assert (kw["fp16"], kw["dynamic"], kw["batch"], kw["verify"]) == (True, True, 1, True)
    assert (tmp_path / path).is_file()
    assert result.output.count("RANDOMLY INITIALISED") == 2
    assert f"{report.node_count} nodes, opset 18" in result.output and "64x128: disparity max |diff|" in result.output
    assert f"litematch infer left.png right.png --model {path} -o disp.png" in result.output


# ------------------------------------------------------------------- the cached graph, the expected time

def test_a_second_export_of_a_checkpoint_reuses_the_verified_cached_graph(base, tiny_ckpt, isolated_home, tmp_path,
                                                                          monkeypatch):
    """The first `export` of trained weights goes into the cache (the expected time said on stderr first);
    a second one, and the matcher's graph backend, reuse it without the exporter, byte for byte."""
    from litematch_sdk import StereoMatcher

    _, report = base

    def first_export(model, path, **kw):
        assert (kw["dynamic"], kw["weights_sha256"], kw["random_init"]) == (True, sha256_file(tiny_ckpt), False)
        Path(path).write_bytes(report.path.read_bytes())
        return dataclasses.replace(report, path=Path(path))

    def no_export(model, path, **kw):
        raise AssertionError("the cached graph must be reused, not exported again")

    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", first_export)
    res = CliRunner().invoke(main, ["export", "--weights", str(tiny_ckpt), "-o", str(tmp_path / "a.onnx")])
    assert res.exit_code == 0, res.output
    assert re.search(r"exporting the base graph: about \d+ (seconds|minutes) \(estimated from the model's size",
                     res.stderr)
    cached = list((isolated_home / "onnx").glob("*.onnx"))
    assert len(cached) == 1 and cached[0].read_bytes() == report.path.read_bytes()

    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", no_export)
    res = CliRunner().invoke(main, ["export", "--weights", str(tiny_ckpt), "-o", str(tmp_path / "b.onnx")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "b.onnx").read_bytes() == (tmp_path / "a.onnx").read_bytes()
    assert f"a copy of the verified cached export {cached[0]}" in res.stdout and "about" not in res.stderr
    assert f"{report.node_count} nodes" in res.stdout
    assert str(report.parity[0]) in res.stdout                        # the parity recorded at export
    matcher = StereoMatcher(tiny_ckpt, backend="onnxruntime")
    assert matcher.info["graph"] == str(cached[0])


def test_the_expected_export_time_is_said_for_the_shipped_models():
    from litematch_sdk.exporting.cache import expected_export_s, export_notice

    ir = build_model("ir")
    notice = export_notice(ir, 4)
    assert notice.startswith("exporting the ir graph at 4 iterations: about 6 minutes (estimated from the model's size")
    assert export_notice(build_model("base")).startswith("exporting the base graph: about ")
    params = sum(p.numel() for p in ir.parameters())
    assert expected_export_s(params, 8) > expected_export_s(params, 4) > expected_export_s(params // 3, None)
