"""The IR head's convention switches (`IR_CONVENTIONS`): each default is the shipped starters' behaviour
(their outputs unchanged), each other value RAFT-Stereo's, each checked on what it changes."""
from __future__ import annotations

import dataclasses

import pytest
import torch
import torch.nn.functional as F

from helpers import TINY
from litematch_sdk.core.config import IR_CONVENTIONS, LiteMatchConfig
from litematch_sdk.model import build_model
from litematch_sdk.model.conv_gru import resize_to

CFG = LiteMatchConfig(variant="ir", readout="softargmax", **TINY)


def model(seed: int = 0, **switches) -> torch.nn.Module:
    """The TINY IR model with `switches`, its zero-started dD and mask convs made random (a trained head)."""
    torch.manual_seed(seed)
    m = build_model("ir", config=dataclasses.replace(CFG, **switches)).eval()
    with torch.no_grad():
        for conv in (m.ir.disp_head.conv2, m.ir.mask_head.conv2):
            conv.weight.normal_(0, 0.05)
            conv.bias.normal_(0, 0.5)
    return m


def pair(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(1, 3, 64, 128, generator=g) * 255, torch.rand(1, 3, 64, 128, generator=g) * 255


def run(m: torch.nn.Module, **kw) -> dict:
    with torch.no_grad():
        return m(*pair(), intermediates=True, **kw)


def motion_io(m: torch.nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """(disparity input, output) of the IR motion encoder's first call."""
    seen = []
    handle = m.ir.motion.register_forward_hook(lambda mod, args, out: seen.append((args[1], out)))
    with torch.no_grad():
        m.infer(*pair())
    handle.remove()
    return seen[0]


def test_defaults_are_ours_and_stored_configs_keep_them() -> None:
    assert {k: getattr(LiteMatchConfig(), k) for k in IR_CONVENTIONS} == {k: v[0] for k, v in IR_CONVENTIONS.items()}
    stored = {k: v for k, v in CFG.to_dict().items() if k not in IR_CONVENTIONS}     # a file written before them
    assert LiteMatchConfig.from_dict(stored) == CFG


@pytest.mark.parametrize("field, value, message", [
    ("ir_gate", "open", "ir_gate must be one of selective, none, got 'open'"),
    ("ir_flow_channels", 3, "ir_flow_channels must be one of 1, 2, got 3"),
    ("ir_align_corners", 1, "ir_align_corners must be true or false, got 1"),
    ("ir_activation", "gelu", "ir_activation must be one of leaky_relu, relu, got 'gelu'"),
])
def test_a_bad_value_is_named(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(CFG, **{field: value})


def test_no_gate_adds_the_whole_step_as_an_open_gate_would() -> None:
    gated, ungated = model(), model(ir_gate="none")
    with torch.no_grad():
        gated.ir.gate.bias.fill_(60.0)                      # sigmoid(60 + ...) == 1 in float32
    assert ungated.ir.gate is None and "ir.gate.bias" not in ungated.state_dict()
    ungated.load_state_dict({k: v for k, v in gated.state_dict().items() if not k.startswith("ir.gate.")})
    a, b = run(gated), run(ungated)
    assert all(torch.equal(g, torch.ones_like(g)) for g in b["G_iters"])
    assert torch.allclose(a["D_iters"][-1], b["D_iters"][-1], atol=1e-5)
    assert (a["D_iters"][-1] - a["D_base"]).abs().max() > 0.1                         # the head does move it


def test_its_own_mask_is_not_a_residual_and_skips_the_base_mask() -> None:
    residual, own = model(), model(ir_mask="own")
    own.load_state_dict(residual.state_dict())
    calls = []
    for m in (residual, own):
        m.refine.mask_head.register_forward_hook(lambda mod, args, out: calls.append(out))
        with torch.no_grad():
            m.infer(*pair())
    assert len(calls) == 1                                          # the residual head's inference only
    assert not own.ir.uses_base_mask and residual.ir.uses_base_mask
    assert (run(residual)["D_iters"][-1] - run(own)["D_iters"][-1]).abs().max() > 1e-3


def test_motion_input_is_the_disparity_raw_or_over_the_bins() -> None:
    for switch, scale in (("normalized", 1 / CFG.disp_bins), ("raw", 1.0)):
        m = model(ir_motion_input=switch)
        d2r = run(m)["D2_refined"]
        disp_in, _ = motion_io(m)
        assert torch.allclose(disp_in, d2r * scale, rtol=1e-6, atol=1e-7), switch
        assert d2r.max() > 2.0                                    # raw and normalized really differ


def test_two_flow_channels_carry_the_disparity_and_a_zero() -> None:
    m = model(ir_flow_channels=2)
    assert m.ir.motion.disp1.weight.shape[1] == 2 and m.ir.motion.fuse.out_channels == CFG.ir_motion_dim - 2
    disp_in, out = motion_io(m)
    assert out.shape[1] == CFG.ir_motion_dim
    assert torch.equal(out[:, -2:-1], disp_in) and torch.equal(out[:, -1:], torch.zeros_like(disp_in))


def test_relu_is_relu_in_the_update_block() -> None:
    for switch, negative in (("leaky_relu", True), ("relu", False)):
        _, out = motion_io(model(ir_activation=switch))
        assert bool((out[:, :-1] < 0).any()) is negative, switch


def test_align_corners_resamples_as_asked_and_changes_the_result() -> None:
    x, like = torch.randn(1, 4, 4, 8), torch.zeros(1, 1, 8, 16)
    for ac in (False, True):
        assert torch.equal(resize_to(x, like, ac), F.interpolate(x, (8, 16), mode="bilinear", align_corners=ac))
    plain, aligned = model(), model(ir_align_corners=True)
    assert (run(plain)["D_iters"][-1] - run(aligned)["D_iters"][-1]).abs().max() > 1e-4
