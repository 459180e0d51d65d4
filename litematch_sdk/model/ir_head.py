"""Iterative-refinement (IR) head (section 3.3, eq. 12): a RAFT-Stereo-style multi-level ConvGRU.

D_{t+1} = IR(D_t, f_L4, C2), started at D'2. Each step looks C2 up around the current estimate,
encodes the motion, updates GRUs at 1/16, 1/8 and 1/4, and adds a gated residual: a per-pixel
gate from the 1/4 hidden state and the confidence of C2 lets confident pixels keep their estimate
(our reading of "selectively refines uncertain regions"). Context terms are computed once from
f_L4, outside the loop; the convex-upsampling mask only where an output is upsampled.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..config import LiteMatchConfig
from .layers import ResidualBlock, conv3x3, lrelu
from .cost_volume import peak_probability
from .refinement import DisparityHead, MotionEncoder, UpsampleMaskHead


def cost_pyramid(cost: torch.Tensor, levels: int) -> list[torch.Tensor]:
    """C2 and copies average-pooled by 2 along the disparity axis."""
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


class ContextEncoder(nn.Module):
    """From f_L4: the initial hidden state and the GRU context terms at 1/4, 1/8 and 1/16 (run once)."""

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        dims, hidden = cfg.ir_context_dims, cfg.ir_hidden_dims
        self.inp = conv3x3(cfg.feat_dim, dims[0])
        self.downs = nn.ModuleList([nn.Identity()] + [conv3x3(a, b, 2) for a, b in zip(dims[:-1], dims[1:])])
        self.levels = nn.ModuleList(
            nn.Sequential(*(ResidualBlock(d) for _ in range(n))) for d, n in zip(dims, cfg.ir_context_blocks)
        )
        self.to_hidden = nn.ModuleList(conv3x3(d, h) for d, h in zip(dims, hidden))
        self.to_context = nn.ModuleList(conv3x3(d, 3 * h) for d, h in zip(dims, hidden))

    def forward(self, f_l: torch.Tensor) -> tuple[list[torch.Tensor], list[tuple[torch.Tensor, ...]]]:
        x = lrelu(self.inp(f_l))
        hidden, context = [], []
        for down, level, to_h, to_c in zip(self.downs, self.levels, self.to_hidden, self.to_context):
            x = level(lrelu(down(x)))
            hidden.append(torch.tanh(to_h(x)))
            context.append(tuple(to_c(x).chunk(3, dim=1)))
        return hidden, context


def pool2x(x: torch.Tensor) -> torch.Tensor:
    return F.avg_pool2d(x, 3, stride=2, padding=1)


def resize_to(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=False)


class IterativeRefinementHead(nn.Module):
    """The IR head: `iters` gated GRU updates of the 1/4-resolution disparity."""

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        h4, h8, h16 = cfg.ir_hidden_dims
        self.bins = cfg.disp_bins
        self.radius = cfg.ir_corr_radius
        self.levels = cfg.ir_corr_levels
        self.context = ContextEncoder(cfg)
        self.motion = MotionEncoder(cfg.ir_corr_levels * (2 * cfg.ir_corr_radius + 1), cfg.ir_motion_cost_dims,
                                    cfg.ir_motion_disp_dims, cfg.ir_motion_dim)
        self.gru16 = ConvGRU(h16, h8)
        self.gru8 = ConvGRU(h8, h4 + h16)
        self.gru4 = ConvGRU(h4, cfg.ir_motion_dim + h8)
        self.disp_head = DisparityHead(h4, 2 * h4)
        self.gate = nn.Conv2d(h4 + 1, 1, 1)
        self.mask_head = UpsampleMaskHead(h4, 4 * h4, cfg.downsample)

    def lookup(self, pyramid: list[torch.Tensor], disp: torch.Tensor) -> torch.Tensor:
        return torch.cat([lookup_cost(c, disp / 2 ** i, self.radius) for i, c in enumerate(pyramid)], dim=1)

    def forward(self, f_l: torch.Tensor, cost: torch.Tensor, disp: torch.Tensor, iters: int,
                all_masks: bool = True) -> list[tuple[torch.Tensor, torch.Tensor | None]]:
        """Returns [(D_t at 1/4, mask_t)] for t = 1..iters; mask_t is None before the last step
        unless `all_masks` (training upsamples every D_t for L_stage2)."""
        (net4, net8, net16), (ctx4, ctx8, ctx16) = self.context(f_l)
        pyramid = cost_pyramid(cost, self.levels)
        conf = peak_probability(cost)
        out = []
        for t in range(iters):
            if self.training:
                disp = disp.detach()          # as RAFT: each step is supervised, not back-propagated through
            corr = self.lookup(pyramid, disp)
            net16 = self.gru16(net16, ctx16, pool2x(net8))
            net8 = self.gru8(net8, ctx8, torch.cat([pool2x(net4), resize_to(net16, net8)], dim=1))
            motion = self.motion(corr, disp / self.bins)
            net4 = self.gru4(net4, ctx4, torch.cat([motion, resize_to(net8, net4)], dim=1))
            gate = torch.sigmoid(self.gate(torch.cat([net4, conf], dim=1)))
            disp = disp + gate * self.disp_head(net4)
            last = t == iters - 1
            out.append((disp, self.mask_head(net4) if all_masks or last else None))
        return out
