"""The ConvGRU of RAFT-Stereo and the resampling between its levels (the IR head, eq. 12)."""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .layers import conv3x3


class ConvGRU(nn.Module):
    """ConvGRU whose gates take precomputed context terms (cz, cr, cq), as in RAFT-Stereo."""

    def __init__(self, hidden: int, inp: int):
        super().__init__()
        self.convz = conv3x3(hidden + inp, hidden)
        self.convr = conv3x3(hidden + inp, hidden)
        self.convq = conv3x3(hidden + inp, hidden)

    def forward(self, h: torch.Tensor, ctx: tuple[torch.Tensor, ...], x: torch.Tensor) -> torch.Tensor:
        cz, cr, cq = ctx
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.convz(hx) + cz)
        r = torch.sigmoid(self.convr(hx) + cr)
        q = torch.tanh(self.convq(torch.cat([r * h, x], dim=1)) + cq)
        return (1 - z) * h + z * q


def pool2x(x: torch.Tensor) -> torch.Tensor:
    """A finer level's state at the next coarser level (RAFT-Stereo's 3x3 stride-2 average pool)."""
    return F.avg_pool2d(x, 3, stride=2, padding=1)


def resize_to(x: torch.Tensor, like: torch.Tensor, align_corners: bool = False) -> torch.Tensor:
    """A coarser level's state at `like`'s resolution (bilinear; RAFT-Stereo aligns the corners)."""
    return F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=align_corners)
