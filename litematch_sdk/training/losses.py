"""Training objectives of section 3.2 and 3.4: the CVC loss and the two stage losses."""
from __future__ import annotations

from typing import Callable

from ..core.config import CVC_TARGETS
from ..core.extras import require
from ..model.cost_volume import soft_argmax

torch = require("torch", "the training losses module")
F = torch.nn.functional

#: Stabilisation of P~ = clamp(P, eps, 1 - eps) in the CVC loss (the paper leaves eps open).
CVC_EPS = 1e-6
#: Decay of the IR sequence loss, gamma in L_stage2.
IR_GAMMA = 0.9
#: Maps the count of elements a loss term averages to what it divides by. One process: the count
#: (at least 1). Under DDP: the all-ranks count / N (`train_ddp.Job.count`), so DDP's mean of
#: the ranks' gradients is the gradient of the mean over the global batch.
Denominator = Callable[[torch.Tensor], torch.Tensor]


def own_count(n: torch.Tensor) -> torch.Tensor:
    """The one-process `Denominator`: the count itself, at least 1 (an empty mask gives a zero loss)."""
    return n.clamp_min(1)


def cvc_target_volume(disp_gt: torch.Tensor, bins: int, kind: str = "onehot") -> tuple[torch.Tensor, torch.Tensor]:
    """Y (B, D, H, W) for ground truth in bin units (B, H, W), and the pixels it is defined at.

    onehot: 1 at round(GT), defined where that bin is in [0, D). twohot: 1 - frac at floor(GT) and
    frac at floor(GT) + 1, defined where both are in [0, D) (or frac = 0 at the last bin); its
    expectation is GT itself, so the loss's optimum is sub-bin exact.
    """
    if kind not in CVC_TARGETS:
        raise ValueError(f"unknown CVC target {kind!r}; choose one of {', '.join(CVC_TARGETS)}")

    def hot(index: torch.Tensor) -> torch.Tensor:
        return F.one_hot(index.clamp(0, bins - 1), bins).permute(0, 3, 1, 2).float()

    if kind == "onehot":
        k = torch.round(disp_gt).long()
        return hot(k), (k >= 0) & (k < bins)
    low = torch.floor(disp_gt)
    frac = (disp_gt - low).unsqueeze(1).float()
    k = low.long()
    defined = (k >= 0) & ((k < bins - 1) | ((k == bins - 1) & (frac[:, 0] == 0)))
    return hot(k) * (1 - frac) + hot(k + 1) * frac, defined


def cvc_loss(cost: torch.Tensor, disp_gt: torch.Tensor, valid: torch.Tensor, eps: float = CVC_EPS,
             denominator: Denominator = own_count, target: str = "onehot") -> torch.Tensor:
    """Cost Volume Consistency loss (section 3.2): voxel-wise BCE on Softmax_d(cost).

    cost: (B, D, H, W) logits; disp_gt: (B, H, W) ground truth in bin units at the cost-volume
    resolution; valid: (B, H, W) bool. Y is `cvc_target_volume` (the paper's one-hot of
    round(disp_gt) by default); the sum over valid pixels and all D bins is divided by (number of
    valid pixels x D). Pixels where Y is not defined (GT outside the volume) are treated as invalid.
    """
    d = cost.shape[1]
    y, defined = cvc_target_volume(disp_gt, d, target)
    mask = valid & defined
    p = cost.softmax(dim=1).clamp(eps, 1 - eps)
    y = y.to(p.dtype)
    bce = -(y * torch.log(p) + (1 - y) * torch.log1p(-p))          # (B, D, H, W)
    m = mask.unsqueeze(1).to(p.dtype)
    return (bce * m).sum() / denominator(m.sum() * d)


