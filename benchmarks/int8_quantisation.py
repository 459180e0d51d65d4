"""int8 post-training quantisation of the exported base graph with NNCF, judged by the accuracy contract.

NNCF quantises the ONNX graph (default: the shipped `litematch-base-synth-v5.onnx`) into a standard
QDQ ``.onnx`` (8-bit weights and activations where `--scope` allows, everything else left float),
calibrated ONLY on procedural pairs `render_pair(seed)` with training seeds (never the bundled
sample, the held-out set or the real pair). The graph keeps the f32 graph's LiteMatch metadata, so
`StereoMatcher` and the manifest read it as the same model. Then `precision_contract.py` runs it on
onnxruntime and OpenVINO (f32 inference precision: only the quantised ops differ) against the f32
graph, and with ``--speed-size`` times it interleaved with onnxruntime f32 and OpenVINO f32.

Scopes (`SCOPES`): what is quantised, by the weight names of the f32 graph's convolutions; every
MatMul (the high-pass filter, attention, correlation) stays float in all but "all":

    pip install nncf                                 # 3.4 with openvino 2026.5 here
    python benchmarks/int8_quantisation.py --scope convs --out runs/int8 --speed-size 384x1248
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from litematch_sdk.data.synthetic import HELDOUT_SEED_BASE, render_pair
from litematch_sdk.evaluation.latency import parse_size

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "weights_manifest/files/litematch-base-synth-v5.onnx"
#: Calibration seeds: training seeds, far from the sample's 20,000,000 and the held-out set's.
CALIB_SEED0 = 1_000_000
#: scope -> the convolution weight-name prefixes left float (None: NNCF's default over the whole graph).
SCOPES: dict[str, tuple[str, ...] | None] = {
    "all": None,
    "convs": (),
    "no-cost": ("model.cost_refine.",),
    "no-refine": ("model.cost_refine.", "model.refine."),
    "encoders": ("model.cost_refine.", "model.refine.", "cat_"),
}


def calibration_pairs(n: int, size: tuple[int, int]) -> list[dict[str, np.ndarray]]:
    """`n` procedural pairs at `size` as graph feeds (1,3,H,W float32 RGB 0..255)."""
    if CALIB_SEED0 + n >= HELDOUT_SEED_BASE:
        raise ValueError(f"--calib {n} reaches the held-out seeds ({HELDOUT_SEED_BASE}); use fewer pairs")
    feeds = []
    for seed in range(CALIB_SEED0, CALIB_SEED0 + n):
        s = render_pair(seed, *size)
        feeds.append({k: np.ascontiguousarray(a.transpose(2, 0, 1)[None], dtype=np.float32)
                      for k, a in (("left", s.left), ("right", s.right))})
    return feeds


def float_nodes(model, scope: str) -> list[str]:
    """ONNX node names `scope` keeps float: every MatMul, and the convolutions whose weight starts
    with one of the scope's prefixes."""
    kept = SCOPES[scope]
    if kept is None:
        return []
    return [n.name for n in model.graph.node if n.op_type == "MatMul"
            or (n.op_type == "Conv" and n.input[1].startswith(kept))]


def fold_conv_weights(model) -> int:
    """Replace each convolution weight computed in the graph from constants (the cross-view Q/K/V
    projection's Slice + Concat of one parameter) by its value as an initializer, in place: NNCF
    quantises only weights it can read; returns how many were folded."""
    from onnx import helper, numpy_helper
    from onnx.reference import ReferenceEvaluator

    inits = {t.name for t in model.graph.initializer}
    made = {o: n for n in model.graph.node for o in n.output}
    computed = sorted({n.input[i] for n in model.graph.node if n.op_type == "Conv" for i in (1, 2)
                       if len(n.input) > i and n.input[i] and n.input[i] not in inits})
    if not computed:
        return 0
    needed, todo = set(), list(computed)
    while todo:
        node = made.get(todo.pop())
        if node is None or node.name in needed:
            continue
        needed.add(node.name)
        todo.extend(i for i in node.input if i and i not in inits)
    nodes = [n for n in model.graph.node if n.name in needed]
    if any(i in {x.name for x in model.graph.input} for n in nodes for i in n.input):
        raise ValueError("a convolution weight depends on a graph input; it cannot be folded")
    outputs = [helper.make_tensor_value_info(c, 0, None) for c in computed]
    sub = helper.make_model(helper.make_graph(nodes, "weights", [], outputs, list(model.graph.initializer)),
                            opset_imports=model.opset_import)
    values = ReferenceEvaluator(sub).run(None, {})
    model.graph.initializer.extend(numpy_helper.from_array(v, c) for c, v in zip(computed, values))
    users = {i for n in model.graph.node if n.name not in needed for i in n.input} - set(computed)
    live = set()
    for n in reversed(nodes):                     # a node is live when a live node or the rest reads it
        if set(n.output) & users:
            live.add(n.name)
            users |= set(n.input)
    for n in nodes:
        if n.name not in live:
            model.graph.node.remove(n)
    read = {i for n in model.graph.node for i in n.input}
    unread = [t for t in model.graph.initializer if t.name not in read]
    for t in unread:
        model.graph.initializer.remove(t)
    return len(computed)


