"""Full-resolution refinement: ours, beyond the paper (docs/architecture.md, "Full-resolution stage").

The paper's network matches at 1/4 resolution and reaches full resolution by convex upsampling
(eq. 11), so its disparity is precise only to the coarse grid, and object outlines follow the
coarse volume (foreground fattening). This stage looks at the pixels: shallow features of both
views at full resolution, a local cost slice of 2R+1 cosine correlations at D + k (k = -R..R)
around the upsampled disparity D, and the left features, D and the model's confidence guide a
small dilated CNN. Out come logits over the 2R+1 offsets, plus the cost slice itself times a
learned gain, whose soft-argmax is a residual in [-R, R] (dense gradient, exactly 0 at
initialisation: the stage starts as the identity), and a confidence logit trained to say whether
the refined pixel is within 3 px of the truth. The gain is the direct path to the matching
evidence: with it at 0 the head alone must discover the cost through four zero-started layers,
which 200 steps did not do (the residual stayed at 0.002 px); through the gain, the first steps
already move each pixel toward its best local match, and the head learns where to override it.

Every op is a convolution, an element-wise op or a gather along W (GatherElements), so both
exported graphs stay plain ONNX.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..core.config import NORM_MEAN, NORM_STD, LiteMatchConfig

#: The confidence target: a refined pixel is "right" when it is within this many pixels of the truth.
CONFIDENT_WITHIN_PX = 3.0
#: D is given to the head divided by this (its input stays near unit scale over 0..192 px).
DISP_SCALE = 64.0
#: The cost slice's gain is learned in these units: Adam moves a parameter by ~LR a step, and a
#: cosine cost in [-1, 1] needs a gain near 10-30 to make a sharp soft-argmax.
GAIN_UNIT = 32.0


def shifted_columns(feat: torch.Tensor, column: torch.Tensor) -> torch.Tensor:
    """feat (B,C,H,W) read at integer columns `column` (B,1,H,W), clamped to the image; out of range -> 0."""
    w = feat.shape[-1]
    inside = (column >= 0) & (column <= w - 1)
    index = column.clamp(0, w - 1).long().expand(-1, feat.shape[1], -1, -1)
    return torch.gather(feat, 3, index) * inside.to(feat.dtype)


def local_cost(f_l: torch.Tensor, f_r: torch.Tensor, disp: torch.Tensor, radius: int) -> torch.Tensor:
    """(B, 2R+1, H, W): <f_l(x), f_r(x - D - k)> for k = -R..R, linear in the sub-pixel part of D.

    Correlation is linear in f_r, so the cost at D + k is the lerp of the costs at the two integer
    disparities around it: 2R+2 gathers instead of 2(2R+1).
    """
    base = torch.floor(disp)
    frac = disp - base
    x = torch.arange(f_l.shape[-1], device=disp.device, dtype=disp.dtype).view(1, 1, 1, -1)
    at = [(f_l * shifted_columns(f_r, x - base - k)).sum(1, keepdim=True)
          for k in range(-radius, radius + 2)]
    return torch.cat([(1 - frac) * a + frac * b for a, b in zip(at[:-1], at[1:])], dim=1)


class FullResolutionRefinement(nn.Module):
    """D, confidence -> D + soft-argmax residual over a full-resolution local cost slice, new confidence."""

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        feat, hidden = cfg.fullres_dims
        self.radius = cfg.fullres_radius
        n = 2 * self.radius + 1
        self.features = nn.Sequential(nn.Conv2d(3, feat, 3, 1, 1), nn.ReLU(), nn.Conv2d(feat, feat, 3, 1, 1))
        layers: list[nn.Module] = [nn.Conv2d(n + feat + 2, hidden, 3, 1, 1), nn.ReLU()]
        for dilation in (2, 4):
            layers += [nn.Conv2d(hidden, hidden, 3, 1, dilation, dilation=dilation), nn.ReLU()]
        self.head = nn.Sequential(*layers)
        self.out = nn.Conv2d(hidden, n + 1, 3, 1, 1)
        nn.init.zeros_(self.out.weight)                 # uniform offsets -> residual 0: the identity at init
        nn.init.zeros_(self.out.bias)
        self.gain = nn.Parameter(torch.zeros(()))      # x GAIN_UNIT: the cost slice's weight in the logits
        offsets = torch.arange(-self.radius, self.radius + 1, dtype=torch.float32).view(1, -1, 1, 1)
        self.register_buffer("offsets", offsets, persistent=False)

    def forward(self, left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, conf: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """left/right (B,3,H,W) in 0..255, disp (B,1,H,W) px, conf (B,1,H,W) in [0,1] ->
        (refined disparity (B,1,H,W) px, confidence logit (B,1,H,W))."""
        b = left.shape[0]
        feats = F.normalize(self.features((torch.cat([left, right], dim=0) - NORM_MEAN) / NORM_STD), dim=1)
        f_l, f_r = feats[:b], feats[b:]
        cost = local_cost(f_l, f_r, disp.detach(), self.radius)
        x = self.head(torch.cat([cost, f_l, disp.detach() / DISP_SCALE, conf], dim=1))
        out = self.out(x)
        n = 2 * self.radius + 1
        logits = out[:, :n] + (self.gain * GAIN_UNIT) * cost.to(out.dtype)
        residual = (logits.softmax(dim=1) * self.offsets.to(out.dtype)).sum(1, keepdim=True)
        return disp + residual, out[:, n:]
