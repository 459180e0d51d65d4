"""Cross-View Correspondence Encoder E1 (section 3.1, eqs. 1-4)."""
from __future__ import annotations

import torch
import torch.nn as nn

from ..core.config import LiteMatchConfig
from .layers import ResidualBlock, TransformerBlock, conv3x3, lrelu


class ConvStem(nn.Module):
    """Two stride-2 stages (3x3 conv + residual block) taking an image to 1/4 resolution."""

    def __init__(self, cin: int, dims: tuple[int, int], cout: int):
        super().__init__()
        self.down1 = conv3x3(cin, dims[0], 2)
        self.res1 = ResidualBlock(dims[0])
        self.down2 = conv3x3(dims[0], dims[1], 2)
        self.res2 = ResidualBlock(dims[1])
        self.out = nn.Conv2d(dims[1], cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.res1(lrelu(self.down1(x)))
        x = self.res2(lrelu(self.down2(x)))
        return self.out(x)


class CrossViewAttentionBlock(TransformerBlock):
    """One bidirectional cross-attention transformer block (eqs. 1-4).

    Q = phi3(psi1(LN(X_L))), K = phi3(psi1(LN(X_R))), V_{L/R} likewise (shared weights for both
    views); A = Softmax(Q K^T / sqrt(alpha)); X_L_out = psi1(A V_L) + X_L and
    X_R_out = psi1(A^T V_R) + X_R; then a Restormer FFN with its own residual on each view.
    Same layers as the self-attention `TransformerBlock`; only the pairing of Q, K, V differs, and
    each view computes only the two of them it uses.
    """

    def forward(self, x_l: torch.Tensor, x_r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q_l, v_l = self.qkv.select(x_l, "qv")           # K of the left and Q of the right are unused
        k_r, v_r = self.qkv.select(x_r, "kv")
        a = self.attn.attention_map(q_l, k_r)                       # eq. 3, left-to-right
        out_l = x_l + self.proj(self.attn.apply(a, self.attn.split(v_l), x_l))              # eq. 4
        out_r = x_r + self.proj(self.attn.apply(a.transpose(-2, -1), self.attn.split(v_r), x_r))
        return self.ffn(out_l), self.ffn(out_r)


class CrossViewEncoder(nn.Module):
    """E1: a convolutional stem to 1/4 resolution, then `e1_blocks` cross-view blocks.

    The stages are exposed one by one because the high-frequency stream is fused after each
    stage (the dashed arrows of the architecture figure; eqs. 7-8).
    """

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        self.stem = ConvStem(3, cfg.stem_dims, cfg.feat_dim)
        self.blocks = nn.ModuleList(
            CrossViewAttentionBlock(cfg.feat_dim, cfg.e1_heads, cfg.ffn_expansion) for _ in range(cfg.e1_blocks)
        )
