"""The sub-bin read-out of D0/D2 (our reading of the figure's "Argmax()"), the two-hot CVC target,
and what a stored config without the `readout` key means."""
import math

import pytest
import torch

from litematch_sdk.core.config import LEGACY_VALUES, READOUTS, LiteMatchConfig
from litematch_sdk.model.cost_volume import READOUTS as READOUT_FUNCTIONS
from litematch_sdk.model.cost_volume import soft_argmax, subbin_argmax
from litematch_sdk.training.losses import cvc_loss, cvc_target_volume
from litematch_sdk.weights import load_model


def gaussian_logits(centres: torch.Tensor, bins: int = 48, sigma: float = 0.7) -> torch.Tensor:
    """Logits of a Gaussian peak at each centre: (N,) -> (1, bins, 1, N)."""
    d = torch.arange(bins, dtype=torch.float32).view(1, -1, 1, 1)
    return -((d - centres.view(1, 1, 1, -1)) ** 2) / (2 * sigma ** 2)


def test_subbin_argmax_recovers_a_gaussian_peak_exactly():
    centres = torch.tensor([3.0, 3.25, 3.5, 17.8, 30.49, 46.1])
    got = subbin_argmax(gaussian_logits(centres)).flatten()
    assert torch.allclose(got, centres, atol=1e-4)


def test_subbin_argmax_beats_soft_argmax_near_the_edge_of_the_volume():
    # soft-argmax is pulled inwards where the peak's tail is cut off by bin 0; the parabola is not
    cost = gaussian_logits(torch.tensor([0.6]), sigma=1.5)
    assert abs(subbin_argmax(cost).item() - 0.6) < 1e-4
    assert abs(soft_argmax(cost).item() - 0.6) > 0.2


def test_subbin_offset_is_clamped_and_zero_at_the_first_and_last_bins():
    cost = torch.full((1, 8, 1, 3), -10.0)
    cost[0, 0, 0, 0] = 5                     # peak at the first bin
    cost[0, 7, 0, 1] = 5                     # peak at the last bin
    cost[0, 3, 0, 2], cost[0, 4, 0, 2] = 5, 5 - 1e-9    # two equal neighbours: offset at most half a bin
    got = subbin_argmax(cost).flatten()
    assert got[0].item() == 0 and got[1].item() == 7
    assert 3 <= got[2].item() <= 3.5


def test_subbin_argmax_passes_gradient_to_the_peak_neighbours_only():
    cost = gaussian_logits(torch.tensor([10.3])).requires_grad_(True)
    subbin_argmax(cost).sum().backward()
    nonzero = cost.grad.flatten().nonzero().flatten().tolist()
    assert nonzero == [9, 10, 11]


def test_every_readout_name_has_a_function():
    assert set(READOUTS) == set(READOUT_FUNCTIONS)


def test_new_configs_read_subbin_and_stored_configs_without_the_key_read_softargmax():
    assert LiteMatchConfig().readout == "subbin"
    stored = LiteMatchConfig().to_dict()
    del stored["readout"]
    assert LiteMatchConfig.from_dict(stored).readout == LEGACY_VALUES["readout"] == "softargmax"
    assert LiteMatchConfig.from_dict(LiteMatchConfig().to_dict()).readout == "subbin"
    with pytest.raises(ValueError, match="readout must be one of subbin, softargmax"):
        LiteMatchConfig(readout="argmax")


def test_the_shipped_starters_read_out_sub_bin():
    for name in ("litematch-base-synth-v5", "litematch-ir-synth-v5"):
        assert load_model(name)[0].cfg.readout == "subbin", name


def test_twohot_target_expectation_is_the_ground_truth():
    gt = torch.tensor([[[0.0, 2.25, 5.5, 7.0]]])        # bins 0..7
    y, defined = cvc_target_volume(gt, 8, "twohot")
    assert defined.all()
    assert torch.allclose(y.sum(1), torch.ones(1, 1, 4))
    expectation = (y * torch.arange(8.0).view(1, -1, 1, 1)).sum(1)
    assert torch.allclose(expectation, gt)
    assert y[0, 2, 0, 1].item() == pytest.approx(0.75) and y[0, 3, 0, 1].item() == pytest.approx(0.25)


def test_twohot_target_is_undefined_past_the_last_bin_and_onehot_matches_the_paper():
    gt = torch.tensor([[[7.2, -0.3, 1.4]]])
    _, defined = cvc_target_volume(gt, 8, "twohot")
    assert defined.tolist() == [[[False, False, True]]]
    y, defined = cvc_target_volume(gt, 8, "onehot")
    assert defined.tolist() == [[[True, True, True]]]         # round(7.2) = 7, round(-0.3) = 0
    assert y[0, :, 0, 2].argmax().item() == 1 and y.sum().item() == 3


def test_twohot_cvc_loss_equals_its_bce_by_hand():
    cost = torch.tensor([1.0, 2.0, 0.5, -1.0]).view(1, 4, 1, 1)
    p = cost.softmax(1).flatten()
    y = [0.0, 0.8, 0.2, 0.0]                                              # GT = 1.2 bins
    want = -sum(y[d] * math.log(p[d]) + (1 - y[d]) * math.log(1 - p[d]) for d in range(4)) / 4
    got = cvc_loss(cost, torch.tensor([[[1.2]]]), torch.ones(1, 1, 1, dtype=torch.bool), target="twohot")
    assert abs(got.item() - want) < 1e-6


def test_unknown_cvc_target_is_refused():
    with pytest.raises(ValueError, match="choose one of onehot, twohot"):
        cvc_target_volume(torch.zeros(1, 1, 1), 4, "gaussian")
