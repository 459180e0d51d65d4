"""LiteMatch: the whole network of section 3, base (single pass) or with the IR head."""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..core.config import MIN_SIDE, NORM_MEAN, NORM_STD, PAD_MULTIPLE, LiteMatchConfig
from .cost_volume import CostVolumeRefinement, correlation_volume, peak_probability, read_disparity
from .cross_view_encoder import CrossViewEncoder
from .fullres_refinement import FullResolutionRefinement
from .fusion import GatedFusion
from .high_frequency_encoder import HighFrequencyEncoder
from .highpass import highpass
from .ir_head import IterativeRefinementHead
from .refinement import NonIterativeRefinement
from .upsample import convex_upsample

#: Parameter-name prefixes trained in stage 1 (frozen in stage 2), supplement S3.
STAGE1_MODULES = ("e1", "e2", "fusions", "cost_refine")


def check_pair(left: torch.Tensor, right: torch.Tensor) -> None:
    """Raise a clear ValueError unless left/right are matching (B,3,H,W) float tensors, H, W % 32 == 0."""
    if left.dim() != 4 or left.shape[1] != 3:
        raise ValueError(f"expected left/right of shape (B, 3, H, W), got {tuple(left.shape)}")
    if left.shape != right.shape:
        raise ValueError(f"left {tuple(left.shape)} and right {tuple(right.shape)} must have the same shape")
    if not left.is_floating_point() or not right.is_floating_point():
        raise ValueError(f"expected float tensors in 0..255, got {left.dtype}/{right.dtype}")
    h, w = left.shape[-2:]
    if h % PAD_MULTIPLE or w % PAD_MULTIPLE or min(h, w) < MIN_SIDE:
        raise ValueError(
            f"H and W must be multiples of {PAD_MULTIPLE} and at least {MIN_SIDE}, got {h}x{w}; "
            "pad the images (StereoMatcher does this for you)")


