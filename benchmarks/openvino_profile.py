"""Per-op time of an OpenVINO-compiled graph (the CPU plugin's per-layer counters, ``PERF_COUNT``).

Compiles the graph (default: the shipped base graph) in f32 with performance counters on, runs
one procedural pair at ``--size`` (a warm-up, then ``--runs``, the counters of the last kept per op
as the median over runs), and prints the top ``--top`` executed nodes by time with their type, the
kernel the plugin chose, their share of the total and, for convolutions and matmuls, the GMAC they
do and their rate against ``--floor`` (the CPU's matmul GMAC/s on these threads). ``--by-type``
sums per op type instead. ``--json`` writes everything:

    python benchmarks/openvino_profile.py --size 384x1248 --threads 2 --json docs/results/profile.json
"""
from __future__ import annotations

import argparse
import json
import os
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from litematch_sdk.core.hardware import cpu_name
from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.evaluation.latency import parse_size

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "weights_manifest/files/litematch-base-synth-v5.onnx"


def macs(op: Any) -> float:
    """Multiply-accumulates of a runtime-graph convolution or matmul node (0 for other nodes)."""
    kind = op.get_rt_info()["layerType"].astype(str)
    if kind not in ("Convolution", "MatMul", "FullyConnected"):
        return 0.0
    out = [int(d) for d in op.get_output_partial_shape(0).to_shape()]
    if kind == "Convolution":
        w = [int(d) for d in op.input(1).get_partial_shape().to_shape()] if op.get_input_size() > 1 else []
        if len(w) < 4:
            return 0.0
        group_in = w[-3] if len(w) == 4 else w[-3]        # (O, I/g, kh, kw) or (g, O/g, I/g, kh, kw)
        return float(np.prod(out)) * group_in * w[-1] * w[-2]
    a = [int(d) for d in op.input(0).get_partial_shape().to_shape()]
    return float(np.prod(out)) * a[-1]


def profile(graph: Path, size: tuple[int, int], threads: int, runs: int) -> list[dict[str, Any]]:
    """One row per executed node: name, type, kernel, median ms over `runs`, GMAC."""
    from litematch_sdk.backends.openvino_backend import shared_core

    core = shared_core()
    compiled = core.compile_model(str(graph), "CPU", {"INFERENCE_PRECISION_HINT": "f32", "PERF_COUNT": True,
                                                      "PERFORMANCE_HINT": "LATENCY", "INFERENCE_NUM_THREADS": threads})
    pair = render_pair(0, *size)
    feeds = {k: np.ascontiguousarray(a.transpose(2, 0, 1)[None], dtype=np.float32)
             for k, a in (("left", pair.left), ("right", pair.right))}
    request = compiled.create_infer_request()
    request.infer(feeds)
    times: dict[str, list[float]] = defaultdict(list)
    facts: dict[str, tuple[str, str]] = {}
    for _ in range(runs):
        request.infer(feeds)
        for p in request.get_profiling_info():
            if p.status.name == "EXECUTED":
                times[p.node_name].append(p.real_time.total_seconds() * 1e3)
                facts[p.node_name] = (p.node_type, p.exec_type)
    work = {op.get_friendly_name(): macs(op) for op in compiled.get_runtime_model().get_ordered_ops()}
    return [{"node": name, "type": facts[name][0], "kernel": facts[name][1], "ms": float(np.median(ts)),
             "gmac": work.get(name, 0.0) / 1e9} for name, ts in times.items()]


def table(rows: list[dict[str, Any]], top: int, floor: float, by_type: bool) -> str:
    total = sum(r["ms"] for r in rows)
    if by_type:
        merged: dict[str, dict[str, Any]] = {}
        for r in rows:
            m = merged.setdefault(r["type"], {"node": f"{r['type']} x0", "type": r["type"], "kernel": "", "ms": 0.0,
                                              "gmac": 0.0, "n": 0})
            m["ms"] += r["ms"]
            m["gmac"] += r["gmac"]
            m["n"] += 1
            m["node"] = f"{r['type']} x{m['n']}"
        rows = list(merged.values())
    lines = [f"| op | type | kernel | ms | % of {total:.0f} ms | GMAC | GMAC/s | x floor time |", "|---" * 8 + "|"]
    for r in sorted(rows, key=lambda r: -r["ms"])[:top]:
        rate = f"{r['gmac'] / (r['ms'] / 1e3):.1f}" if r["gmac"] else "-"
        over = f"{r['ms'] / 1e3 / (r['gmac'] / floor):.1f}" if r["gmac"] else "-"
        lines.append(f"| {r['node'][:60]} | {r['type']} | {r['kernel']} | {r['ms']:.1f} | "
                     f"{100 * r['ms'] / total:.1f} | {r['gmac']:.2f} | {rate} | {over} |")
    gmac = sum(r["gmac"] for r in rows)
    lines.append(f"\ntotal {total:.0f} ms over {len(rows)} rows; conv/matmul {gmac:.1f} GMAC "
                 f"(floor {1e3 * gmac / floor:.0f} ms at {floor} GMAC/s)")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--graph", type=Path, default=SHIPPED)
    ap.add_argument("--size", type=parse_size, default=(384, 1248))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--top", type=int, default=10)
    ap.add_argument("--floor", type=float, default=90.0, help="matmul GMAC/s of this CPU on --threads")
    ap.add_argument("--by-type", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    rows = profile(args.graph, args.size, args.threads, args.runs)
    print(f"{args.graph.name} at {args.size[0]}x{args.size[1]}, {args.threads} threads, {cpu_name()}, "
          f"load {load:.2f} -> {os.getloadavg()[0]:.2f}")
    print(table(rows, args.top, args.floor, args.by_type))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"graph": str(args.graph), "size": list(args.size), "threads": args.threads,
                                         "cpu": cpu_name(), "loadavg": load, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
