"""Model core: shapes, determinism, budgets, and the per-equation building blocks."""
import pytest
import torch

from litematch_sdk.core.config import LiteMatchConfig, variant_config
from litematch_sdk.evaluation.latency import count_macs
from litematch_sdk.model import STAGE1_MODULES, build_model
from litematch_sdk.model.budget import (
    COMPONENT_TOLERANCE,
    COMPONENTS,
    GMACS_SIZE,
    GMACS_TOLERANCE,
    IR_ITER_GMACS_BAND,
    PAPER_GMACS,
    PAPER_TOTALS,
    TOTAL_TOLERANCE,
    count_params,
)
from litematch_sdk.model.cost_lookup import lookup_cost
from litematch_sdk.model.cost_volume import correlation_volume, soft_argmax
from litematch_sdk.model.fusion import GatedFusion
from litematch_sdk.model.highpass import highpass, highpass_fft, highpass_fft_reference, highpass_matmul, lowpass_matrix
from litematch_sdk.model.ir_gates import SelectiveGate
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
    for variant, paper in PAPER_TOTALS.items():
        n = sum(p.numel() for p in build_model(variant).parameters())
        assert abs(n / (paper * 1e6) - 1) < TOTAL_TOLERANCE, (variant, n)


@pytest.mark.parametrize("component", COMPONENTS, ids=lambda c: c.name)
def test_each_component_is_sized_as_table5_implies(component):
    # Table 4's row differences (and Table S1 for IR) price each component; within 15 %.
    n = count_params(build_model("ir"), component.modules)
    assert abs(n / (component.paper_params * 1e6) - 1) < COMPONENT_TOLERANCE, (component.name, n)


def test_compute_budget_matches_table3_at_one_iteration():
    # Table 3 counts MACs at ONE iteration (its RAFT-Stereo row is RAFT-Stereo at one): base 79.8 G,
    # IR 179 G, each within 10 %; each further iteration (no mask) 60-95 G, RAFT-Stereo-sized.
    base = count_macs("base", None, GMACS_SIZE) / 1e9
    ir1, ir2, ir4 = (count_macs("ir", n, GMACS_SIZE) / 1e9 for n in (1, 2, 4))
    assert abs(base / PAPER_GMACS["base"] - 1) < GMACS_TOLERANCE, base
    assert abs(ir1 / PAPER_GMACS["ir"] - 1) < GMACS_TOLERANCE, ir1
    lo, hi = IR_ITER_GMACS_BAND
    assert lo < ir2 - ir1 < hi, (ir1, ir2)
    assert (ir4 - ir2) / 2 == pytest.approx(ir2 - ir1, rel=1e-6)      # every extra step costs the same: one mask


def test_ir_head_is_raft_stereo_sized():
    # hidden 128 at 1/4, 1/8, 1/16; 4 look-up levels of radius 4 over C2's pyramid (36 planes).
    head = build_model("ir").ir
    assert [g.convz.out_channels for g in (head.gru4, head.gru8, head.gru16)] == [128, 128, 128]
    assert head.motion.cost1.in_channels == 4 * 9 and head.levels == 4


def test_cost_refinement_is_eq9_as_written():
    # phi over [C_{n-1}, f_L4] (no projection), five 3x3 convs each with LeakyReLU, one phi per step n.
    cfg = variant_config("base")
    refine = build_model("base").cost_refine
    assert len(refine.steps) == 2
    for step in refine.steps:
        convs = list(step.convs)
        assert len(convs) == 5 and all(c.kernel_size == (3, 3) for c in convs)
        assert convs[0].in_channels == cfg.disp_bins + cfg.feat_dim and convs[-1].out_channels == cfg.disp_bins
    # the last layer is activated too: the residual is LeakyReLU of its output
    step = refine.steps[0]
    cost, feat = torch.zeros(1, cfg.disp_bins, 8, 8), torch.randn(1, cfg.feat_dim, 8, 8)
    with torch.no_grad():
        x = torch.cat([cost, feat], 1)
        for conv in step.convs[:-1]:
            x = torch.nn.functional.leaky_relu(conv(x), 0.1)
        pre = step.convs[-1](x)
        out = step(cost, feat)
    assert torch.allclose(out - cost, torch.nn.functional.leaky_relu(pre, 0.1), atol=1e-6)


def test_selective_gate_never_falls_as_uncertainty_rises():
    # Monotone by construction, for any learned weights: raising any of 1 - p_max, entropy or |dD|
    # never lowers g (and with random weights strictly raises it); a closed gate keeps D'2.
    torch.manual_seed(0)
    gate = SelectiveGate()
    with torch.no_grad():
        gate.raw_weight.normal_()
        gate.bias.normal_()
    maps = torch.rand(1, 2, 8, 8)
    delta = torch.randn(1, 1, 8, 8)
    g = gate(None, maps, delta)
    for k in range(3):
        up = torch.cat([maps, delta.abs()], 1).clone()
        up[:, k] += 0.5
        assert (gate(None, up[:, :2], up[:, 2:]) > g).all(), k
    # fresh gate: a sure pixel (peaked C2, no step) gets < 0.15, a flat C2 > 0.75
    fresh = SelectiveGate()
    sure, flat = torch.tensor([0.0, 0.0]).view(1, 2, 1, 1), torch.tensor([0.9, 0.9]).view(1, 2, 1, 1)
    zero = torch.zeros(1, 1, 1, 1)
    assert fresh(None, sure, zero).item() < 0.15 and fresh(None, flat, zero).item() > 0.75


