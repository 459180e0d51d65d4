"""E_corr as the architecture figure draws it (eq. 10), opt-in (`e_corr`).

"E_corr, inspired by RAFT's motion encoder, fuses the refined cost volume C2 with D2 and f_L4 to
capture global correspondence cues within a transformer framework": the figure's convolution
block is RAFT's motion encoder over C2, D2 and a projection of f_L4; its three "Refinement
Transformer Blocks" of decreasing height are one Restormer block at each of 1/4, 1/8, 1/16
(widths 16/32/48, one head per 16 channels); a 1x1 convolution per level brings each to the
decoder's width C, so Psi fuses [E_geo,i, E_corr,i] 2C -> C as labelled. 0.10M parameters with
`config.E_CORR_TRANSFORMER` (Table 4: 0.11M). The convolutional `CorrespondenceEncoder` stays the
default: the shipped checkpoints and the base model's training use it.
"""
from __future__ import annotations

import torch
import torch.nn as nn

from ..core.config import LiteMatchConfig
from .layers import lrelu
from .refinement import CORR_ENCODERS, MotionEncoder, PyramidEncoder


class TransformerCorrespondenceEncoder(nn.Module):
    """E_corr,i for i in {4, 8, 16}: motion block, transformer pyramid, 1x1 to refine_dims."""

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        dims = cfg.corr_level_dims
        self.feat = nn.Conv2d(cfg.feat_dim, cfg.corr_feat_dim, 1)
        self.motion = MotionEncoder(cfg.disp_bins, cfg.corr_cost_dims, cfg.corr_disp_dims, dims[0],
                                    context=cfg.corr_feat_dim)
        self.pyramid = PyramidEncoder(dims[0], dims, tuple(d // 16 for d in dims), (1,) * len(dims),
                                      cfg.ffn_expansion)
        self.out = nn.ModuleList(nn.Conv2d(d, c, 1) for d, c in zip(dims, cfg.refine_dims))

    def forward(self, cost: torch.Tensor, disp_n: torch.Tensor, f_l: torch.Tensor) -> list[torch.Tensor]:
        x = self.motion(cost, disp_n, lrelu(self.feat(f_l)))
        return [out(level) for out, level in zip(self.out, self.pyramid(x))]


CORR_ENCODERS["transformer"] = TransformerCorrespondenceEncoder     # NonIterativeRefinement builds it by name
