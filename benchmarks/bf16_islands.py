"""Mixed bf16 in OpenVINO: which f32 islands bring the shipped graph within 0.02 px of f32, and at what speed.

    python benchmarks/bf16_islands.py --real-root /work/main/runs/middlebury-real --heldout 16
    python benchmarks/bf16_islands.py --islands bf16,pre_readout --speed-rounds 5 --threads 1

Each island is a set of graph nodes kept in f32 while OpenVINO compiles the rest with
``INFERENCE_PRECISION_HINT=bf16``: the CPU plugin skips a node whose runtime info disables precision
conversion. From Python that mark is ``rt_info["precise_0"]`` (a deprecated alias, slated for removal
in OpenVINO 2027.0), and the 2026.5 plugin honours it only after a round trip through the IR
(``save_model`` / ``read_model``), which turns it into ``DisablePrecisionConversion``; the alias writes
"dynamic:f16", which broke one island's output shapes (1x1x0x0), so the IR is edited to
"dynamic:dynamic". Nodes the plugin builds by fusion lose the mark, a node with a boolean input
(Select) cannot carry it (the compile fails) and one with a shape input (Reshape) may break the
graph, so only nodes whose inputs are all f32 (and int-to-float Converts) are marked: "all" is the
most the mechanism keeps in f32. Which module a node belongs to is read from the ONNX nodes'
``pkg.torch.onnx.name_scopes`` (needs the ``onnx`` package); "pre_readout" needs none: every node
that is not downstream of the arg-max (TopK). Mean |delta d| is against OpenVINO f32 on the same
inputs; the speed rounds interleave onnxruntime f32, OpenVINO f32 and every island at ``--size``. A
CPU without native bf16 runs "bf16" as OpenVINO emulates it (meaningless here).
"""
from __future__ import annotations

import argparse
import ast
import os
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from litematch_sdk.io import load_image

REPO = Path(__file__).resolve().parents[1]
GRAPH = REPO / "weights_manifest" / "files" / "litematch-base-synth-v5.onnx"
HEAVY = {"Convolution", "GroupConvolution", "MatMul"}
MARK = 'name="DisablePrecisionConversion" version="0" value'
ENCODERS = ("model.e1", "model.e2", "model.fusions")


def top(scope: list[str]) -> str:
    return scope[0] if scope else "<top>"


#: island name -> (op, its module scope) -> keep it in f32
ISLANDS = {
    "bf16": lambda op, s: False,
    "layernorm": lambda op, s: op.get_type_name() in {"ReduceMean", "Sqrt", "Power", "Subtract", "Divide"},
    "cost_refine": lambda op, s: top(s) == "model.cost_refine",
    "refine_head": lambda op, s: top(s) == "model.refine",
    "fft_encoder": lambda op, s: top(s).startswith("model.e2"),
    "encoders": lambda op, s: top(s).startswith(ENCODERS),
    "non_heavy": lambda op, s: op.get_type_name() not in HEAVY,
    "encoders+non_heavy": lambda op, s: top(s).startswith(ENCODERS) or op.get_type_name() not in HEAVY,
    "all_but_refine_head": lambda op, s: top(s) != "model.refine",
    "pre_readout": None,                                     # structural, see pre_readout()
    "all": lambda op, s: True,
}


def markable(op) -> bool:
    import openvino as ov

    inputs = {i.get_element_type() for i in op.inputs()}
    return (op.get_type_name() not in ("Constant", "Parameter", "Result") and op.get_output_size() > 0
            and all(o.get_element_type() == ov.Type.f32 for o in op.outputs())
            and (inputs <= {ov.Type.f32} or (op.get_type_name() == "Convert" and ov.Type.boolean not in inputs)))


def scopes(model, graph: Path) -> dict[str, list[str]]:
    """OpenVINO op name -> module path, from the ONNX node names; unnamed ops inherit a neighbour's."""
    import onnx

    by_node = {}
    for n in onnx.load(str(graph), load_external_data=False).graph.node:
        props = {p.key: p.value for p in n.metadata_props}
        by_node[n.name] = ast.literal_eval(props.get("pkg.torch.onnx.name_scopes", "[]"))[1:-1]
    ops = [o for o in model.get_ordered_ops() if o.get_type_name() not in ("Constant", "Parameter", "Result")]
    out = {o.get_friendly_name(): by_node[o.get_friendly_name().split("/")[0]] for o in ops
           if o.get_friendly_name().split("/")[0] in by_node}
    changed = True
    while changed:
        changed = False
        for o in ops:
            if o.get_friendly_name() in out:
                continue
            near = [t.get_node() for x in o.outputs() for t in x.get_target_inputs()]
            near += [i.get_source_output().get_node() for i in o.inputs()]
            hit = next((n.get_friendly_name() for n in near if n.get_friendly_name() in out), None)
            if hit is not None:
                out[o.get_friendly_name()], changed = out[hit], True
    return out


def pre_readout(model) -> list:
    """Every markable node not downstream of the arg-max: encoders, correlation, cost refinement."""
    seen, todo = set(), [o for o in model.get_ordered_ops() if o.get_type_name() in ("TopK", "ArgMax")]
    while todo:
        o = todo.pop()
        if o.get_friendly_name() not in seen:
            seen.add(o.get_friendly_name())
            todo += [t.get_node() for x in o.outputs() for t in x.get_target_inputs()]
    return [o for o in model.get_ordered_ops() if markable(o) and o.get_friendly_name() not in seen]


