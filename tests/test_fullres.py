"""The full-resolution refinement stage (ours): its cost slice, identity at initialisation, the
trainer's stage 4 and the exported graph's parity on every graph runtime."""
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from helpers import TINY
from litematch_sdk.cli import main
from litematch_sdk.core.config import LiteMatchConfig
from litematch_sdk.model import build_model
from litematch_sdk.model.fullres_refinement import local_cost
from litematch_sdk.training.train import TrainConfig, grow, grown_config, train
from litematch_sdk.weights import load_model, save_checkpoint

QUICK = dict(batch=1, crop=(64, 96), val_pairs=1, val_every=2, ckpt_every=2, threads=1)
SMALL = dict(fullres="local", fullres_radius=2, fullres_dims=(4, 8))


def tiny_fullres(seed: int = 0) -> torch.nn.Module:
    """A TINY model with a small full-resolution stage whose output layer is random (not the identity)."""
    torch.manual_seed(seed)
    model = build_model("base", config=LiteMatchConfig(readout="softargmax", **TINY, **SMALL)).eval()
    torch.nn.init.normal_(model.fullres.out.weight, std=0.3)
    return model


def test_local_cost_is_the_correlation_at_each_subpixel_offset():
    torch.manual_seed(1)
    f_l, f_r = torch.randn(1, 3, 5, 12), torch.randn(1, 3, 5, 12)
    disp = torch.rand(1, 1, 5, 12) * 4
    cost = local_cost(f_l, f_r, disp, radius=2)
    for k, plane in zip(range(-2, 3), cost[0]):
        for y in range(5):
            for x in range(12):
                pos = x - disp[0, 0, y, x].item() - k          # f_r linearly interpolated at x - D - k
                lo = int(np.floor(pos))
                frac = pos - lo

                def col(c: int) -> torch.Tensor:
                    return f_r[0, :, y, c] if 0 <= c < 12 else torch.zeros(3)
                want = (f_l[0, :, y, x] * ((1 - frac) * col(lo) + frac * col(lo + 1))).sum()
                assert plane[y, x].item() == pytest.approx(want.item(), abs=1e-5)


def test_a_new_stage_starts_as_the_identity_and_keeps_every_trunk_weight():
    torch.manual_seed(0)
    start = build_model("base", config=LiteMatchConfig(**TINY)).eval()
    grown = grow(start, grown_config(start.cfg, "base", fullres="local")).eval()
    assert grown.cfg.fullres == "local" and start.cfg.fullres == "none"
    left, right = torch.rand(1, 3, 64, 96) * 255, torch.rand(1, 3, 64, 96) * 255
    with torch.no_grad():
        assert torch.equal(start(left, right), grown(left, right))
        disp, conf = grown.infer(left, right)
    assert torch.allclose(conf, torch.full_like(conf, 0.5))        # a zero logit: no opinion yet


def test_stage4_trains_only_the_fullres_stage_and_lowers_its_loss(tmp_path: Path):
    torch.manual_seed(0)
    init = save_checkpoint(tmp_path / "init.pt", build_model("base", config=LiteMatchConfig(**TINY)))
    out = train(TrainConfig(stage=4, steps=2, init=str(init), fullres="local", lr=1e-2, out=str(tmp_path / "fr"),
                            **QUICK), log=lambda s: None)
    before, after = load_model(init)[0].state_dict(), load_model(out)[0].state_dict()
    moved = {k for k, v in after.items() if k not in before or not torch.equal(before[k], v)}
    assert moved and all(k.startswith("fullres.") for k in moved)
    assert "fullres.out.weight" in moved


def test_stage4_on_a_model_without_the_stage_names_the_flag(tmp_path: Path):
    init = save_checkpoint(tmp_path / "init.pt", build_model("base", config=LiteMatchConfig(**TINY)))
    result = CliRunner().invoke(main, ["train", "--stage", "4", "--init", str(init), "--steps", "1",
                                       "--crop", "64x96", "--out", str(tmp_path / "o")])
    assert result.exit_code != 0 and "--fullres local" in result.output


