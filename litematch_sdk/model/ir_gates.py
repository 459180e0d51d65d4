"""The IR head's per-pixel gate g of D_{t+1} = D_t + g * dD (eq. 12, "selectively refines
uncertain regions").

`SelectiveGate` (the "raft" head) is a monotone function of uncertainty: it opens where C2 is
uncertain or the update asks for a large step, and closes where C2 is sure, whatever it learns.
`ConfidenceGate` is the v3 head's free 1x1 convolution, kept only while a shipped checkpoint uses it.
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from .cost_volume import peak_probability


def uncertainty_maps(cost: torch.Tensor) -> torch.Tensor:
    """(B, 2, H, W): 1 - peak probability and entropy / log D of Softmax_d(C2), both in [0, 1]."""
    logp = cost.float().log_softmax(dim=1)
    p = logp.exp()
    entropy = -(p * logp).sum(1, keepdim=True) / math.log(cost.shape[1])
    return torch.cat([1 - p.amax(dim=1, keepdim=True), entropy], dim=1)


class SelectiveGate(nn.Module):
    """g = sigmoid(sum_k softplus(w_k) u_k + b) over u = (1 - p_max, entropy, |dD|).

    Our reading of "selectively refines uncertain regions", parametrised so that it holds: every
    weight is positive, so g never falls as an uncertainty rises (learning sets how steeply and
    the bias where it opens). Initialised at w = 2, b = -2: g = 0.12 on a sure pixel with no step,
    0.8 where Softmax(C2) is flat. |dD| is in 1/4-resolution pixels.
    """

    def __init__(self, init_weight: float = 2.0, init_bias: float = -2.0):
        super().__init__()
        raw = math.log(math.expm1(init_weight))          # softplus(raw) = init_weight
        self.raw_weight = nn.Parameter(torch.full((3,), raw))
        self.bias = nn.Parameter(torch.full((1,), init_bias))

    def image_maps(self, cost: torch.Tensor) -> torch.Tensor:
        return uncertainty_maps(cost)

    def forward(self, hidden: torch.Tensor, maps: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        u = torch.cat([maps, delta.abs()], dim=1)
        w = F.softplus(self.raw_weight).view(1, -1, 1, 1)
        return torch.sigmoid((w * u).sum(1, keepdim=True) + self.bias)


class ConfidenceGate(nn.Conv2d):
    """Legacy (v3 "gated" head): g = sigmoid(1x1 conv of [h_4, p_max(C2)]), a free convolution
    that learned a near-uniform step (mean 0.16), which is why the RAFT-sized head replaced it. Kept so the
    checkpoint released as litematch-ir-synth-v3 (before v4) and models fine-tuned from it still load."""

    def __init__(self, hidden: int):
        super().__init__(hidden + 1, 1, 1)         # a bare conv: the checkpoint's keys are ir.gate.{weight,bias}

    def image_maps(self, cost: torch.Tensor) -> torch.Tensor:
        return peak_probability(cost)

    def forward(self, hidden: torch.Tensor, maps: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(super().forward(torch.cat([hidden, maps], dim=1)))
