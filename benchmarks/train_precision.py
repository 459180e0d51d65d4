"""bf16 vs fp32 training: steps/s and the loss curves of two same-seed runs.

    python benchmarks/train_precision.py --steps 500 --crop 64x128 --speed-crop 128x256 --threads 1 \
        --out docs/training/precision.csv

Speed: one stage-1 training step (forward, backward, AdamW) at --speed-crop, timed in rounds that
alternate fp32 and bf16 in one process, so both see the same machine load; the median seconds per
step of each. Curves: the stage-1 trainer run twice from the same seed and data, once per
precision; the two loss curves (EMA, as the trainer logs it every 20 steps) go to a CSV.
"""
from __future__ import annotations

import argparse
import csv
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.model import build_model
from litematch_sdk.training.losses import stage1_loss
from litematch_sdk.training.train import TrainConfig, autocast, is_stage1_param, to_float32, to_tensors, train

LINE = re.compile(r"step (\d+) loss ([\d.]+)")


def curve(precision: str, steps: int, crop: tuple[int, int], threads: int, workdir: Path) -> list[tuple[int, float]]:
    lines: list[str] = []
    cfg = TrainConfig(stage=1, steps=steps, batch=2, crop=crop, lr=5e-4, seed=1, threads=threads, val_pairs=1,
                      val_every=10 ** 9, ckpt_every=10 ** 9, precision=precision, out=str(workdir / precision))
    train(cfg, log=lines.append)
    return [(int(m[1]), float(m[2])) for m in map(LINE.match, lines) if m]


def step_seconds(crop: tuple[int, int], threads: int, steps: int, rounds: int) -> dict[str, float]:
    """Median seconds per stage-1 step of each precision, rounds alternating fp32 and bf16."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build_model("base").to(memory_format=torch.channels_last).train()
    opt = torch.optim.AdamW([p for n, p in model.named_parameters() if is_stage1_param(n)], lr=1e-4)
    batch = to_tensors([render_pair(k, *crop) for k in range(2)], "cpu")
    times: dict[str, list[float]] = {"fp32": [], "bf16": []}
    for _ in range(rounds):
        for precision in times:
            for i in range(steps + 1):
                t0 = time.perf_counter()
                with autocast(precision, "cpu"):
                    out = model(batch[0], batch[1], intermediates=True, stage=1)
                loss, _ = stage1_loss(to_float32(out), batch[2], batch[3], model.cfg.downsample)
                opt.zero_grad()
                loss.backward()
                opt.step()
                if i:                                   # the first step of a round warms the kernels up
                    times[precision].append(time.perf_counter() - t0)
    return {p: statistics.median(t) for p, t in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--crop", default="64x128")
    ap.add_argument("--speed-crop", default="128x256")
    ap.add_argument("--speed-steps", type=int, default=5, help="timed steps per round and precision")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    size = lambda text: tuple(int(v) for v in text.split("x"))      # noqa: E731
    speed = step_seconds(size(args.speed_crop), args.threads, args.speed_steps, args.rounds)
    print(f"{args.speed_crop}, {args.threads} thread(s), batch 2: s/step fp32 {speed['fp32']:.3f} "
          f"bf16 {speed['bf16']:.3f}  bf16 speed-up {speed['fp32'] / speed['bf16']:.2f}x", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        c32, c16 = (curve(p, args.steps, size(args.crop), args.threads, Path(tmp)) for p in ("fp32", "bf16"))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "loss_fp32", "loss_bf16"])
        w.writerows((a[0], a[1], b[1]) for a, b in zip(c32, c16))
    gap = max(abs(a[1] - b[1]) / a[1] for a, b in zip(c32[len(c32) // 2:], c16[len(c16) // 2:]))
    print(f"{args.steps}-step curves at {args.crop}: final EMA loss fp32 {c32[-1][1]:.4f} bf16 {c16[-1][1]:.4f}, "
          f"max relative gap over the second half {gap:.1%}")


if __name__ == "__main__":
    sys.exit(main())
