"""Pre- and post-processing overhead of `StereoMatcher.predict` relative to the network.

    python benchmarks/prepost_overhead.py                     # 384x1248, base, torch, CPU
    python benchmarks/prepost_overhead.py --height 61 --width 93 --repeats 3

Runs the torch backend with random weights (the timing does not depend on them) on a
uint8 RGB pair and reads the latency split from the result metadata: preprocess (image
conversion, resize, padding, layout) and postprocess (cropping, resizing back, validity)
versus the model call. Prints the medians and the ratio (pre + post) / model; exits 1
when the ratio exceeds --target (default 5 %).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import warnings

import numpy as np

from litematch_sdk import StereoMatcher


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--height", type=int, default=384)
    p.add_argument("--width", type=int, default=1248)
    p.add_argument("--variant", choices=("base", "ir"), default="base")
    p.add_argument("--repeats", type=int, default=5, help="timed predictions (after one warm-up)")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads [default: torch's]")
    p.add_argument("--scale", type=float, default=None, help="also resize by this factor (adds resize cost)")
    p.add_argument("--target", type=float, default=0.05, help="maximum (pre + post) / model ratio")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (args.height, args.width, 3), dtype=np.uint8)
    right = np.roll(left, -8, axis=1)
    warnings.filterwarnings("ignore", message="LiteMatch is running with UNTRAINED")   # timing only
    matcher = StereoMatcher(args.variant, backend="torch", device="cpu", threads=args.threads, random_init=True)
    matcher.predict(left, right, scale=args.scale)                                      # warm-up
    runs = [matcher.predict(left, right, scale=args.scale).metadata["latency_ms"] for _ in range(args.repeats)]
    med = {k: statistics.median(r[k] for r in runs) for k in ("preprocess", "model", "postprocess")}
    ratio = (med["preprocess"] + med["postprocess"]) / med["model"]
    print(f"{args.variant} at {args.height}x{args.width} (HxW), torch CPU, {matcher.info['threads']} threads, "
          f"median of {args.repeats}:")
    for name, ms in med.items():
        print(f"  {name:<12} {ms:10.2f} ms")
    verdict = "ok" if ratio <= args.target else "ABOVE TARGET"
    print(f"  (pre + post) / model = {ratio:.2%} (target <= {args.target:.0%}): {verdict}")
    return 0 if ratio <= args.target else 1


if __name__ == "__main__":
    sys.exit(main())