def test_closed_gate_keeps_d2_refined_and_open_gate_moves_it():
    torch.manual_seed(0)
    head = build_model("ir").ir.eval()
    torch.nn.init.normal_(head.disp_head.conv2.weight, std=0.05)      # a head that has learned something
    f_l, cost = torch.randn(1, 96, 16, 32), torch.randn(1, 48, 16, 32)
    d0, m = torch.rand(1, 1, 16, 32) * 20, torch.randn(1, 144, 16, 32)
    with torch.no_grad():
        head.gate.bias.fill_(-60.0)
        closed = head(f_l, cost, d0, 3, all_masks=False, base_mask=m)
        head.gate.bias.fill_(60.0)
        opened = head(f_l, cost, d0, 3, all_masks=False, base_mask=m)
    assert all(torch.allclose(s.disp, d0, atol=1e-5) for s in closed)
    assert (opened[-1].disp - d0).abs().max() > 1e-3
    assert [s.mask is None for s in closed] == [True, True, False]      # the mask at the last step only


def test_fresh_ir_head_over_base_weights_returns_base_exactly_at_every_iteration():
    # Warm start: dD and the mask residual start at zero, so every D_t is base's disparity.
    torch.manual_seed(0)
    base_model = build_model("base").eval()
    ir_model = build_model("ir", iters=3).eval()
    missing = ir_model.load_state_dict(base_model.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("ir.") for k in missing)
    left, right = pair(h=64, w=96)
    with torch.no_grad():
        want = base_model(left, right)
        out = ir_model(left, right, intermediates=True)
        final, _ = ir_model.infer(left, right)
    assert len(out["D_iters"]) == 3 and all(torch.equal(d, want) for d in out["D_iters"])
    assert torch.equal(final, want) and torch.equal(out["D_base"], want)


def test_a_stored_config_from_before_the_ir_rebuild_builds_the_gated_head():
    # checkpoints released as v3 (and models fine-tuned from them) store no ir_head / readout key
    stored = {k: v for k, v in variant_config("ir").to_dict().items() if k not in ("ir_head", "readout")}
    stored.update(ir_hidden_dims=[16, 32, 64], ir_context_dims=[32, 128, 280], ir_context_blocks=[1, 1, 3])
    cfg = LiteMatchConfig.from_dict(stored)
    assert (cfg.ir_head, cfg.readout) == ("gated", "softargmax")
    model = build_model("ir", config=cfg).eval()
    with torch.no_grad():
        disp, conf = model.infer(*pair(h=64, w=96))
    assert disp.shape == conf.shape == (1, 1, 64, 96) and torch.isfinite(disp).all()


@pytest.mark.parametrize("h,w", [(64, 128), (61, 93), (32, 250), (96, 160)])
def test_highpass_matches_fft_reference(h, w):
    img = torch.rand(2, 3, h, w, generator=torch.Generator().manual_seed(h * w)) * 255
    # float32 rounding on 0..255 values: these seeded draws reach 6.1e-5 .. 9.2e-5 (up to 1.2e-4 was
    # seen over 30 unseeded draws at 96x160, which is why the input is seeded)
    assert (highpass_matmul(img) - highpass_fft_reference(img)).abs().max() < 1e-4
    assert (highpass_fft(img) - highpass_fft_reference(img)).abs().max() < 1e-4
    assert highpass(img).equal(highpass_fft(img))                     # torch runs the FFT form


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


def test_transformer_e_corr_is_the_figures_and_fits_table5():
    # a convolution block, then one transformer block at each of 1/4, 1/8, 1/16, Psi fusing 2C -> C;
    # within 15 % of Table 4's 0.11M, and opt-in: the default (and every stored config) is "conv"
    from litematch_sdk.model.layers import TransformerBlock

    cfg = variant_config("base", e_corr="transformer")
    model = build_model("base", config=cfg)
    corr = model.refine.corr
    assert [type(b) for level in corr.pyramid.levels for b in level] == [TransformerBlock] * 3
    assert [p.in_channels for p in model.refine.psi] == [2 * d for d in cfg.refine_dims]
    assert abs(count_params(model, ("refine.corr",)) / 0.11e6 - 1) < COMPONENT_TOLERANCE
    assert abs(sum(p.numel() for p in model.parameters()) / (PAPER_TOTALS["base"] * 1e6) - 1) < TOTAL_TOLERANCE
    left, right = pair(h=64, w=96)
    with torch.no_grad():
        out = model.eval()(left, right, intermediates=True)
    assert out["D_base"].shape == (1, 1, 64, 96)
    assert variant_config("base").e_corr == "conv"
    stored = {k: v for k, v in variant_config("base").to_dict().items() if k != "e_corr"}
    assert LiteMatchConfig.from_dict(stored).e_corr == "conv"


def test_a_stored_config_without_ir_head_is_the_legacy_gated_head():
    stored = {k: v for k, v in variant_config("ir").to_dict().items() if k != "ir_head"}
    assert LiteMatchConfig.from_dict(stored).ir_head == "gated"
    assert variant_config("ir").ir_head == "raft" == LiteMatchConfig().ir_head
    with pytest.raises(ValueError, match="ir_head must be one of"):
        LiteMatchConfig(ir_head="lstm")
