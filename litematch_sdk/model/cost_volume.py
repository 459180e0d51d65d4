"""Correlation cost volume, its 2D refinement and the disparity read-out (section 3.2, eq. 9)."""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..core.config import LiteMatchConfig
from .layers import lrelu


def correlation_volume(f_l: torch.Tensor, f_r: torch.Tensor, bins: int) -> torch.Tensor:
    """C0[b, d, y, x] = <f_L(y, x), f_R(y, x - d)> / sqrt(C) for d in [0, bins); 0 where x < d.

    Pad-and-slice form: no in-place writes, so the exported graph has no ScatterND. Computed in
    float32 also under bf16 autocast: the volume is what the CVC loss sharpens.
    """
    f_l, f_r = f_l.float(), f_r.float()
    c, w = f_l.shape[1], f_l.shape[-1]
    f_r_pad = F.pad(f_r, (bins - 1, 0))
    scale = c ** -0.5
    slices = [(f_l * f_r_pad[..., bins - 1 - d: bins - 1 - d + w]).sum(1) for d in range(bins)]
    return torch.stack(slices, dim=1) * scale


def soft_argmax(cost: torch.Tensor) -> torch.Tensor:
    """Expected disparity (in bins) under Softmax_d(cost): (B, D, H, W) -> (B, 1, H, W), in float32."""
    cost = cost.float()
    prob = cost.softmax(dim=1)
    bins = torch.arange(cost.shape[1], device=cost.device, dtype=cost.dtype).view(1, -1, 1, 1)
    return (prob * bins).sum(1, keepdim=True)


def subbin_argmax(cost: torch.Tensor) -> torch.Tensor:
    """Arg-max bin plus a sub-bin offset, (B, D, H, W) -> (B, 1, H, W) in bins, float32.

    Our reading of the figure's "Argmax()": the offset is the vertex of the parabola through the
    logits at k-1, k, k+1 around the arg-max k (logits and log-probabilities differ by a constant
    per pixel, so this is the log-probability fit, exact for a Gaussian peak), clamped to half a
    bin; 0 at the first and last bins, which have one neighbour. Differentiable in the three
    logits; ArgMax, GatherElements, Where and Clip in ONNX.
    """
    cost = cost.float()
    last = cost.shape[1] - 1
    k = cost.argmax(dim=1, keepdim=True)
    centre = cost.gather(1, k)
    below = cost.gather(1, (k - 1).clamp(min=0))
    above = cost.gather(1, (k + 1).clamp(max=last))
    curvature = (below - 2 * centre + above).clamp(max=-1e-6)      # <= 0 at a maximum
    offset = (0.5 * (below - above) / curvature).clamp(-0.5, 0.5)
    interior = (k > 0) & (k < last)
    return k.to(cost.dtype) + torch.where(interior, offset, torch.zeros_like(offset))


READOUTS = {"subbin": subbin_argmax, "softargmax": soft_argmax}


def read_disparity(cost: torch.Tensor, readout: str) -> torch.Tensor:
    """D from a cost volume by the config's `readout` (`config.READOUTS`), in bins."""
    return READOUTS[readout](cost)


def peak_probability(cost: torch.Tensor) -> torch.Tensor:
    """Confidence: the largest bin probability of Softmax_d(cost), (B, 1, H, W) in [0, 1]."""
    return cost.float().softmax(dim=1).amax(dim=1, keepdim=True)


class CostRefinementStep(nn.Module):
    """phi of eq. 9: `layers` 3x3 convolutions, each followed by LeakyReLU, over [C_{n-1}, f_L4].

    f_L4 is concatenated as it is (no projection). LeakyReLU(0.1) passes negative values
    (scaled by 0.1), so the residual added to C_{n-1} can still lower a bin's logit.
    """

    def __init__(self, bins: int, feat: int, hidden: int, layers: int):
        super().__init__()
        dims = [bins + feat] + [hidden] * (layers - 1) + [bins]
        self.convs = nn.ModuleList(nn.Conv2d(a, b, 3, 1, 1) for a, b in zip(dims[:-1], dims[1:]))

    def forward(self, cost: torch.Tensor, f_l: torch.Tensor) -> torch.Tensor:
        x = torch.cat([cost, f_l], dim=1)
        for conv in self.convs:
            x = lrelu(conv(x))
        return cost + x


class CostVolumeRefinement(nn.Module):
    """C_n = C_{n-1} + phi([C_{n-1}, f_L4]), n = 1..cost_refine_steps (eq. 9). Returns [C_1, C_2, ...].

    Each step n has its own phi: one phi shared by both steps would need twice the width to reach
    Table 4's 0.62M and would cost 36 GMACs at 384x1248 instead of 19 (docs/architecture.md).
    """

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        self.steps = nn.ModuleList(
            CostRefinementStep(cfg.disp_bins, cfg.feat_dim, cfg.cost_refine_hidden, cfg.cost_refine_layers)
            for _ in range(cfg.cost_refine_steps)
        )

    def forward(self, cost: torch.Tensor, f_l: torch.Tensor) -> list[torch.Tensor]:
        out = []
        for step in self.steps:
            cost = step(cost, f_l)
            out.append(cost)
        return out
