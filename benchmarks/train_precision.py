"""bf16 vs fp32 training: steps/s and the loss curves of two same-seed runs (issue 11).

    python benchmarks/train_precision.py --steps 500 --crop 64x128 --threads 1 --out docs/training/precision.csv

Runs the stage-1 trainer twice from the same seed and data, once per precision, one after the
other (on a shared machine, read the speed-up with the load in mind), prints seconds per step and
writes the two loss curves (EMA, as the trainer logs it every 20 steps) to a CSV.
"""
from __future__ import annotations

import argparse
import csv
import re
import sys
import tempfile
import time
from pathlib import Path

from litematch_sdk.train import TrainConfig, train

LINE = re.compile(r"step (\d+) loss ([\d.]+)")


def run(precision: str, steps: int, crop: tuple[int, int], threads: int, workdir: Path) -> tuple[list, float]:
    lines: list[str] = []
    cfg = TrainConfig(stage=1, steps=steps, batch=2, crop=crop, lr=5e-4, seed=1, threads=threads, val_pairs=1,
                      val_every=10 ** 9, ckpt_every=10 ** 9, precision=precision, out=str(workdir / precision))
    t0 = time.perf_counter()
    train(cfg, log=lines.append)
    seconds = time.perf_counter() - t0
    curve = [(int(m[1]), float(m[2])) for m in map(LINE.match, lines) if m]
    return curve, seconds / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--crop", default="64x128")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    crop = tuple(int(v) for v in args.crop.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        results = {p: run(p, args.steps, crop, args.threads, Path(tmp)) for p in ("fp32", "bf16")}
    (c32, s32), (c16, s16) = results["fp32"], results["bf16"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "loss_fp32", "loss_bf16"])
        w.writerows((a[0], a[1], b[1]) for a, b in zip(c32, c16))
    gap = max(abs(a[1] - b[1]) / a[1] for a, b in zip(c32[len(c32) // 2:], c16[len(c16) // 2:]))
    print(f"s/step fp32 {s32:.3f} bf16 {s16:.3f}  speed-up {s32 / s16:.2f}x  "
          f"final EMA loss fp32 {c32[-1][1]:.4f} bf16 {c16[-1][1]:.4f}  max relative gap (second half) {gap:.1%}")


if __name__ == "__main__":
    sys.exit(main())
