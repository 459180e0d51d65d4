"""The exported graph without its channel Splits: each 1x1 conv -> depth-wise conv -> Split(k) chain
(the Q/K/V projections' and the gated feed-forwards' ``chunk``) becomes k (1x1, depth-wise) pairs on
their rows of the same weights, which is the same arithmetic per output channel.

OpenVINO's CPU plugin runs those Splits (on the convolutions' blocked layout) with its reference
kernel: `benchmarks/openvino_profile.py --by-type` puts them at ~9 % of the base graph's time with no
MAC done. This writes the rewritten graph, checks it against the original on onnxruntime (max |delta|
of both outputs on a procedural pair) and times both on OpenVINO f32, interleaved:

    python benchmarks/split_free_graph.py --out runs/split-free.onnx --size 384x1248 --rounds 5
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import onnx
from onnx import helper, numpy_helper

from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.evaluation.latency import parse_size

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "weights_manifest/files/litematch-base-synth-v5.onnx"


def _attrs(node: onnx.NodeProto) -> dict:
    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def split_free(model: onnx.ModelProto) -> int:
    """Rewrite `model` in place (see the module docstring); returns how many Splits went."""
    g = model.graph
    inits = {t.name: numpy_helper.to_array(t) for t in g.initializer}
    made = {o: n for n in g.node for o in n.output}
    readers: dict[str, int] = {}
    for n in g.node:
        for i in n.input:
            readers[i] = readers.get(i, 0) + 1

    def conv(name: str) -> onnx.NodeProto | None:
        n = made.get(name)
        ok = n is not None and n.op_type == "Conv" and n.input[1] in inits and readers.get(name) == 1
        return n if ok and (len(n.input) < 3 or n.input[2] in inits) else None

    nodes, gone, new_inits, done = [], set(), [], 0
    for n in g.node:
        dw = conv(n.input[0]) if n.op_type == "Split" and len(n.input) == 1 and _attrs(n).get("axis") == 1 else None
        pw = conv(dw.input[0]) if dw is not None else None
        k = len(n.output)
        if pw is None or _attrs(dw).get("group") != inits[dw.input[1]].shape[0] or inits[pw.input[1]].shape[0] % k:
            nodes.append(n)
            continue
        c = inits[pw.input[1]].shape[0] // k
        gone |= {pw.name, dw.name}
        for i, out in enumerate(n.output):
            rows = slice(i * c, (i + 1) * c)
            ins = []
            for conv_node in (pw, dw):
                names = []
                for j, tensor in enumerate(conv_node.input[1:]):
                    names.append(f"{n.name}.{conv_node.name}.{i}.{j}")
                    new_inits.append(numpy_helper.from_array(inits[tensor][rows], names[-1]))
                ins.append(names)
            mid = f"{n.name}.mid.{i}"
            nodes.append(helper.make_node("Conv", [pw.input[0], *ins[0]], [mid], name=f"{n.name}.pw.{i}", **_attrs(pw)))
            nodes.append(helper.make_node("Conv", [mid, *ins[1]], [out], name=f"{n.name}.dw.{i}",
                                          **{**_attrs(dw), "group": c}))
        done += 1
    del g.node[:]
    g.node.extend(x for x in nodes if x.name not in gone)
    g.initializer.extend(new_inits)
    read = {i for x in g.node for i in x.input}
    unread = [t for t in g.initializer if t.name not in read]
    for t in unread:
        g.initializer.remove(t)
    return done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--graph", type=Path, default=SHIPPED)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--size", type=parse_size, default=(384, 1248), help="timing size")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds (0: none)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    from int8_quantisation import fold_conv_weights  # this script's folder is on sys.path when run as one

    model = onnx.load(str(args.graph))
    fold_conv_weights(model)                  # the cross-view Q/K/V rows, computed in the graph, as initializers
    done = split_free(model)
    onnx.checker.check_model(model)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(args.out))
    import onnxruntime as ort

    pair = render_pair(0, 256, 512)
    feeds = {k: np.ascontiguousarray(a.transpose(2, 0, 1)[None], dtype=np.float32)
             for k, a in (("left", pair.left), ("right", pair.right))}
    a, b = (ort.InferenceSession(str(p)).run(None, feeds) for p in (args.graph, args.out))
    print(f"{done} Splits rewritten into {args.out}; max |delta| against {args.graph.name} at 256x512 on "
          f"onnxruntime: disparity {np.abs(a[0] - b[0]).max():.2e} px, confidence {np.abs(a[1] - b[1]).max():.2e}")
    if args.rounds:
        from precision_contract import interleaved

        from litematch_sdk import StereoMatcher

        load = os.getloadavg()[0]
        med = interleaved({p.name: StereoMatcher(str(p), backend="openvino", precision="f32", threads=args.threads)
                           for p in (args.graph, args.out)}, args.size, args.rounds)
        print(f"OpenVINO f32 at {args.size[0]}x{args.size[1]}, {args.threads} threads, median of {args.rounds} "
              f"interleaved: {med} -> x{med[args.graph.name] / med[args.out.name]:.3f} "
              f"(load {load:.1f} -> {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