def masked_smooth_l1(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor,
                     denominator: Denominator = own_count) -> torch.Tensor:
    """Mean Smooth-L1 over valid pixels; pred (B,1,H,W) or (B,H,W), gt/valid (B,H,W)."""
    pred = pred.reshape(gt.shape)
    return F.smooth_l1_loss(pred[valid], gt[valid], reduction="sum") / denominator(valid.sum())


def masked_l1(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor,
              denominator: Denominator = own_count) -> torch.Tensor:
    pred = pred.reshape(gt.shape)
    return (pred[valid] - gt[valid]).abs().sum() / denominator(valid.sum())


def downsample_gt(disp: torch.Tensor, valid: torch.Tensor, factor: int) -> tuple[torch.Tensor, torch.Tensor]:
    """GT at 1/factor resolution in 1/factor-pixel units: nearest sampling at block centres."""
    off = factor // 2
    return disp[:, off::factor, off::factor] / factor, valid[:, off::factor, off::factor]


def stage1_loss(out: dict, disp_gt: torch.Tensor, valid: torch.Tensor, factor: int,
                denominator: Denominator = own_count, cvc_target: str = "onehot",
                dense_c2: float = 0.0) -> tuple[torch.Tensor, dict]:
    """L_stage1 = sum_{i=0,2} SmoothL1(D_i - D_gt4) + L_CVC(C_i, D_gt4) (section 3.4); `cvc_target` per CVC_TARGETS.

    `dense_c2` > 0 adds that weight x SmoothL1(soft-argmax(C2) - D_gt4) (ours): under the sub-bin
    read-out L1 on D2 reaches C2 through three logits only, and a sustained LR lets the rest of the
    volume drift (docs/architecture.md, "Long joint runs"); the soft-argmax reaches every bin."""
    gt4, valid4 = downsample_gt(disp_gt, valid, factor)
    terms = {}
    for i in (0, 2):
        terms[f"l1_D{i}"] = masked_smooth_l1(out[f"D{i}"], gt4, valid4, denominator)
        terms[f"cvc_C{i}"] = cvc_loss(out[f"C{i}"], gt4, valid4, denominator=denominator, target=cvc_target)
    if dense_c2 > 0:
        terms["l1_soft_D2"] = dense_c2 * masked_smooth_l1(soft_argmax(out["C2"]), gt4, valid4, denominator)
    return sum(terms.values()), terms


def fullres_loss(out: dict, disp_gt: torch.Tensor, valid: torch.Tensor, within: float,
                 denominator: Denominator = own_count, conf_weight: float = 0.1) -> tuple[torch.Tensor, dict]:
    """The full-resolution stage's loss (ours): L1 of the refined disparity plus `conf_weight` x the
    BCE of its confidence logit against "within `within` px of the truth" (the error is detached)."""
    refined = out["disparity"].reshape(disp_gt.shape)
    right = ((refined.detach() - disp_gt).abs() <= within).float()
    logit = out["conf_logit"].reshape(disp_gt.shape).float()
    bce = F.binary_cross_entropy_with_logits(logit[valid], right[valid], reduction="sum") / denominator(valid.sum())
    terms = {"l1_D_full": masked_l1(refined, disp_gt, valid, denominator), "bce_conf": conf_weight * bce}
    return sum(terms.values()), terms


def stage2_loss(out: dict, disp_gt: torch.Tensor, valid: torch.Tensor, gamma: float = IR_GAMMA,
                denominator: Denominator = own_count) -> tuple[torch.Tensor, dict]:
    """L_stage2 = SmoothL1(D_base - D_gt) + sum_j gamma^(n-j) |D_j - D_gt| (section 3.4)."""
    terms = {"l1_D_base": masked_smooth_l1(out["D_base"], disp_gt, valid, denominator)}
    seq = out.get("D_iters", [])
    n = len(seq)
    for j, d in enumerate(seq, start=1):
        terms[f"l1_D_{j}"] = gamma ** (n - j) * masked_l1(d, disp_gt, valid, denominator)
    return sum(terms.values()), terms
