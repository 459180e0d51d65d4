"""CVC loss (section 3.2) and the stage losses (section 3.4), against hand-computed values."""
import math

import torch

from litematch_sdk.training.losses import cvc_loss, downsample_gt, stage1_loss, stage2_loss


def test_cvc_per_pixel_decomposition():
    # -log p_d* + sum_{d != d*} -log(1 - p_d), divided by D for one valid pixel.
    cost = torch.tensor([1.0, 2.0, 0.5, -1.0]).view(1, 4, 1, 1)
    p = cost.softmax(1).flatten()
    want = (-math.log(p[1]) - sum(math.log(1 - p[d]) for d in (0, 2, 3))) / 4
    got = cvc_loss(cost, torch.tensor([[[1.2]]]), torch.ones(1, 1, 1, dtype=torch.bool))
    assert abs(got.item() - want) < 1e-6


def test_cvc_lower_bound():
    torch.manual_seed(0)
    cost = torch.randn(2, 8, 3, 3)
    gt = torch.randint(0, 8, (2, 3, 3)).float()
    valid = torch.ones(2, 3, 3, dtype=torch.bool)
    p = cost.softmax(1)
    p_true = p.gather(1, gt.long().unsqueeze(1)).squeeze(1)
    bound = (-torch.log(p_true) + (1 - p_true)).mean() / 8          # per-pixel bound, same normalisation
    assert cvc_loss(cost, gt, valid).item() >= bound.item() - 1e-7


def test_cvc_masked_pixels_contribute_nothing():
    torch.manual_seed(1)
    cost = torch.randn(1, 6, 2, 2)
    gt = torch.full((1, 2, 2), 2.0)
    valid = torch.tensor([[[True, False], [True, True]]])
    base = cvc_loss(cost, gt, valid)
    cost2 = cost.clone()
    cost2[0, :, 0, 1] = torch.tensor([100.0, -50, 3, 9, 1e3, -7])   # garbage at the masked pixel
    gt2 = gt.clone()
    gt2[0, 0, 1] = 5
    assert torch.equal(base, cvc_loss(cost2, gt2, valid))
    # normalised by valid pixels x D: equals the mean of the three per-pixel losses
    per = [cvc_loss(cost[..., i:i + 1, j:j + 1], gt[..., i:i + 1, j:j + 1], torch.ones(1, 1, 1, dtype=torch.bool))
           for i, j in ((0, 0), (1, 0), (1, 1))]
    assert abs(base.item() - sum(per).item() / 3) < 1e-6


def test_cvc_out_of_range_gt_is_ignored_and_all_invalid_is_zero():
    cost = torch.randn(1, 4, 1, 2)
    gt = torch.tensor([[[1.0, 9.0]]])                                   # 9 is beyond D = 4
    valid = torch.ones(1, 1, 2, dtype=torch.bool)
    assert torch.allclose(cvc_loss(cost, gt, valid), cvc_loss(cost[..., :1], gt[..., :1], valid[..., :1]))
    assert cvc_loss(cost, gt, torch.zeros_like(valid)).item() == 0.0


def test_cvc_gradient_pushes_true_bin_up_and_others_down():
    cost = torch.zeros(1, 5, 1, 1, requires_grad=True)
    cvc_loss(cost, torch.tensor([[[3.0]]]), torch.ones(1, 1, 1, dtype=torch.bool)).backward()
    g = cost.grad.flatten()
    assert g[3] < 0                                                    # descent raises the true logit
    assert (g[[0, 1, 2, 4]] > 0).all()                                 # and lowers every other


def test_downsample_gt_units_and_sampling():
    disp = torch.arange(64, dtype=torch.float32).view(1, 8, 8)
    gt4, v4 = downsample_gt(disp, torch.ones_like(disp, dtype=torch.bool), 4)
    assert gt4.shape == (1, 2, 2) and v4.all()
    assert gt4[0, 0, 0].item() == disp[0, 2, 2].item() / 4


def test_stage_losses_combine_their_terms():
    gt = torch.full((1, 8, 8), 8.0)
    valid = torch.ones(1, 8, 8, dtype=torch.bool)
    cost = torch.zeros(1, 4, 2, 2)
    out = {"C0": cost, "C2": cost, "D0": torch.full((1, 1, 2, 2), 2.0), "D2": torch.full((1, 1, 2, 2), 3.0)}
    total, terms = stage1_loss(out, gt, valid, 4)
    assert terms["l1_D0"].item() == 0.0 and abs(terms["l1_D2"].item() - 0.5) < 1e-6     # smooth-L1(1) = 0.5
    assert abs(total.item() - sum(t.item() for t in terms.values())) < 1e-6
    out2 = {"D_base": torch.full((1, 1, 8, 8), 9.0),
            "D_iters": [torch.full((1, 1, 8, 8), 10.0), torch.full((1, 1, 8, 8), 8.5)]}
    total2, terms2 = stage2_loss(out2, gt, valid)
    # 0.5 (smooth-L1 of 1) + 0.9^1 * 2 + 0.9^0 * 0.5
    assert abs(total2.item() - (0.5 + 0.9 * 2 + 0.5)) < 1e-6
