"""Building blocks shared by the encoders and the refinement module.

`ChannelAttention` and `TransformerBlock` follow Restormer (Zamir et al., 2022), which the
paper cites for its FFN; the cross-view form of eqs. 1-4 lives in `cross_view_encoder`.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, stride, 1)


def lrelu(x: torch.Tensor) -> torch.Tensor:
    return F.leaky_relu(x, 0.1)


#: `LiteMatchConfig.ir_activation` -> function: ours (LeakyReLU 0.1) or RAFT-Stereo's ReLU.
ACTIVATIONS = {"leaky_relu": lrelu, "relu": F.relu}


class LayerNorm2d(nn.Module):
    """LayerNorm over the channel axis of a (B, C, H, W) tensor (the LN of eqs. 1-2)."""

    def __init__(self, dim: int, eps: float = 1e-5):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(dim))
        self.bias = nn.Parameter(torch.zeros(dim))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mu = x.mean(1, keepdim=True)
        var = (x - mu).pow(2).mean(1, keepdim=True)
        x = (x - mu) / torch.sqrt(var + self.eps)
        return x * self.weight[:, None, None] + self.bias[:, None, None]


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with a skip connection (norm-free, LeakyReLU)."""

    def __init__(self, dim: int):
        super().__init__()
        self.conv1 = conv3x3(dim, dim)
        self.conv2 = conv3x3(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return lrelu(x + self.conv2(lrelu(self.conv1(x))))


class QKVProjection(nn.Module):
    """phi_3(psi_1(LN(X))): 1x1 convolution then depth-wise 3x3 (eqs. 1-2), for Q, K and V at once."""

    def __init__(self, dim: int):
        super().__init__()
        self.norm = LayerNorm2d(dim)
        self.pw = nn.Conv2d(dim, dim * 3, 1)
        self.dw = nn.Conv2d(dim * 3, dim * 3, 3, 1, 1, groups=dim * 3)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        q, k, v = self.dw(self.pw(self.norm(x))).chunk(3, dim=1)
        return q, k, v

    def select(self, x: torch.Tensor, parts: str) -> tuple[torch.Tensor, ...]:
        """Only the named parts of (Q, K, V), e.g. "qv": the same layers run on their rows of the
        fused weights alone, so what a view does not use is never computed (the stored weights keep
        their fused shape: checkpoints load unchanged)."""
        c = self.pw.out_channels // 3
        picks = [slice(i * c, (i + 1) * c) for i in ("qkv".index(p) for p in parts)]

        def rows(t: torch.Tensor) -> torch.Tensor:
            return torch.cat([t[s] for s in picks])

        y = F.conv2d(self.norm(x), rows(self.pw.weight), rows(self.pw.bias))
        y = F.conv2d(y, rows(self.dw.weight), rows(self.dw.bias), padding=1, groups=len(parts) * c)
        return y.chunk(len(parts), dim=1)


class ChannelAttention(nn.Module):
    """Softmax(Q K^T / sqrt(alpha)) over channels, per head (eq. 3), with learnable alpha.

    Q and K are L2-normalised along the spatial axis (as in Restormer) so the logits do not
    grow with image size; alpha (one per head, stored as log alpha, initialised to 1) sets
    the sharpness. The attention map is (c x c) per head, so cost is linear in pixels.
    """

    def __init__(self, dim: int, heads: int):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.log_alpha = nn.Parameter(torch.zeros(heads, 1, 1))

    def split(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        return x.reshape(b, self.heads, c // self.heads, h * w)

    def attention_map(self, q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        q = F.normalize(self.split(q), dim=-1)
        k = F.normalize(self.split(k), dim=-1)
        logits = torch.matmul(q, k.transpose(-2, -1)) * torch.exp(-0.5 * self.log_alpha)
        return logits.softmax(dim=-1)

    @staticmethod
    def apply(attn: torch.Tensor, v: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return torch.matmul(attn, v).reshape(like.shape)


class GatedFFN(nn.Module):
    """Restormer's gated-dconv feed-forward network (GDFN)."""

    def __init__(self, dim: int, expansion: float):
        super().__init__()
        hidden = int(dim * expansion)
        self.norm = LayerNorm2d(dim)
        self.pw_in = nn.Conv2d(dim, hidden * 2, 1)
        self.dw = nn.Conv2d(hidden * 2, hidden * 2, 3, 1, 1, groups=hidden * 2)
        self.pw_out = nn.Conv2d(hidden, dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a, b = self.dw(self.pw_in(self.norm(x))).chunk(2, dim=1)
        return x + self.pw_out(F.gelu(a) * b)


class TransformerBlock(nn.Module):
    """Self-attention Restormer block, the "refinement transformer block" of the figure."""

    def __init__(self, dim: int, heads: int, expansion: float):
        super().__init__()
        self.qkv = QKVProjection(dim)
        self.attn = ChannelAttention(dim, heads)
        self.proj = nn.Conv2d(dim, dim, 1)
        self.ffn = GatedFFN(dim, expansion)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        q, k, v = self.qkv(x)
        a = self.attn.attention_map(q, k)
        x = x + self.proj(self.attn.apply(a, self.attn.split(v), x))
        return self.ffn(x)
