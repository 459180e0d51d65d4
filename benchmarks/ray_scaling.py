"""Throughput of `litematch_sdk.ray_inference.infer_pairs` with 1, 2, ... workers, in one Ray session.

    pip install -e ".[ray]"
    python benchmarks/ray_scaling.py --pairs 12 --size 128x256 --workers 1,2       # the figures in docs/distributed.md

Writes a base model with random weights to a temporary checkpoint (throughput does not depend
on the weight values; saved once so every actor holds the same weights), renders `--pairs`
random pairs, then runs the same batch into a fresh output folder for each worker count, on
`ray.init(num_cpus=max workers)` and the torch backend, one thread per worker. Prints, per
count, the wall time of the whole job (actor start-up and model loading included) and the
steady rate (pairs after each worker's first, over the time from the first result to the last).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from litematch_sdk.io.pairing import Pair
from litematch_sdk.model import build_model
from litematch_sdk.ray_inference import BatchSpec, MatcherSpec, import_ray, infer_pairs
from litematch_sdk.weights import save_checkpoint


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", type=int, default=12)
    p.add_argument("--size", default="128x256", help="HxW of the pairs")
    p.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    h, w = (int(v) for v in args.size.split("x"))
    counts = [int(c) for c in args.workers.split(",")]
    ray = import_ray()
    with tempfile.TemporaryDirectory(prefix="litematch-ray-bench-") as tmp:
        root = Path(tmp)
        ckpt = save_checkpoint(root / "model.pt", build_model("base"))
        rng = np.random.default_rng(0)
        pairs = []
        for i in range(args.pairs):
            img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            left, right = root / "L" / f"p{i:04d}.png", root / "R" / f"p{i:04d}.png"
            left.parent.mkdir(exist_ok=True), right.parent.mkdir(exist_ok=True)
            cv2.imwrite(str(left), img), cv2.imwrite(str(right), np.roll(img, -4, axis=1))
            pairs.append(Pair.of(left, right))
        ray.init(num_cpus=max(counts), include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
        try:
            print(f"{args.pairs} pairs of {w}x{h}, base model, torch backend, 1 thread per worker")
            print("workers  wall s  pairs/s (wall)  pairs/s (steady)")
            for n in counts:
                stamps: list[tuple[float, str]] = []
                summary = infer_pairs(pairs, BatchSpec(root / f"out{n}"), MatcherSpec(str(ckpt), backend="torch"),
                                      workers=n, on_result=lambda r: stamps.append((time.perf_counter(), r["worker"])))
                assert summary.ok == args.pairs, summary.failures
                first: dict[str, float] = {}
                for t, worker in stamps:
                    first.setdefault(worker, t)
                steady = (len(stamps) - len(first)) / (stamps[-1][0] - min(first.values()))
                print(f"{n:7d}  {summary.seconds:6.1f}  {args.pairs / summary.seconds:14.2f}  {steady:16.2f}")
        finally:
            ray.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