class LiteMatch(nn.Module):
    """The network. ``forward(left, right)`` takes float32 RGB (B,3,H,W) in 0..255.

    In eval mode it returns the full-resolution disparity (B,1,H,W) in positive pixels. In
    training mode, or with ``intermediates=True``, it returns a dict with the quantities the
    losses of section 3.4 need: ``C0``, ``C2`` (1/4-resolution cost volumes, bin logits),
    ``D0``, ``D2`` (read out by ``cfg.readout``, in 1/4 pixels), and, unless ``stage == 1``, ``D2_refined``
    (D'2), ``D_base`` (full resolution) and for IR ``D_iters`` = [D_1..D_n] (full resolution).
    """

    def __init__(self, cfg: LiteMatchConfig):
        super().__init__()
        self.cfg = cfg
        self.e1 = CrossViewEncoder(cfg)
        self.e2 = HighFrequencyEncoder(cfg)
        self.fusions = nn.ModuleList(GatedFusion(cfg.feat_dim) for _ in range(cfg.e1_blocks))
        self.cost_refine = CostVolumeRefinement(cfg)
        self.refine = NonIterativeRefinement(cfg)
        self.ir = IterativeRefinementHead(cfg) if cfg.variant == "ir" else None
        self.fullres = FullResolutionRefinement(cfg) if cfg.fullres != "none" else None

    # -- section 3.1 -------------------------------------------------------------------------
    def features(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """f_L4, f_R4: dual encoder with gated fusion after each E1 block. Both views share weights."""
        b = left.shape[0]
        pair = (torch.cat([left, right], dim=0) - NORM_MEAN) / NORM_STD
        x = self.e1.stem(pair)
        h = self.e2.stem(highpass(pair))
        for block, stage, fusion in zip(self.e1.blocks, self.e2.stages, self.fusions):
            x_l, x_r = block(x[:b], x[b:])
            h = stage(h)
            x = fusion(torch.cat([x_l, x_r], dim=0), h)
        return x[:b], x[b:]

    # -- section 3.2 -------------------------------------------------------------------------
    def cost_volumes(self, f_l: torch.Tensor, f_r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c0 = correlation_volume(f_l, f_r, self.cfg.disp_bins)
        c2 = self.cost_refine(c0, f_l)[-1]
        return c0, c2

    def forward(self, left: torch.Tensor, right: torch.Tensor, *, iters: int | None = None,
                intermediates: bool | None = None, stage: int = 2):
        want_all = self.training if intermediates is None else intermediates
        out = self._run(left, right, iters, stage, every_step=want_all)
        return out if want_all else out["disparity"]

    def _run(self, left: torch.Tensor, right: torch.Tensor, iters: int | None, stage: int,
             every_step: bool, with_fullres: bool = True) -> dict:
        """The outputs as a dict. `every_step`: D_base and every D_t upsampled (``D_iters``, ``G_iters``);
        otherwise only the final disparity is, and an IR model skips D_base and unused masks.
        `with_fullres`: apply the full-resolution stage when the model has one."""
        check_pair(left, right)
        f_l, f_r = self.features(left, right)
        c0, c2 = self.cost_volumes(f_l, f_r)
        d2 = read_disparity(c2, self.cfg.readout)
        out = {"C0": c0, "C2": c2, "D0": read_disparity(c0, self.cfg.readout), "D2": d2}
        if stage == 1:
            return out
        # -- section 3.3 ---------------------------------------------------------------------
        need_mask = every_step or self.ir is None or self.ir.uses_base_mask
        d2r, mask = self.refine(f_l, c2, d2, with_mask=need_mask)
        factor = self.cfg.downsample
        out["D2_refined"] = d2r
        if every_step or self.ir is None:
            out["D_base"] = convex_upsample(d2r, mask, factor)
            out["disparity"] = out["D_base"]
        if self.ir is not None:
            n = self.cfg.ir_iters if iters is None else iters
            steps = self.ir(f_l, c2, d2r, n, all_masks=every_step, base_mask=mask)
            if every_step:
                out["D_iters"] = [convex_upsample(s.disp, s.mask, factor) for s in steps]
                out["G_iters"] = [s.gate for s in steps]
                out["disparity"] = out["D_iters"][-1]
            else:
                out["disparity"] = convex_upsample(steps[-1].disp, steps[-1].mask, factor)
        if self.fullres is not None and with_fullres:
            out["D_coarse"] = out["disparity"]
            out["disparity"], out["conf_logit"] = self.fullres(left, right, out["disparity"],
                                                               self.coarse_confidence(c2, left))
        return out

    @staticmethod
    def coarse_confidence(c2: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """Peak probability of Softmax_d(C2), the distribution the CVC loss sharpens, upsampled
        bilinearly to the input's resolution (B,1,H,W)."""
        return F.interpolate(peak_probability(c2), size=like.shape[-2:], mode="bilinear", align_corners=False)

    def coarse(self, left: torch.Tensor, right: torch.Tensor, iters: int | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """What the full-resolution stage starts from: the upsampled disparity and `coarse_confidence`."""
        out = self._run(left, right, iters, 2, every_step=False, with_fullres=False)
        return out["disparity"], self.coarse_confidence(out["C2"], left)

    def infer(self, left: torch.Tensor, right: torch.Tensor, iters: int | None = None
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """Deployment form: (disparity (B,1,H,W) in pixels, confidence (B,1,H,W) in [0,1]).

        Confidence is `coarse_confidence`, or with the full-resolution stage its learned
        confidence (the probability that the pixel is within 3 px of the truth). Only the final
        disparity is upsampled (one convex mask), as in `forward` in eval mode.
        """
        out = self._run(left, right, iters, 2, every_step=False)
        if self.fullres is not None:
            return out["disparity"], torch.sigmoid(out["conf_logit"])
        return out["disparity"], self.coarse_confidence(out["C2"], left)
