"""The exported QDQ graph of `qat_int8.py` on onnxruntime and OpenVINO: agreement, accuracy, speed.

`int8_graph` exports the fine-tuned fake-quant model (weight scales frozen) through the SDK's
exporter (dynamo, opset 18, dynamic H/W) and stores each quantised weight as an int8 initializer
feeding its DequantizeLinear (the exporter writes float weights behind a QuantizeLinear), so the
file holds int8 weights. OpenVINO runs it at an f32 inference precision, so that only the int8
convolutions differ from fp32 (bf16 would add its own error).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import onnx
from onnx import numpy_helper
from precision_contract import compare_sets, disparities, interleaved

from litematch_sdk.backends.openvino_backend import OpenVinoBackend
from litematch_sdk.backends.ort_backend import OrtBackend
from litematch_sdk.exporting.export import export_onnx
from litematch_sdk.runtime.matcher import StereoMatcher
from litematch_sdk.training import qat

ROOT = Path(__file__).resolve().parents[1]
FP32_GRAPH = ROOT / "weights_manifest/files/litematch-base-synth-v5.onnx"


def fold_weight_quantizers(model: onnx.ModelProto) -> int:
    """QuantizeLinear(float initializer) -> an int8 initializer, and the Clip the exporter puts
    after a per-channel one, in place (so each weight DequantizeLinear reads an initializer, which
    onnxruntime's QDQ fusion needs); returns how many QuantizeLinear were folded."""
    inits = {t.name: t for t in model.graph.initializer}
    consts = {n.output[0]: n for n in model.graph.node if n.op_type == "Constant"}
    done: dict[str, np.ndarray] = {}

    def value(name: str) -> np.ndarray | None:
        if name in done:
            return done[name]
        if name in inits:
            return numpy_helper.to_array(inits[name])
        node = consts.get(name)
        return None if node is None else numpy_helper.to_array(node.attribute[0].t)

    keep, folded = [], 0
    for node in model.graph.node:
        if node.op_type == "QuantizeLinear":
            x, scale = value(node.input[0]), value(node.input[1])
            zero = value(node.input[2]) if len(node.input) > 2 else np.zeros((), np.uint8)
            if x is not None and scale is not None and zero is not None:
                axis = next((a.i for a in node.attribute if a.name == "axis"), 1)
                shape = [1] * x.ndim
                if scale.ndim:
                    shape[axis] = -1
                lo, hi = (-128, 127) if zero.dtype == np.int8 else (0, 255)
                q = np.clip(np.rint(x / scale.reshape(shape)) + zero.reshape(shape).astype(np.int32), lo, hi)
                done[node.output[0]] = q.astype(zero.dtype)
                folded += 1
                continue
        x = value(node.input[0]) if node.op_type == "Clip" else None
        if x is not None and x.dtype in (np.int8, np.uint8):
            bounds = [value(i) if i else None for i in node.input[1:3]]
            if all(b is not None for b in bounds):
                done[node.output[0]] = np.clip(x, *bounds).astype(x.dtype)
                continue
        keep.append(node)
    used_now = {i for n in keep for i in n.input} | {o.name for o in model.graph.output}
    model.graph.initializer.extend(numpy_helper.from_array(a, k) for k, a in done.items() if k in used_now)
    del model.graph.node[:]
    model.graph.node.extend(keep)
    used = {i for n in model.graph.node for i in n.input}
    live = [t for t in model.graph.initializer if t.name in used or t.name in {o.name for o in model.graph.output}]
    del model.graph.initializer[:]
    model.graph.initializer.extend(live)
    return folded


def int8_graph(student, info, path: Path) -> dict[str, Any]:
    qat.freeze(student)
    report = export_onnx(student, path, verify=False, weights_sha256=info.sha256, random_init=False)
    model = onnx.load(str(path))
    folded = fold_weight_quantizers(model)
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(path))
    ops = [n.op_type for n in model.graph.node]
    return {"path": str(path), "size_bytes": path.stat().st_size, "export_seconds": report.seconds,
            "QuantizeLinear": ops.count("QuantizeLinear"), "DequantizeLinear": ops.count("DequantizeLinear"),
            "Conv": ops.count("Conv"), "weight_quantizers_folded": folded}


def backends(int8: Path, threads: int) -> dict[str, Any]:
    return {"onnxruntime fp32": OrtBackend(FP32_GRAPH, "cpu", threads),
            "onnxruntime int8": OrtBackend(int8, "cpu", threads),
            "openvino f32": OpenVinoBackend(FP32_GRAPH, "f32", threads, None),
            "openvino int8+f32": OpenVinoBackend(int8, "f32", threads, None)}


def speed(runs: dict[str, Any], size: tuple[int, int], rounds: int) -> dict[str, Any]:
    med = interleaved({name: StereoMatcher.from_backend(b, model=name) for name, b in runs.items()}, size, rounds)
    return {"size": f"{size[0]}x{size[1]}", "rounds": rounds, "median_s": med,
            "int8_speedup": {"onnxruntime": med["onnxruntime fp32"] / med["onnxruntime int8"],
                             "openvino": med["openvino f32"] / med["openvino int8+f32"]}}


def run_graphs(teacher, student, info, sets, ref, args) -> dict[str, Any]:
    from litematch_sdk.backends.torch_backend import TorchBackend

    path = args.out / "litematch-base-synth-v5-int8.onnx"
    out: dict[str, Any] = {"export": int8_graph(student, info, path)}
    print(out["export"], flush=True)
    torch_q = disparities(StereoMatcher.from_backend(TorchBackend(student, threads=args.threads), model="q"), sets)
    runs = backends(path, args.threads)
    for name, b in runs.items():
        d = disparities(StereoMatcher.from_backend(b, model=name), sets)
        out[name] = {"vs_fp32_torch": compare_sets(ref, d, sets)}
        if "int8" in name:
            out[name]["vs_torch_fake_quant"] = compare_sets(torch_q, d, sets)
        print(name, out[name], flush=True)
    if args.speed:
        out["speed"] = speed(runs, args.size, args.rounds)
        print(out["speed"], flush=True)
    return out
