"""onnxruntime f32 against OpenVINO (its fastest float precision, and f32) on one graph, timed interleaved.

Interleaving (each round runs every backend once) makes the ratios comparable on a machine whose
load changes while it runs; `litematch bench` times each backend in its own process instead (for
its memory peaks). Also times a fresh process's first prediction with OpenVINO's compiled-blob
cache warm (import + compile + first run) against the steady state. OpenVINO runs its fastest float
precision (`fastest_precision`: bf16 where the CPU has native bf16, opt-in since `auto` is f32), and
f32 besides where that is bf16. Random weights: latency does not depend on them; the disparity
differences printed are of random weights.

    python benchmarks/backend_speed.py --size 384x1248 --rounds 3 [--graph base.onnx] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from litematch_sdk.backends.openvino_backend import OpenVinoBackend, fastest_precision, shared_core
from litematch_sdk.backends.ort_backend import OrtBackend
from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.evaluation.latency import parse_size

FIRST_RUN = ("import sys, time; t0 = time.perf_counter(); import numpy as np; "
             "from pathlib import Path; from litematch_sdk.backends.openvino_backend import OpenVinoBackend; "
             "b = OpenVinoBackend(sys.argv[1], sys.argv[6], int(sys.argv[2]), cache_dir=Path(sys.argv[3])); "
             "x = np.random.rand(1, 3, int(sys.argv[4]), int(sys.argv[5])).astype(np.float32) * 255; "
             "b.run(x, x); print(time.perf_counter() - t0)")


def export_random(path: Path) -> None:
    import torch

    from litematch_sdk.exporting.export import export_onnx
    from litematch_sdk.model import build_model

    torch.manual_seed(0)
    export_onnx(build_model("base").eval(), path, dynamic=True, verify=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=parse_size, default=(384, 1248))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--graph", type=Path, default=None, help="An exported graph [default: export a random base]")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="litematch-speed-"))
    graph = args.graph or work / "base.onnx"
    if args.graph is None:
        export_random(graph)
    (h, w), t = args.size, args.threads
    pair = render_pair(0, h, w)
    left, right = (np.ascontiguousarray(a.transpose(2, 0, 1)[None], dtype=np.float32) for a in (pair.left, pair.right))
    out: dict = {"size": f"{h}x{w}", "threads": t, "loadavg_start": os.getloadavg()[0]}
    auto = fastest_precision(shared_core())                  # the name is historical: bf16 where native
    fast, ref = f"openvino {auto}", "onnxruntime f32"
    makers = {ref: lambda: OrtBackend(graph, "cpu", t),
              fast: lambda: OpenVinoBackend(graph, auto, t, cache_dir=work / "ovcache")}
    if auto != "f32":
        makers["openvino f32"] = lambda: OpenVinoBackend(graph, "f32", t, cache_dir=None)
    backends = {}
    for name, make in makers.items():
        t0 = time.perf_counter()
        backends[name] = make()
        out[f"setup_s {name}"] = time.perf_counter() - t0
        backends[name].run(left, right)                      # warm-up
    times: dict[str, list[float]] = {k: [] for k in backends}
    disp = {}
    for _ in range(args.rounds):
        for name, b in backends.items():
            t0 = time.perf_counter()
            disp[name] = b.run(left, right)[0]
            times[name].append(time.perf_counter() - t0)
    for name, ts in times.items():
        out[f"median_s {name}"] = float(np.median(ts))
        if name != ref:
            out[f"speed {name} / {ref} (medians)"] = float(np.median(times[ref]) / np.median(ts))
    if auto != "f32":
        out[f"speed {fast} / openvino f32 (medians)"] = out["median_s openvino f32"] / out[f"median_s {fast}"]
        out["max |openvino f32 - onnxruntime| px"] = float(np.abs(disp["openvino f32"] - disp[ref]).max())
    out[f"mean |{fast} - onnxruntime| px (random weights)"] = float(np.abs(disp[fast] - disp[ref]).mean())
    out[f"max |{fast} - onnxruntime| px (random weights)"] = float(np.abs(disp[fast] - disp[ref]).max())
    first = subprocess.run([sys.executable, "-c", FIRST_RUN, str(graph), str(t), str(work / "ovcache"), str(h), str(w),
                            auto], capture_output=True, text=True, check=True)
    out["fresh process first prediction s (cache warm)"] = float(first.stdout)
    out[f"first prediction / steady ({fast})"] = float(first.stdout) / out[f"median_s {fast}"]
    out["loadavg_end"] = os.getloadavg()[0]
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
