"""How much the soft-argmax read-outs snap to whole cost-volume bins (1 bin = 4 px) on real pairs.

The CVC loss (section 3.2) pulls Softmax(C) towards the one-hot of round(GT/4), so a cost volume
trained hard on it reads out near-integer bins: a slanted floor becomes 4-px steps, and each step
is up to 2 px off, which is Bad-2 territory. This prints, per read-out (D0, D2, D'2, final / 4),
the share of pixels whose value lies within 1/8 bin of an integer, next to the ground truth's
share (about 25 % for a disparity spread over many bins), and the EPE / Bad-2 of the final output
(D_base for base, the last IR iterate for ir).

    litematch data middlebury --out runs/middlebury-real
    python experiments/subbin_snapping.py --model base --root runs/middlebury-real
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from litematch_sdk.core.config import MIN_SIDE, PAD_MULTIPLE
from litematch_sdk.data.datasets import open_dataset
from litematch_sdk.runtime.preprocess import make_plan, to_network
from litematch_sdk.weights import load_model

NEAR = 1 / 8        # "near an integer": within 1/8 bin (0.5 px at full resolution)


def near_integer_share(bins: np.ndarray) -> float:
    """Share of values within NEAR of a whole number."""
    frac = bins - np.round(bins)
    return float((np.abs(frac) <= NEAR).mean())


@torch.no_grad()
def readouts(model, left: np.ndarray, right: np.ndarray) -> dict[str, np.ndarray]:
    """D0, D2, D'2 (1/4 res, in bins) and the final disparity (full res, in px) on the image area."""
    factor = model.cfg.downsample
    plan = make_plan(left.shape[:2], multiple=PAD_MULTIPLE, min_side=MIN_SIDE)
    out = model(torch.from_numpy(to_network(left, plan)), torch.from_numpy(to_network(right, plan)),
                intermediates=True)
    h, w = left.shape[:2]
    quarter = {k: out[k][0, 0, :h // factor, :w // factor].numpy() for k in ("D0", "D2", "D2_refined")}
    return {**quarter, "final": out["disparity"][0, 0, :h, :w].numpy()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", required=True, help="manifest name or .pt (repeatable)")
    ap.add_argument("--root", type=Path, required=True, help="a Middlebury-layout folder of pairs")
    args = ap.parse_args()
    torch.set_num_threads(1)
    samples = list(open_dataset("middlebury", str(args.root)))
    gt = np.concatenate([s.disp[s.valid] for s in samples]) / 4
    print(f"ground truth / 4 within 1/8 bin of an integer: {100 * near_integer_share(gt):.1f} %")
    for name in args.model:
        model, _ = load_model(name)
        shares: dict[str, list[np.ndarray]] = {}
        errs = []
        for s in samples:
            r = readouts(model.eval(), s.left, s.right)
            for k, v in r.items():
                shares.setdefault(k, []).append((v / 4 if k == "final" else v).ravel())
            errs.append(np.abs(r["final"] - s.disp)[s.valid])
        e = np.concatenate(errs)
        cols = "  ".join(f"{k} {100 * near_integer_share(np.concatenate(v)):.1f} %" for k, v in shares.items())
        print(f"{name}: {cols}  |  final EPE {e.mean():.3f} px, Bad-2 {100 * (e > 2).mean():.1f} %")


if __name__ == "__main__":
    main()
