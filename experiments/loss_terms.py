"""Each training-loss term of one or more checkpoints on held-out synthetic pairs: which read-out drifted.

L_stage1's Smooth-L1 on D0 and D2 (1/4 resolution, in bins) and CVC on C0 and C2, and L_stage2's
terms (D_base, and each IR iterate with its gamma weight), averaged over the first N pairs of the
fixed held-out set at 256x512 (never trained on). Found the session-6 drift of the joint stage:
its C2 read-out lost accuracy (L1 on D2 from 1.0 to 3.3 bins) while D0 stayed put. Also prints, per
volume, how steep the sub-bin read-out's gradient is: |d offset / d logit| = 0.5 / |curvature| at the
arg-max, over pixels whose offset is not clamped (median, 99th percentile, max), to tell a
gradient explosion of the parabola from a drift.

    python experiments/loss_terms.py base runs/s6/base-diverged/last.pt --pairs 6
"""
from __future__ import annotations

import argparse

import torch

from litematch_sdk.data.synthetic import heldout_set
from litematch_sdk.training.losses import stage1_loss, stage2_loss
from litematch_sdk.training.train import to_tensors
from litematch_sdk.weights import load_model


def offset_gradient(cost: torch.Tensor) -> torch.Tensor:
    """0.5 / |curvature| at each pixel's arg-max where the parabola's offset is not clamped (as in
    `litematch_sdk.model.cost_volume.subbin_argmax`): how strongly the offset answers its logits."""
    cost = cost.float()
    last = cost.shape[1] - 1
    k = cost.argmax(dim=1, keepdim=True)
    centre, below, above = (cost.gather(1, i) for i in (k, (k - 1).clamp(min=0), (k + 1).clamp(max=last)))
    curvature = (below - 2 * centre + above).clamp(max=-1e-6)
    live = ((0.5 * (below - above) / curvature).abs() < 0.5) & (k > 0) & (k < last)
    return (0.5 / curvature.abs())[live]


@torch.no_grad()
def loss_terms(model: torch.nn.Module, pairs: list) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
    """The mean of every L_stage1 / L_stage2 term over `pairs` (eval mode, float32), and each cost
    volume's `offset_gradient` values over them."""
    model.eval()
    total: dict[str, float] = {}
    grads: dict[str, list[torch.Tensor]] = {"C0": [], "C2": []}
    for sample in pairs:
        left, right, disp, valid = to_tensors([sample], "cpu")
        out = model(left, right, intermediates=True)
        _, first = stage1_loss(out, disp, valid, model.cfg.downsample)
        _, second = stage2_loss(out, disp, valid)
        for key, value in {**first, **second}.items():
            total[key] = total.get(key, 0.0) + float(value) / len(pairs)
        for key, values in grads.items():
            values.append(offset_gradient(out[key]))
    return total, {key: torch.cat(values) for key, values in grads.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+", help="manifest names or .pt checkpoints")
    ap.add_argument("--pairs", type=int, default=6, help="held-out pairs (default 6)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    pairs = heldout_set(args.pairs, 256, 512)
    for name in args.models:
        terms, grads = loss_terms(load_model(name)[0], pairs)
        print(name, " ".join(f"{k} {v:.3f}" for k, v in terms.items()))
        for key, g in grads.items():
            print(f"  {key} offset gradient per logit: median {g.median():.3g}, p99 {g.quantile(0.99):.3g}, "
                  f"max {g.max():.3g} over {g.numel()} pixels")


if __name__ == "__main__":
    main()
