"""IR(N) against base on the torch backend, timed interleaved in one process.

`litematch bench` times each variant in its own run, so a load change between the two runs moves
their ratio; here each round runs base then IR once on the same pair, as StereoMatcher's torch
backend does (channels-last, inference mode). Random weights: latency does not depend on them.

    python benchmarks/ir_vs_base.py --size 384x1248 --iters 4 --rounds 3 --threads 1
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from litematch_sdk.backends.torch_backend import TorchBackend
from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.evaluation.latency import parse_size
from litematch_sdk.model import build_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=parse_size, default=(384, 1248))
    ap.add_argument("--iters", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    pair = render_pair(0, *args.size)
    left, right = (np.ascontiguousarray(a.transpose(2, 0, 1)[None], dtype=np.float32) for a in (pair.left, pair.right))
    backends = {"base": TorchBackend(build_model("base"), "cpu", args.threads),
                f"ir({args.iters})": TorchBackend(build_model("ir", args.iters), "cpu", args.threads)}
    for b in backends.values():
        b.run(left, right)                                  # warm-up
    times: dict[str, list[float]] = {k: [] for k in backends}
    for _ in range(args.rounds):
        for name, b in backends.items():
            t0 = time.perf_counter()
            b.run(left, right)
            times[name].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    ir = f"ir({args.iters})"
    print(json.dumps({"size": "x".join(map(str, args.size)), "threads": args.threads, "times_s": times,
                      "median_s": med, f"{ir} / base (medians)": med[ir] / med["base"],
                      f"{ir} / base (fastest)": min(times[ir]) / min(times["base"]),
                      "loadavg": os.getloadavg()[0]}, indent=1))


if __name__ == "__main__":
    main()
