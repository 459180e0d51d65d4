"""Iterative-refinement (IR) head (section 3.3, eq. 12): RAFT-Stereo's multi-level update block.

D_{t+1} = IR(D_t, f_L4, C2), started at D'2. The context network runs once per image, outside
the loop. Each step looks C2's disparity pyramid up around D_t, encodes the motion, updates the
ConvGRUs at 1/16, 1/8 and 1/4 (RAFT-Stereo's order), predicts dD and adds it through a per-pixel
gate. The convex mask is computed only where a D_t is upsampled: every step in training, the
last at inference.

Two configurations (`cfg.ir_head`): "raft" (default) is RAFT-Stereo-sized, hidden 128 at all
three levels, 4 look-up levels of radius 4: 6.2M parameters and ≈100 GMACs for context plus one
update at 384x1248, the IR share that Tables 3 and S1 price. Its dD and mask-residual convs
start at zero, so a fresh head over trained base weights returns base's disparity exactly; its
mask is a residual on the base model's mask logits M. "gated" is the v3 checkpoint's light head
(hidden 16/32/64, own mask, `ConfidenceGate`), kept so the released litematch-ir-synth-v3 (superseded
by v4, no longer shipped) and models fine-tuned from it still load.

The convention fields of the config (`IR_CONVENTIONS`: gate, mask, motion input, flow channels,
activation, align_corners) default to ours; their other values are RAFT-Stereo's, so an update
block trained in RAFT-Stereo's code runs as it was trained (`litematch weights import`).
"""
from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn as nn

from ..core.config import LiteMatchConfig
from .conv_gru import ConvGRU, pool2x, resize_to
from .cost_lookup import cost_pyramid, lookup_pyramid
from .ir_context import ContextEncoder
from .ir_gates import ConfidenceGate, SelectiveGate
from .layers import ACTIVATIONS
from .refinement import DisparityHead, MotionEncoder, UpsampleMaskHead


class IRStep(NamedTuple):
    """One iteration's output: D_t at 1/4 resolution, its mask logits (None where not upsampled)
    and the gate g_t (B, 1, H/4, W/4)."""

    disp: torch.Tensor
    mask: torch.Tensor | None
    gate: torch.Tensor


class IterativeRefinementHead(nn.Module):
    """The IR head: `iters` gated multi-level GRU updates of the 1/4-resolution disparity."""

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        h4, h8, h16 = cfg.ir_hidden_dims
        act = ACTIVATIONS[cfg.ir_activation]
        self.bins = cfg.disp_bins
        self.radius = cfg.ir_corr_radius
        self.levels = cfg.ir_corr_levels
        self.residual_mask = cfg.ir_head == "raft" and cfg.ir_mask == "residual"    # the gated head's is its own
        self.motion_div = cfg.disp_bins if cfg.ir_motion_input == "normalized" else None
        self.align_corners = cfg.ir_align_corners
        self.context = ContextEncoder(cfg)
        self.motion = MotionEncoder(cfg.ir_corr_levels * (2 * cfg.ir_corr_radius + 1), cfg.ir_motion_cost_dims,
                                    cfg.ir_motion_disp_dims, cfg.ir_motion_dim, flow_channels=cfg.ir_flow_channels,
                                    act=act)
        self.gru16 = ConvGRU(h16, h8)
        self.gru8 = ConvGRU(h8, h4 + h16)
        self.gru4 = ConvGRU(h4, cfg.ir_motion_dim + h8)
        self.disp_head = DisparityHead(h4, 2 * h4, act)
        self.gate: nn.Module | None = None
        if cfg.ir_gate == "selective":
            self.gate = SelectiveGate() if cfg.ir_head == "raft" else ConfidenceGate(h4)
        self.mask_head = UpsampleMaskHead(h4, 2 * h4 if cfg.ir_head == "raft" else 4 * h4, cfg.downsample, act)
        if cfg.ir_head == "raft":           # warm start: D_t = D'2 and M_t = M until the head learns
            for conv in (self.disp_head.conv2, self.mask_head.conv2):
                nn.init.zeros_(conv.weight)
                nn.init.zeros_(conv.bias)

    @property
    def uses_base_mask(self) -> bool:
        """Whether the head's masks are residuals on the base model's mask logits (`cfg.ir_mask`)."""
        return self.residual_mask

    def forward(self, f_l: torch.Tensor, cost: torch.Tensor, disp: torch.Tensor, iters: int,
                all_masks: bool = True, base_mask: torch.Tensor | None = None) -> list[IRStep]:
        """[IRStep] for t = 1..iters; a step's mask is None before the last unless `all_masks`
        (training upsamples every D_t for L_stage2). `base_mask`: M, needed when `uses_base_mask`."""
        if self.residual_mask and base_mask is None:
            raise ValueError("this IR head's masks are residuals on the base mask (ir_mask residual): pass base_mask")
        (net4, net8, net16), (ctx4, ctx8, ctx16) = self.context(f_l)
        pyramid = cost_pyramid(cost, self.levels)
        maps = None if self.gate is None else self.gate.image_maps(cost)
        out = []
        for t in range(iters):
            if self.training:
                disp = disp.detach()          # as RAFT: each step is supervised, not back-propagated through
            corr = lookup_pyramid(pyramid, disp, self.radius)
            ac = self.align_corners
            net16 = self.gru16(net16, ctx16, pool2x(net8))
            net8 = self.gru8(net8, ctx8, torch.cat([pool2x(net4), resize_to(net16, net8, ac)], dim=1))
            motion = self.motion(corr, disp if self.motion_div is None else disp / self.motion_div)
            net4 = self.gru4(net4, ctx4, torch.cat([motion, resize_to(net8, net4, ac)], dim=1))
            delta = self.disp_head(net4)
            if self.gate is None:
                gate = torch.ones_like(delta)
                disp = disp + delta
            else:
                gate = self.gate(net4, maps, delta)
                disp = disp + gate * delta
            mask = None
            if all_masks or t == iters - 1:
                mask = self.mask_head(net4)
                mask = mask + base_mask if self.residual_mask else mask
            out.append(IRStep(disp, mask, gate))
        return out
