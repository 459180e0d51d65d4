"""Training throughput on 1 process vs N DDP ranks (gloo on 127.0.0.1), one thread each.

    python benchmarks/train_ddp.py --ranks 2 --steps 40 --crop 64x96 --batch 2

Runs `litematch train --stage 1` (base model, random init, fp32) once as one process and once as
N ranks under torchrun, the same flags and global batch, alternating for --rounds. Seconds per
step: rank 0's logged phase times (data + forward + backward + optimiser; under DDP backward
includes the gradient all-reduce) averaged over the last 20-step log window, so start-up and
warm-up are left out. Pairs/s = global batch / seconds per step; the ratio compares the two.
"""
from __future__ import annotations

import argparse
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

SPLIT = re.compile(r"step (\d+) loss .* s/step: (.*)$")


def seconds_per_step(log: str) -> float:
    """The sum of the phase seconds on the last `step N ... s/step:` line of a trainer log."""
    lines = [m for m in map(SPLIT.search, log.splitlines()) if m]
    if not lines:
        raise RuntimeError(f"no step line in the trainer log:\n{log[-2000:]}")
    parts = lines[-1][2].split()
    return sum(float(v) for v in parts[1::2])


def run(ranks: int, args: argparse.Namespace, out: Path) -> float:
    train = ["train", "--stage", "1", "--steps", str(args.steps), "--batch", str(args.batch), "--crop", args.crop,
             "--threads", "1", "--precision", "fp32", "--val-every", str(10 ** 9), "--out", str(out)]
    if ranks == 1:
        cmd = [sys.executable, "-m", "litematch_sdk.cli", *train]
    else:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc-per-node", str(ranks),
               "--master-addr", "127.0.0.1", "--master-port", str(port), "-m", "litematch_sdk.cli", *train]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo"}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    return seconds_per_step(done.stderr)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--steps", type=int, default=40, help="at least 40: the last 20-step window is timed")
    ap.add_argument("--crop", default="64x96")
    ap.add_argument("--batch", type=int, default=2, help="global batch (each rank takes batch / ranks)")
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    times: dict[int, list[float]] = {1: [], args.ranks: []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for n in times:
                times[n].append(run(n, args, Path(tmp) / f"{n}-{r}"))
    rate = {n: args.batch / statistics.median(t) for n, t in times.items()}
    for n, t in times.items():
        print(f"{n} process(es): {statistics.median(t):.3f} s/step, {rate[n]:.2f} pairs/s")
    print(f"ratio {args.ranks} vs 1: {rate[args.ranks] / rate[1]:.2f}x")


if __name__ == "__main__":
    main()
