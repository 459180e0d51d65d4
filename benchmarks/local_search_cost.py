"""Time the full-resolution local search beside the network it refines, in one interleaved run.

    python benchmarks/local_search_cost.py [--size 384x1248] [--backend openvino] [--runs 3]

A random texture and its 7 px shift at the given size: each run times `runtime.local_search` on
the pair and one `predict(..., local_search=False)` of the shipped base model, and the script
prints both medians and their ratio (the search's share of a prediction's time).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from litematch_sdk import StereoMatcher
from litematch_sdk.runtime.local_search import local_search
from litematch_sdk.runtime.options import PredictOptions


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", default="384x1248")
    p.add_argument("--backend", default="openvino")
    p.add_argument("--runs", type=int, default=3)
    args = p.parse_args(argv)
    h, w = (int(v) for v in args.size.split("x"))
    left = np.random.default_rng(0).uniform(0, 255, (h, w, 3)).astype(np.float32)
    right = np.roll(left, -7, axis=1)
    disp = np.full((h, w), 7.3, np.float32)
    matcher = StereoMatcher("base", backend=args.backend)
    network = PredictOptions(local_search=False)
    matcher.predict(left, right, network)                  # warm-up
    search_s, network_s = [], []
    for _ in range(args.runs):
        t = time.perf_counter()
        local_search(left, right, disp)
        search_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        matcher.predict(left, right, network)
        network_s.append(time.perf_counter() - t)
    s, n = float(np.median(search_s)), float(np.median(network_s))
    print(f"{args.size}: local search {s * 1e3:.0f} ms, network ({args.backend}) {n * 1e3:.0f} ms, ratio {s / n:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
