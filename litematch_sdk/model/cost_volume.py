"""Correlation cost volume, its 2D refinement and the disparity read-out (section 3.2, eq. 9)."""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..config import LiteMatchConfig
from .layers import lrelu


def correlation_volume(f_l: torch.Tensor, f_r: torch.Tensor, bins: int) -> torch.Tensor:
    """C0[b, d, y, x] = <f_L(y, x), f_R(y, x - d)> / sqrt(C) for d in [0, bins); 0 where x < d.

    Pad-and-slice form: no in-place writes, so the exported graph has no ScatterND.
    """
    c, w = f_l.shape[1], f_l.shape[-1]
    f_r_pad = F.pad(f_r, (bins - 1, 0))
    scale = c ** -0.5
    slices = [(f_l * f_r_pad[..., bins - 1 - d: bins - 1 - d + w]).sum(1) for d in range(bins)]
    return torch.stack(slices, dim=1) * scale


def soft_argmax(cost: torch.Tensor) -> torch.Tensor:
    """Expected disparity (in bins) under Softmax_d(cost): (B, D, H, W) -> (B, 1, H, W)."""
    prob = cost.softmax(dim=1)
    bins = torch.arange(cost.shape[1], device=cost.device, dtype=cost.dtype).view(1, -1, 1, 1)
    return (prob * bins).sum(1, keepdim=True)


def peak_probability(cost: torch.Tensor) -> torch.Tensor:
    """Confidence: the largest bin probability of Softmax_d(cost), (B, 1, H, W) in [0, 1]."""
    return cost.softmax(dim=1).amax(dim=1, keepdim=True)


class CostRefinementStep(nn.Module):
    """phi of eq. 9: `layers` 3x3 convolutions with LeakyReLU over [C_{n-1}, f_L4].

    The last convolution has no activation so the residual added to C_{n-1} can be negative.
    """

    def __init__(self, bins: int, guide: int, hidden: int, layers: int):
        super().__init__()
        dims = [bins + guide] + [hidden] * (layers - 1) + [bins]
        self.convs = nn.ModuleList(nn.Conv2d(a, b, 3, 1, 1) for a, b in zip(dims[:-1], dims[1:]))

    def forward(self, cost: torch.Tensor, guide: torch.Tensor) -> torch.Tensor:
        x = torch.cat([cost, guide], dim=1)
        for i, conv in enumerate(self.convs):
            x = conv(x)
            if i < len(self.convs) - 1:
                x = lrelu(x)
        return cost + x


class CostVolumeRefinement(nn.Module):
    """C_n = C_{n-1} + phi_n([C_{n-1}, f_L4]), n = 1..cost_refine_steps (eq. 9). Returns [C_1, C_2, ...]."""

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        self.guide = nn.Conv2d(cfg.feat_dim, cfg.cost_guide_dim, 1)
        self.steps = nn.ModuleList(
            CostRefinementStep(cfg.disp_bins, cfg.cost_guide_dim, cfg.cost_refine_hidden, cfg.cost_refine_layers)
            for _ in range(cfg.cost_refine_steps)
        )

    def forward(self, cost: torch.Tensor, f_l: torch.Tensor) -> list[torch.Tensor]:
        guide = self.guide(f_l)
        out = []
        for step in self.steps:
            cost = step(cost, guide)
            out.append(cost)
        return out
