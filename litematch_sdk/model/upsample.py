"""Convex upsampling U(D, M) of eq. 11 (RAFT-style), x4 from the cost-volume resolution."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def convex_upsample(disp: torch.Tensor, mask: torch.Tensor, factor: int) -> torch.Tensor:
    """Upsample (B,1,h,w) disparity in 1/`factor` pixels to (B,1,factor*h,factor*w) full-res pixels.

    Each fine pixel is a convex combination (softmax over 9 weights of `mask`, shaped
    (B, 9*factor^2, h, w)) of the 3x3 coarse neighbours, scaled by `factor` so values are in
    full-resolution pixels. Borders are replicate-padded (RAFT pads with zeros, which biases
    edge pixels towards 0), so a constant field upsamples to exactly factor x that constant.
    """
    b, _, h, w = disp.shape
    m = mask.view(b, 1, 9, factor, factor, h, w).softmax(dim=2)
    padded = F.pad(disp * factor, (1, 1, 1, 1), mode="replicate")   # borders see their own value
    nb = F.unfold(padded, kernel_size=3).view(b, 1, 9, 1, 1, h, w)
    up = (m * nb).sum(dim=2)                                  # (B, 1, f, f, h, w)
    up = up.permute(0, 1, 4, 2, 5, 3)                         # (B, 1, h, f, w, f)
    return up.reshape(b, 1, h * factor, w * factor)
