"""Non-iterative disparity refinement module (section 3.3, eqs. 10-11): the base model's head."""
from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..core.config import LiteMatchConfig
from .layers import TransformerBlock, conv3x3, lrelu

Activation = Callable[[torch.Tensor], torch.Tensor]


class PyramidEncoder(nn.Module):
    """Transformer blocks at 1/4, 1/8 and 1/16 with stride-2 convolutions in between."""

    def __init__(self, cin: int, dims: tuple[int, ...], heads: tuple[int, ...], blocks: tuple[int, ...],
                 expansion: float):
        super().__init__()
        self.inp = conv3x3(cin, dims[0])
        self.downs = nn.ModuleList(conv3x3(a, b, 2) for a, b in zip(dims[:-1], dims[1:]))
        self.levels = nn.ModuleList(
            nn.Sequential(*(TransformerBlock(d, h, expansion) for _ in range(n)))
            for d, h, n in zip(dims, heads, blocks)
        )

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.levels[0](lrelu(self.inp(x)))
        feats = [x]
        for down, level in zip(self.downs, self.levels[1:]):
            x = level(lrelu(down(x)))
            feats.append(x)
        return feats


class DisparityContextEncoder(PyramidEncoder):
    """E_geo: left features f_L4 concatenated with the coarse disparity D2."""

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__(cfg.feat_dim + 1, cfg.refine_dims, cfg.refine_heads, cfg.refine_blocks, cfg.ffn_expansion)

    def forward(self, f_l: torch.Tensor, disp_n: torch.Tensor) -> list[torch.Tensor]:
        return super().forward(torch.cat([f_l, disp_n], dim=1))


