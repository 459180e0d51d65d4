"""The IR head's look-up into C2 (eq. 12): a pyramid along disparity and a linear sampler.

RAFT-Stereo's CorrBlock1D in our layout: C2 is already a (B, D, H, W) volume over disparity bins,
so its pyramid pools the bin axis by 2 and a look-up samples each level at D_t / 2^i + k.
"""
from __future__ import annotations

import torch


def cost_pyramid(cost: torch.Tensor, levels: int) -> list[torch.Tensor]:
    """C2 and copies average-pooled by 2 along the disparity axis (`levels` volumes in all)."""
    pyramid = [cost]
    for _ in range(levels - 1):
        b, d, h, w = cost.shape
        cost = cost[:, : d - d % 2].reshape(b, d // 2, 2, h, w).mean(2)
        pyramid.append(cost)
    return pyramid


def lookup_cost(cost: torch.Tensor, disp: torch.Tensor, radius: int) -> torch.Tensor:
    """Linear interpolation of `cost` (B,D,H,W) at disp + k, k = -radius..radius; 0 outside [0, D-1]."""
    d = cost.shape[1]
    offsets = torch.arange(-radius, radius + 1, device=disp.device, dtype=disp.dtype).view(1, -1, 1, 1)
    pos = disp + offsets
    lo = torch.floor(pos)
    frac = pos - lo
    out = 0
    for idx, weight in ((lo, 1 - frac), (lo + 1, frac)):
        inside = (idx >= 0) & (idx <= d - 1)
        gathered = torch.gather(cost, 1, idx.clamp(0, d - 1).long())
        out = out + torch.where(inside, gathered * weight, torch.zeros_like(gathered))
    return out


def lookup_pyramid(pyramid: list[torch.Tensor], disp: torch.Tensor, radius: int) -> torch.Tensor:
    """All levels' look-ups concatenated: levels * (2 * radius + 1) planes."""
    return torch.cat([lookup_cost(c, disp / 2 ** i, radius) for i, c in enumerate(pyramid)], dim=1)
