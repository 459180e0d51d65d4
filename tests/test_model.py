"""Model core: shapes, determinism, budgets, and the per-equation building blocks."""
import pytest
import torch

from litematch_sdk.config import LiteMatchConfig, variant_config
from litematch_sdk.model import STAGE1_MODULES, build_model
from litematch_sdk.model.cost_volume import correlation_volume, soft_argmax
from litematch_sdk.model.fusion import GatedFusion
from litematch_sdk.model.highpass import highpass, highpass_fft_reference, lowpass_matrix
from litematch_sdk.model.ir_head import lookup_cost
from litematch_sdk.model.upsample import convex_upsample


def pair(b=1, h=64, w=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g) * 255, torch.rand(b, 3, h, w, generator=g) * 255


@pytest.fixture(scope="module")
def base():
    torch.manual_seed(0)
    return build_model("base").eval()


@pytest.fixture(scope="module")
def ir():
    torch.manual_seed(0)
    return build_model("ir", iters=2).eval()


def test_output_shapes_non_square_batch2(base, ir):
    left, right = pair(b=2, h=64, w=160)
    with torch.no_grad():
        assert base(left, right).shape == (2, 1, 64, 160)
        out = ir(left, right, intermediates=True)
    assert out["disparity"].shape == (2, 1, 64, 160)
    assert out["C0"].shape == (2, 48, 16, 40) and out["C2"].shape == (2, 48, 16, 40)
    assert out["D0"].shape == out["D2"].shape == out["D2_refined"].shape == (2, 1, 16, 40)
    assert len(out["D_iters"]) == 2 and out["D_iters"][-1].shape == (2, 1, 64, 160)
    assert torch.equal(out["disparity"], out["D_iters"][-1])


def test_eval_is_deterministic(base):
    left, right = pair()
    with torch.no_grad():
        assert torch.equal(base(left, right), base(left, right))


def test_parameter_budget_matches_paper():
    # Table S1: base 3.36M, IR 9.58M; within 2 %.
    n_base = sum(p.numel() for p in build_model("base").parameters())
    n_ir = sum(p.numel() for p in build_model("ir").parameters())
    assert abs(n_base / 3.36e6 - 1) < 0.02, n_base
    assert abs(n_ir / 9.58e6 - 1) < 0.02, n_ir


@pytest.mark.parametrize("h,w", [(64, 128), (61, 93), (32, 250), (96, 160)])
def test_highpass_matches_fft_reference(h, w):
    img = torch.rand(2, 3, h, w, dtype=torch.float32) * 255
    assert (highpass(img) - highpass_fft_reference(img)).abs().max() < 1e-4


def test_highpass_removes_the_low_rectangle_exactly():
    # A pure low frequency (u=1 along W, v=0) is removed; a high one (u=W/2) is kept.
    h, w = 32, 64
    x = torch.arange(w, dtype=torch.float64)
    low = torch.cos(2 * torch.pi * x / w).expand(1, 1, h, w)
    high = torch.cos(torch.pi * x).expand(1, 1, h, w)
    assert highpass(low.float()).abs().max() < 1e-5
    assert (highpass(high.float()) - high.float()).abs().max() < 1e-5


def test_lowpass_matrix_is_symmetric_and_keeps_dc():
    a = lowpass_matrix(37, torch.zeros(1))
    assert torch.allclose(a, a.T, atol=1e-6)
    assert torch.allclose(a.sum(1), torch.ones(37), atol=1e-5)    # DC passes unchanged


def test_convex_upsampling_of_constant_is_four_times_constant():
    disp = torch.full((2, 1, 5, 7), 3.25)
    mask = torch.randn(2, 9 * 16, 5, 7)
    up = convex_upsample(disp, mask, 4)
    assert up.shape == (2, 1, 20, 28)
    assert torch.allclose(up, torch.full_like(up, 13.0), atol=1e-5)


def test_fusion_with_lambda_zero_returns_e1_output():
    fusion = GatedFusion(8)
    x, h = torch.randn(2, 8, 4, 4), torch.randn(2, 8, 4, 4)
    assert fusion.lam.item() == 0.0
    assert torch.equal(fusion(x, h), x)


def test_correlation_volume_against_loops():
    f_l, f_r = torch.randn(1, 4, 3, 10), torch.randn(1, 4, 3, 10)
    c = correlation_volume(f_l, f_r, 5)
    for d in range(5):
        for x in range(10):
            want = (f_l[0, :, :, x] * f_r[0, :, :, x - d]).sum(0) / 2 if x >= d else torch.zeros(3)
            assert torch.allclose(c[0, d, :, x], want, atol=1e-5)


def test_soft_argmax_of_a_peaked_volume():
    cost = torch.full((1, 48, 2, 2), -1e4)
    cost[:, 17] = 0
    assert torch.allclose(soft_argmax(cost), torch.full((1, 1, 2, 2), 17.0))


def test_lookup_interpolates_linearly_and_zeroes_outside():
    cost = torch.arange(6, dtype=torch.float32).view(1, 6, 1, 1)     # value == bin index
    out = lookup_cost(cost, torch.tensor([[[[2.25]]]]), radius=3)    # positions -0.75..5.25
    want = torch.tensor([0.0, 0.25, 1.25, 2.25, 3.25, 4.25, 0.0])   # -0.75 -> 0.25*0; 5.25 -> outside
    want[0] = 0.25 * 0.0
    want[-1] = 0.75 * 5.0                                           # floor 5 inside, 6 outside
    assert torch.allclose(out.flatten(), want, atol=1e-6)


def test_one_training_step_reaches_every_parameter():
    model = build_model("ir", iters=2).train()
    left, right = pair(b=1, h=64, w=64)
    out = model(left, right)
    loss = out["D_base"].mean() + sum(d.mean() for d in out["D_iters"]) + out["C0"].mean() + out["D0"].mean()
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, f"{name} got no gradient"
        assert torch.isfinite(p.grad).all(), name


def test_stage1_prefixes_cover_the_encoders_and_cost_refinement():
    names = {n.split(".", 1)[0] for n, _ in build_model("base").named_parameters()}
    assert set(STAGE1_MODULES) <= names and {"refine"} <= names - set(STAGE1_MODULES)


@pytest.mark.parametrize("shape,match", [((1, 3, 64, 100), "multiples of 32"), ((1, 3, 50, 64), "multiples of 32")])
def test_bad_sizes_raise(base, shape, match):
    with pytest.raises(ValueError, match=match):
        base(torch.zeros(shape), torch.zeros(shape))


def test_mismatched_pair_raises(base):
    with pytest.raises(ValueError, match="same shape"):
        base(torch.zeros(1, 3, 64, 64), torch.zeros(1, 3, 64, 96))


def test_config_round_trip_and_variant_errors():
    cfg = variant_config("ir", iters=3)
    assert LiteMatchConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.disp_bins == 48
    with pytest.raises(ValueError, match="only to the 'ir' variant"):
        variant_config("base", iters=2)
    with pytest.raises(ValueError, match="choose one of base, ir"):
        variant_config("large")
    with pytest.raises(ValueError, match="unknown LiteMatch config keys"):
        LiteMatchConfig.from_dict({"feat_dim": 8, "bogus": 1})