class MotionEncoder(nn.Module):
    """RAFT's motion encoder: costs (1x1, 3x3) and disparity (7x7, 3x3), with optional context
    channels, fused by a 3x3 convolution; the disparity itself is appended as the last channel(s).

    E_corr of eq. 10 runs it on C2 with a projection of f_L4 as context; the IR head of eq. 12
    runs it on the costs looked up around the current estimate. `flow_channels` 2 reads and
    appends RAFT-Stereo's 2-channel flow, the disparity with a zero vertical part.
    """

    def __init__(self, cost_planes: int, cost_dims: tuple[int, int], disp_dims: tuple[int, int], out: int,
                 context: int = 0, flow_channels: int = 1, act: Activation = lrelu):
        super().__init__()
        self.act = act
        self.flow_channels = flow_channels
        self.cost1 = nn.Conv2d(cost_planes, cost_dims[0], 1)
        self.cost2 = conv3x3(cost_dims[0], cost_dims[1])
        self.disp1 = nn.Conv2d(flow_channels, disp_dims[0], 7, 1, 3)
        self.disp2 = conv3x3(disp_dims[0], disp_dims[1])
        self.fuse = conv3x3(cost_dims[1] + disp_dims[1] + context, out - flow_channels)

    def forward(self, cost: torch.Tensor, disp_n: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        act = self.act
        flow = disp_n if self.flow_channels == 1 else torch.cat([disp_n, torch.zeros_like(disp_n)], dim=1)
        parts = [act(self.cost2(act(self.cost1(cost)))), act(self.disp2(act(self.disp1(flow))))]
        if context is not None:
            parts.append(context)
        return torch.cat([act(self.fuse(torch.cat(parts, dim=1))), flow], dim=1)


class CorrespondenceEncoder(nn.Module):
    """E_corr: the motion encoder over C2, D2 and f_L4 at 1/4, average-pooled to 1/8 and 1/16.

    Light on purpose: Table 4 prices E_corr at 0.11M (3.36M - 3.25M without it).
    """

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        self.feat = nn.Conv2d(cfg.feat_dim, cfg.corr_feat_dim, 1)
        self.motion = MotionEncoder(cfg.disp_bins, cfg.corr_cost_dims, cfg.corr_disp_dims, cfg.corr_dim,
                                    context=cfg.corr_feat_dim)
        self.levels = len(cfg.refine_dims)

    def forward(self, cost: torch.Tensor, disp_n: torch.Tensor, f_l: torch.Tensor) -> list[torch.Tensor]:
        x = self.motion(cost, disp_n, lrelu(self.feat(f_l)))
        feats = [x]
        for _ in range(self.levels - 1):
            x = F.avg_pool2d(x, 2)
            feats.append(x)
        return feats


class DisparityHead(nn.Module):
    """Two convolutions from features to a 1-channel disparity residual."""

    def __init__(self, dim: int, hidden: int, act: Activation = lrelu):
        super().__init__()
        self.act = act
        self.conv1 = conv3x3(dim, hidden)
        self.conv2 = conv3x3(hidden, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.act(self.conv1(x)))


class UpsampleMaskHead(nn.Module):
    """Predicts the (9 * factor^2)-channel convex-upsampling mask M, scaled by 0.25 as in RAFT."""

    def __init__(self, dim: int, hidden: int, factor: int, act: Activation = lrelu):
        super().__init__()
        self.act = act
        self.conv1 = conv3x3(dim, hidden)
        self.conv2 = nn.Conv2d(hidden, 9 * factor * factor, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return 0.25 * self.conv2(self.act(self.conv1(x)))


class HierarchicalDecoder(nn.Module):
    """T_de: from 1/16 up to 1/4; each step upsamples, fuses the skip (1x1, 2C -> C) and attends."""

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        dims = cfg.refine_dims
        self.top = nn.Sequential(*(TransformerBlock(dims[2], cfg.refine_heads[2], cfg.ffn_expansion)
                                   for _ in range(cfg.decoder_blocks[0])))
        self.reduce = nn.ModuleList(nn.Conv2d(dims[i + 1], dims[i], 1) for i in (1, 0))
        self.skip_fuse = nn.ModuleList(nn.Conv2d(dims[i] * 2, dims[i], 1) for i in (1, 0))
        self.levels = nn.ModuleList(
            nn.Sequential(*(TransformerBlock(dims[i], cfg.refine_heads[i], cfg.ffn_expansion) for _ in range(n)))
            for i, n in zip((1, 0), cfg.decoder_blocks[1:])
        )

    def forward(self, fused: list[torch.Tensor]) -> torch.Tensor:
        x = self.top(fused[2])
        for reduce, fuse, level, skip in zip(self.reduce, self.skip_fuse, self.levels, (fused[1], fused[0])):
            x = F.interpolate(reduce(x), size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = level(fuse(torch.cat([x, skip], dim=1)))
        return x


#: E_corr by `LiteMatchConfig.e_corr`; corr_transformer adds "transformer" when it loads (litematch_sdk.model
#: loads it), so it builds on this module without this module importing it back.
CORR_ENCODERS: dict[str, type[nn.Module]] = {"conv": CorrespondenceEncoder}


class NonIterativeRefinement(nn.Module):
    """M, D'2 = T_de(Psi({[E_geo,i, E_corr,i]})), i in {4, 8, 16} (eq. 10).

    D'2 = D2 + a predicted residual, in 1/4-resolution pixels; M feeds U of eq. 11.
    """

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        self.bins = cfg.disp_bins
        self.geo = DisparityContextEncoder(cfg)
        self.corr: nn.Module = CORR_ENCODERS[cfg.e_corr](cfg)
        if cfg.e_corr == "transformer":
            corr_dims = cfg.refine_dims                                      # Psi: 2C -> C
        else:
            corr_dims = (cfg.corr_dim,) * len(cfg.refine_dims)
        self.psi = nn.ModuleList(nn.Conv2d(d + c, d, 1) for d, c in zip(cfg.refine_dims, corr_dims))
        self.decoder = HierarchicalDecoder(cfg)
        d0 = cfg.refine_dims[0]
        self.disp_head = DisparityHead(d0, d0)
        self.mask_head = UpsampleMaskHead(d0, 2 * d0, cfg.downsample)

    def forward(self, f_l: torch.Tensor, cost: torch.Tensor, disp: torch.Tensor, with_mask: bool = True
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(D'2, M), M None unless `with_mask` (an IR model at inference that does not use it)."""
        disp_n = disp / self.bins
        geo = self.geo(f_l, disp_n)
        corr = self.corr(cost, disp_n, f_l)
        fused = [psi(torch.cat([g, c], dim=1)) for psi, g, c in zip(self.psi, geo, corr)]
        x = self.decoder(fused)
        return disp + self.disp_head(x), self.mask_head(x) if with_mask else None
