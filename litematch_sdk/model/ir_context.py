"""The IR head's context network (eq. 12): from f_L4, once per image, outside the update loop.

For each GRU level (1/4, 1/8, 1/16) it gives the initial hidden state (tanh) and the context
terms (cz, cr, cq) the GRU gates add, as RAFT-Stereo's context network and its `context_zqr_convs`.
"""
from __future__ import annotations

import torch
import torch.nn as nn

from ..core.config import LiteMatchConfig
from .layers import ResidualBlock, conv3x3, lrelu


class ContextEncoder(nn.Module):
    """A trunk (3x3 conv, stride-2 convs to 1/8 and 1/16, optional residual blocks per level), then
    per level a hidden-state conv and a 3x3 conv to the three context terms.

    The "raft" head uses a plain 128-channel trunk and a 1x1 hidden-state conv (≈0.45M, ≈5 GMACs
    at 384x1248; the 3x3 context convs are RAFT-Stereo's zqr convs, 1.33M / 17.4 G); the legacy
    "gated" head's residual pyramid with 3x3 hidden-state convs is what the v3 checkpoint holds.
    """

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        dims, hidden = cfg.ir_context_dims, cfg.ir_hidden_dims
        k = 1 if cfg.ir_head == "raft" else 3
        self.inp = conv3x3(cfg.feat_dim, dims[0])
        self.downs = nn.ModuleList([nn.Identity()] + [conv3x3(a, b, 2) for a, b in zip(dims[:-1], dims[1:])])
        self.levels = nn.ModuleList(
            nn.Sequential(*(ResidualBlock(d) for _ in range(n))) for d, n in zip(dims, cfg.ir_context_blocks)
        )
        self.to_hidden = nn.ModuleList(nn.Conv2d(d, h, k, 1, k // 2) for d, h in zip(dims, hidden))
        self.to_context = nn.ModuleList(conv3x3(d, 3 * h) for d, h in zip(dims, hidden))

    def forward(self, f_l: torch.Tensor) -> tuple[list[torch.Tensor], list[tuple[torch.Tensor, ...]]]:
        x = lrelu(self.inp(f_l))
        hidden, context = [], []
        for down, level, to_h, to_c in zip(self.downs, self.levels, self.to_hidden, self.to_context):
            x = level(lrelu(down(x)))
            hidden.append(torch.tanh(to_h(x)))
            context.append(tuple(to_c(x).chunk(3, dim=1)))
        return hidden, context