def quantise_openvino(graph: Path, out: Path, feeds: list[dict[str, np.ndarray]], scope: str) -> float:
    """NNCF int8 PTQ of `graph` read by OpenVINO, in `scope`, saved as OpenVINO IR `out` (.xml; the
    graph's metadata rides in its rt_info); the seconds it took."""
    import nncf
    import onnx
    import openvino as ov

    names = set(float_nodes(onnx.load(str(graph)), scope))
    model = ov.Core().read_model(str(graph))
    keep = [op.get_friendly_name() for op in model.get_ordered_ops()
            if op.get_friendly_name().split("/")[0] in names]
    t0 = time.perf_counter()
    quantised = nncf.quantize(model, nncf.Dataset(feeds), subset_size=len(feeds),
                              preset=nncf.QuantizationPreset.MIXED,
                              ignored_scope=nncf.IgnoredScope(names=keep, validate=False))
    seconds = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    ov.save_model(quantised, str(out))
    return seconds


def quantise(graph: Path, out: Path, feeds: list[dict[str, np.ndarray]], scope: str) -> float:
    """NNCF int8 PTQ of `graph` in `scope`, saved as `out` with `graph`'s metadata; the seconds it took."""
    import nncf
    import onnx

    model = onnx.load(str(graph))
    fold_conv_weights(model)
    model = onnx.shape_inference.infer_shapes(model)              # NNCF reads every edge's dtype
    t0 = time.perf_counter()
    ignored = nncf.IgnoredScope(names=float_nodes(model, scope), validate=False)
    quantised = nncf.quantize(model, nncf.Dataset(feeds), subset_size=len(feeds),
                              preset=nncf.QuantizationPreset.MIXED, ignored_scope=ignored)
    seconds = time.perf_counter() - t0
    del quantised.metadata_props[:]
    quantised.metadata_props.extend(model.metadata_props)    # "precision" stays fp32: its I/O and float ops
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(quantised, str(out))
    return seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--graph", type=Path, default=SHIPPED, help="the f32 .onnx graph to quantise")
    ap.add_argument("--scope", default="convs", choices=tuple(SCOPES))
    ap.add_argument("--calib", type=int, default=12, help="calibration pairs")
    ap.add_argument("--calib-size", type=parse_size, default=(256, 512))
    ap.add_argument("--out", type=Path, default=ROOT / "runs/int8")
    ap.add_argument("--format", default="onnx", choices=("onnx", "openvino"),
                    help="quantise the ONNX graph (a QDQ .onnx) or OpenVINO's model of it (an IR .xml)")
    ap.add_argument("--skip-contract", action="store_true", help="only write the graph")
    ap.add_argument("--speed-size", default=None, help="passed to precision_contract.py")
    ap.add_argument("--threads", default="2")
    args = ap.parse_args()
    path = args.out / f"{args.graph.stem}-int8-{args.scope}.{'onnx' if args.format == 'onnx' else 'xml'}"
    run = quantise if args.format == "onnx" else quantise_openvino
    seconds = run(args.graph, path, calibration_pairs(args.calib, args.calib_size), args.scope)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) in {seconds:.0f} s", flush=True)
    if args.skip_contract:
        return
    from precision_contract import main as contract  # this script's folder is on sys.path when run as one

    backends = "onnxruntime,openvino" if args.format == "onnx" else "openvino"
    contract(["--model", str(args.graph), "--backend", backends, "--precision", "int8",
              "--int8-graph", str(path), "--threads", args.threads, "--out", str(args.out),
              *(["--speed-size", args.speed_size] if args.speed_size else [])])


if __name__ == "__main__":
    main()