def test_dense_c2_term_adds_a_soft_argmax_l1_on_c2():
    from litematch_sdk.data.synthetic import render_pair
    from litematch_sdk.training.losses import stage1_loss
    from litematch_sdk.training.train import to_tensors

    model = build_model("base", config=LiteMatchConfig(**TINY)).eval()
    left, right, disp, valid = to_tensors([render_pair(3, 64, 96)], "cpu")
    with torch.no_grad():
        out = model(left, right, intermediates=True)
    plain, terms = stage1_loss(out, disp, valid, 4)
    dense, dterms = stage1_loss(out, disp, valid, 4, dense_c2=0.5)
    assert "l1_soft_D2" not in terms and dterms["l1_soft_D2"].item() > 0
    assert dense.item() == pytest.approx(plain.item() + dterms["l1_soft_D2"].item(), rel=1e-6)


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_exported_graph_with_the_stage_matches_torch(backend: str, export_once, tmp_path: Path):
    from litematch_sdk import StereoMatcher

    model = tiny_fullres()
    ckpt = save_checkpoint(tmp_path / "fr.pt", model, half=False)
    graph = export_once(load_model(ckpt)[0], tmp_path / "fr.onnx", dynamic=True, height=64, width=128).path
    rng = np.random.default_rng(0)
    left = rng.uniform(0, 255, (64, 128, 3)).astype(np.float32)
    right = np.roll(left, -3, axis=1)
    want = StereoMatcher(str(ckpt), backend="torch").predict(left, right)
    got = StereoMatcher(str(graph), backend=backend).predict(left, right)
    assert np.abs(want.disparity - got.disparity).max() < 1e-3
    assert np.abs(want.confidence - got.confidence).max() < 1e-4
    assert not np.allclose(want.confidence, 0.5)                 # the learned confidence, not the coarse one


def test_fullres_cost_is_within_its_budget():
    """At 384x1248 the stage costs 11.4 GMACs, under 15 % of base's 82.9 (gathers not counted)."""
    from torch.utils.flop_counter import FlopCounterMode

    stage = build_model("base", config=LiteMatchConfig(fullres="local")).fullres
    size = (1, 3, 384, 1248)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        stage(torch.zeros(size), torch.zeros(size), torch.zeros(1, 1, *size[2:]), torch.zeros(1, 1, *size[2:]))
    macs = counter.get_total_flops() / 2
    assert macs == pytest.approx(11.42e9, rel=0.01) and macs < 0.15 * 82.9e9


def test_replayed_trunk_pool_trains_the_stage_alone_and_is_refused_elsewhere(tmp_path: Path):
    torch.manual_seed(0)
    init = save_checkpoint(tmp_path / "init.pt", build_model("base", config=LiteMatchConfig(**TINY)))
    out = train(TrainConfig(stage=4, steps=4, init=str(init), fullres="local", replay=2, pool=2, lr=1e-2,
                            out=str(tmp_path / "fr"), **QUICK), log=lambda s: None)
    before, after = load_model(init)[0].state_dict(), load_model(out)[0].state_dict()
    moved = {k for k, v in after.items() if k not in before or not torch.equal(before[k], v)}
    assert "fullres.out.weight" in moved and all(k.startswith("fullres.") for k in moved)
    with pytest.raises(ValueError, match="--replay applies to stage 4"):
        train(TrainConfig(stage=2, steps=1, init=str(init), replay=2, out=str(tmp_path / "s2"), **QUICK),
              log=lambda s: None)


def test_trunk_pool_refreshes_one_entry_every_replay_calls():
    from litematch_sdk.training.trunk_pool import TrunkPool

    model = tiny_fullres()
    fresh = iter([tuple(torch.full((1, 3, 64, 96), float(i)) for _ in range(2)) + (torch.zeros(1, 64, 96),
                  torch.ones(1, 64, 96, dtype=torch.bool)) for i in range(10)])
    pool = TrunkPool(model, fresh, size=2, replay=3, seed=0)
    seen = [pool.entry()[0][0, 0, 0, 0].item() for _ in range(8)]
    assert seen[:2] == [0.0, 1.0]                  # the pool fills first
    assert seen[2] == 2.0 and seen[5] == 3.0        # calls 3 and 6 (every 3rd) render fresh ones
    assert set(seen[3:5] + seen[6:]) <= {0.0, 1.0, 2.0, 3.0}
    tall = tuple(torch.arange(200.0).view(1, 1, 200, 1).expand(1, c, 200, 8) for c in (3, 3, 1, 1, 1, 1))
    strip = pool.strip(tall)
    rows = strip[0][0, 0, :, 0]
    assert all(t.shape[-2] == 64 for t in strip) and torch.equal(rows, torch.arange(rows[0], rows[0] + 64))
    assert all(torch.equal(t[0, 0, :, 0], rows) for t in strip)     # one window for every tensor
