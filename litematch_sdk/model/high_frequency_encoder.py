"""High-Frequency Encoder E2 (section 3.1, eqs. 5-6): a CNN on B_h-filtered images."""
from __future__ import annotations

import torch.nn as nn

from ..core.config import LiteMatchConfig
from .cross_view_encoder import ConvStem
from .layers import lrelu


class SeparableStage(nn.Module):
    """x + pw(lrelu(dw3x3(x))), LeakyReLU: cheap enough to run at 1/4 resolution on both views."""

    def __init__(self, dim: int):
        super().__init__()
        self.dw = nn.Conv2d(dim, dim, 3, 1, 1, groups=dim)
        self.pw = nn.Conv2d(dim, dim, 1)

    def forward(self, x):
        return lrelu(x + self.pw(lrelu(self.dw(x))))


class HighFrequencyEncoder(nn.Module):
    """E2: a stride-4 CNN stem on the high-passed image, then one depth-wise-separable
    stage (3x3 depth-wise + 1x1) per E1 stage.

    Stage i produces H_i, the high-frequency features fused into the output of E1's block i.
    """

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        self.stem = ConvStem(3, cfg.e2_stem_dims, cfg.feat_dim)
        self.stages = nn.ModuleList(SeparableStage(cfg.feat_dim) for _ in range(cfg.e1_blocks))