def island_model(core, graph: Path, name: str, work: Path):
    """The graph with island `name` marked f32, read back through the IR so the CPU plugin sees the marks."""
    model = core.read_model(str(graph))
    if name == "bf16":
        return model, 0
    if name == "pre_readout":
        keep = pre_readout(model)
    else:
        scope = scopes(model, graph)
        keep = [o for o in model.get_ordered_ops()
                if markable(o) and ISLANDS[name](o, scope.get(o.get_friendly_name(), []))]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                     # "precise_0 ... is deprecated"
        for o in keep:
            o.get_rt_info()["precise_0"] = True
    xml = work / f"{name}.xml"
    import openvino as ov

    ov.save_model(model, str(xml), compress_to_fp16=False)
    text = xml.read_text()                                  # the alias disables f16 only: disable every conversion
    xml.write_text(text.replace(f'{MARK}="dynamic:f16"', f'{MARK}="dynamic:dynamic"'))
    return core.read_model(str(xml)), len(keep)


def padded(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    img = np.pad(img, ((0, -h % 32), (0, -w % 32), (0, 0)), mode="edge")
    return np.ascontiguousarray(img.astype(np.float32).transpose(2, 0, 1)[None])


def disparities(compiled, pairs) -> np.ndarray:
    req, out = compiled.create_infer_request(), []
    for left, right in pairs:
        h, w = left.shape[:2]
        res = req.infer({"left": padded(left), "right": padded(right)})
        out.append(np.array(res[compiled.output("disparity")])[0, 0, :h, :w].ravel())
    return np.concatenate(out)


def datasets(args) -> dict[str, list]:
    from litematch_sdk.data.synthetic import heldout_set

    data = {}
    if args.heldout:
        data[f"held-out x{args.heldout}"] = [(s.left, s.right) for s in heldout_set(args.heldout)]
    if args.real_root:
        d = Path(args.real_root) / "Motorcycle-quarter"
        data["real pair"] = [(load_image(d / "im0.png"), load_image(d / "im1.png"))]
    ex = REPO / "examples" / "data"
    data["bundled"] = [(load_image(ex / "left.png"), load_image(ex / "right.png"))]
    return data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--graph", type=Path, default=GRAPH)
    ap.add_argument("--islands", default=",".join(ISLANDS), help=f"comma-separated: {', '.join(ISLANDS)}")
    ap.add_argument("--heldout", type=int, default=16)
    ap.add_argument("--real-root", default=None, help="folder holding Motorcycle-quarter/im0.png, im1.png")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--size", default="384x1248", help="HxW of the speed rounds")
    ap.add_argument("--speed-rounds", type=int, default=5, help="0: accuracy only")
    args = ap.parse_args()
    import openvino as ov

    core, work = ov.Core(), Path(tempfile.mkdtemp(prefix="litematch-islands-"))
    cfg = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_NUM_THREADS": args.threads}
    data = datasets(args)
    f32 = core.compile_model(core.read_model(str(args.graph)), "CPU", {**cfg, "INFERENCE_PRECISION_HINT": "f32"})
    ref = {k: disparities(f32, v) for k, v in data.items()}
    print(f"load {os.getloadavg()[0]:.1f}; mean |delta d| against OpenVINO f32 (px), and pixels moved > 1 px")
    compiled = {"openvino f32": f32}
    for name in args.islands.split(","):
        model, marked = island_model(core, args.graph, name, work)
        c = compiled[name] = core.compile_model(model, "CPU", {**cfg, "INFERENCE_PRECISION_HINT": "bf16"})
        heavy = sum(1 for op in c.get_runtime_model().get_ordered_ops()
                    if op.get_rt_info()["layerType"].astype(str) in ("Convolution", "MatMul")
                    and op.get_rt_info()["runtimePrecision"].astype(str) == "bf16")
        cells = []
        for k, pairs in data.items():
            delta = np.abs(disparities(c, pairs) - ref[k])
            cells.append(f"{k} {delta.mean():.4f} ({100 * (delta > 1).mean():.2f} %)")
        print(f"{name:20s} {marked:4d} nodes f32, {heavy:3d} conv/matmul bf16 | " + " | ".join(cells), flush=True)
    if args.speed_rounds:
        speed(args, compiled)


def speed(args, compiled: dict) -> None:
    import onnxruntime as ort

    from litematch_sdk.data.synthetic import render_pair

    h, w = (int(v) for v in args.size.split("x"))
    s = render_pair(0, h, w)
    feed = {"left": padded(s.left), "right": padded(s.right)}
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = args.threads
    sess = ort.InferenceSession(str(args.graph), opts, providers=["CPUExecutionProvider"])
    runs = {"onnxruntime f32": lambda: sess.run(None, feed)}
    for name, c in compiled.items():
        req = c.create_infer_request()
        runs[name] = lambda req=req: req.infer(feed)
    for run in runs.values():
        run()                                                   # warm-up
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.speed_rounds):
        for name, run in runs.items():
            t = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - t)
    ort_s, ov_s = np.median(times["onnxruntime f32"]), np.median(times["openvino f32"])
    print(f"{args.size}, {args.threads} thread(s), {args.speed_rounds} interleaved rounds, "
          f"load {os.getloadavg()[0]:.1f}")
    for name, v in times.items():
        m = np.median(v)
        print(f"{name:20s} median {m:.2f} s  {ort_s / m:.2f}x onnxruntime f32  {ov_s / m:.2f}x OpenVINO f32")


if __name__ == "__main__":
    main()
