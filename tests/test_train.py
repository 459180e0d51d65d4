"""The two-stage trainer: schedule, what each stage may change, resume, textures, CLI errors."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from litematch_sdk import StereoMatcher
from litematch_sdk.cli import main
from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.data.textures import TexturePool
from litematch_sdk.io import save_image
from litematch_sdk.model import build_model
from litematch_sdk.training.losses import own_count, stage1_loss, stage2_loss
from litematch_sdk.training.train import (
    TrainConfig,
    grown_config,
    is_stage1_param,
    one_cycle,
    to_tensors,
    train,
    training_loss,
)
from litematch_sdk.weights import load_model, read_checkpoint, save_checkpoint

#: The shortest run that validates and checkpoints.
QUICK = dict(batch=1, crop=(64, 96), val_pairs=1, val_every=2, ckpt_every=2, threads=1)


def changed(before: dict, after: dict) -> set[str]:
    return {k for k, v in before.items() if v.is_floating_point() and not torch.equal(v, after[k])}


@pytest.fixture
def init_ckpt(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    return save_checkpoint(tmp_path / "init.pt", build_model("base"))


def test_one_cycle_warms_up_peaks_and_decays_to_the_floor():
    assert one_cycle(0.0) == pytest.approx(0.02) and one_cycle(0.05) == pytest.approx(1.0)
    assert one_cycle(0.025) == pytest.approx(0.51)
    assert one_cycle(0.5) > one_cycle(0.9) > one_cycle(1.0) == pytest.approx(0.02)
    assert one_cycle(1.5) == pytest.approx(0.02)


def test_stage1_trains_only_stage1_and_stage2_never_touches_it(tmp_path: Path, init_ckpt: Path):
    start = load_model(init_ckpt)[0].state_dict()
    s1 = train(TrainConfig(stage=1, steps=2, init=str(init_ckpt), out=str(tmp_path / "s1"), **QUICK),
               log=lambda s: None)
    after1 = load_model(s1)[0].state_dict()
    moved = changed(start, after1)
    assert moved and all(is_stage1_param(k) for k in moved)

    s2 = train(TrainConfig(stage=2, steps=2, init=str(s1), out=str(tmp_path / "s2"), **QUICK), log=lambda s: None)
    after2 = load_model(s2)[0].state_dict()
    moved = changed(after1, after2)
    assert moved and not any(is_stage1_param(k) for k in moved)
    meta = read_checkpoint(s2).meta
    assert meta["steps"] == 2 and np.isfinite(meta["val"]["epe"]) and meta["train_config"]["stage"] == 2


def test_joint_stage3_trains_every_parameter_on_the_sum_of_both_stage_losses(tmp_path: Path, init_ckpt: Path):
    start = load_model(init_ckpt)[0].state_dict()
    s3 = train(TrainConfig(stage=3, steps=2, init=str(init_ckpt), out=str(tmp_path / "s3"), **QUICK),
               log=lambda s: None)
    moved = changed(start, load_model(s3)[0].state_dict())
    assert any(is_stage1_param(k) for k in moved) and any(not is_stage1_param(k) for k in moved)
    assert np.isfinite(read_checkpoint(s3).meta["val"]["epe"])        # validated on the full-resolution output

    model = build_model("base").eval()
    sample = render_pair(2, 64, 96)
    left, right, disp, valid = to_tensors([sample], "cpu")
    with torch.no_grad():
        out = model(left, right, intermediates=True)
    one = stage1_loss(out, disp, valid, 4)[0].item()
    two = stage2_loss(out, disp, valid)[0].item()
    assert training_loss(1, out, disp, valid, 4, own_count).item() == pytest.approx(one)
    assert training_loss(2, out, disp, valid, 4, own_count).item() == pytest.approx(two)
    assert training_loss(3, out, disp, valid, 4, own_count).item() == pytest.approx(one + two)


def test_trainer_checkpoint_loads_into_the_matcher(tmp_path: Path, init_ckpt: Path):
    ckpt = train(TrainConfig(stage=1, steps=1, init=str(init_ckpt), out=str(tmp_path / "s1"), **QUICK),
                 log=lambda s: None)
    sample = render_pair(1, 64, 96)
    result = StereoMatcher(str(ckpt), backend="torch").predict(sample.left, sample.right)
    assert result.disparity.shape == (64, 96) and np.isfinite(result.disparity).all()


def test_ir_stage2_from_a_base_checkpoint_trains_the_ir_head(tmp_path: Path, init_ckpt: Path):
    ckpt = train(TrainConfig(stage=2, variant="ir", iters=2, steps=1, init=str(init_ckpt), out=str(tmp_path / "ir"),
                             **QUICK), log=lambda s: None)
    model, _ = load_model(ckpt)
    assert model.cfg.variant == "ir" and model.cfg.ir_head == "raft"
    ir_keys = {k for k in model.state_dict() if k.startswith("ir.")}
    assert changed(build_model("ir").state_dict(), model.state_dict()) & ir_keys


def test_readout_override_keeps_every_weight_and_twohot_trains(tmp_path: Path):
    torch.manual_seed(0)
    legacy = build_model("base", config=dataclasses.replace(build_model("base").cfg, readout="softargmax"))
    init = save_checkpoint(tmp_path / "legacy.pt", legacy)
    ckpt = train(TrainConfig(stage=3, steps=1, init=str(init), readout="subbin", cvc_target="twohot",
                             out=str(tmp_path / "sub"), **QUICK), log=lambda s: None)
    model, _ = load_model(ckpt)
    assert model.cfg.readout == "subbin" and model.cfg == dataclasses.replace(legacy.cfg, readout="subbin")
    assert read_checkpoint(ckpt).meta["train_config"]["cvc_target"] == "twohot"
    kept = train(TrainConfig(stage=3, steps=1, init=str(init), out=str(tmp_path / "kept"), **QUICK), log=lambda s: None)
    assert load_model(kept)[0].cfg.readout == "softargmax"        # no --readout: the checkpoint's own


def test_worker_processes_render_the_same_batches_as_the_trainer_thread(tmp_path: Path):
    from litematch_sdk.training.train import dataset_batches

    tex = tmp_path / "tex"
    tex.mkdir()
    save_image(tex / "a.png", (np.random.default_rng(0).random((40, 60, 3)) * 255).astype(np.uint8))
    cfg = TrainConfig(batch=2, crop=(64, 96), seed=4, textures=str(tex), scenes="curved,misalign")
    here = dataset_batches(cfg, start=3)
    there = dataset_batches(dataclasses.replace(cfg, workers=2), start=3)
    for _ in range(2):
        for a, b in zip(next(here), next(there)):
            assert np.array_equal(a.left, b.left) and np.array_equal(a.disp, b.disp)


def test_ir_grown_from_the_shipped_base_gets_the_raft_head_and_all_base_weights():
    # `--stage 2 --variant ir --init <base>`: the shipped base's config carries v3's IR fields (hidden
    # 16/32/64, ir_head "gated": its lineage predates the RAFT-sized head); the grown IR model takes today's.
    base, _ = load_model(Path(__file__).resolve().parents[1] / "weights_manifest/files/litematch-base-synth-v5.pt")
    assert base.cfg.ir_head == "gated" and base.cfg.ir_hidden_dims == (16, 32, 64)
    cfg = grown_config(base.cfg, "ir")
    assert (cfg.variant, cfg.ir_head, cfg.ir_hidden_dims) == ("ir", "raft", (128, 128, 128))
    ir = build_model("ir", config=cfg)
    missing = ir.load_state_dict(base.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("ir.") for k in missing)


def test_stage2_can_switch_e_corr_to_the_transformer_form(tmp_path: Path, init_ckpt: Path):
    # --e-corr transformer over a conv-E_corr base: everything but E_corr and Psi is kept
    start = load_model(init_ckpt)[0].state_dict()
    ckpt = train(TrainConfig(stage=2, steps=1, init=str(init_ckpt), e_corr="transformer", out=str(tmp_path / "t"),
                             **QUICK), log=lambda s: None)
    model, _ = load_model(ckpt)
    assert model.cfg.e_corr == "transformer" and model.cfg.ir_head == "raft"
    after = model.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in start.items() if is_stage1_param(k))
    assert {k for k in after if k not in start or start[k].shape != after[k].shape} <= \
        {k for k in after if k.startswith(("refine.corr.", "refine.psi."))}


def test_resume_continues_from_the_saved_step(tmp_path: Path, init_ckpt: Path):
    out = tmp_path / "s1"
    train(TrainConfig(stage=1, steps=2, init=str(init_ckpt), out=str(out), **QUICK), log=lambda s: None)
    logs: list[str] = []
    train(TrainConfig(stage=1, steps=3, init=str(init_ckpt), out=str(out), resume=str(out / "trainer_state.pt"),
                      **{**QUICK, "ckpt_every": 1}), log=logs.append)
    assert read_checkpoint(out / "last.pt").meta["steps"] == 3
    assert sum(s.startswith("val step") for s in logs) == 1          # exactly one new (the final) step


def test_textures_folder_feeds_the_generator_and_is_refused_for_real_data(tmp_path: Path, init_ckpt: Path):
    tex = tmp_path / "textures"
    tex.mkdir()
    rng = np.random.default_rng(0)
    save_image(tex / "photo.png", (rng.random((80, 120, 3)) * 255).astype(np.uint8))
    pool = TexturePool.from_dir(tex)
    plain, textured = render_pair(4, 64, 96), render_pair(4, 64, 96, textures=pool)
    assert np.array_equal(textured.left, render_pair(4, 64, 96, textures=pool).left)
    assert not np.array_equal(plain.left, textured.left)
    patch = pool.patch(rng, 200, 300)                                 # bigger than the photo: upscaled
    assert patch.shape == (200, 300, 3) and patch.dtype == np.float32 and 0 <= patch.min() <= patch.max() <= 1

    train(TrainConfig(stage=1, steps=1, init=str(init_ckpt), textures=str(tex), out=str(tmp_path / "s1"), **QUICK),
          log=lambda s: None)
    with pytest.raises(ValueError, match="--textures applies to --data synthetic only"):
        train(TrainConfig(stage=1, steps=1, data=f"kitti2015:{tmp_path}", textures=str(tex), out=str(tmp_path / "k"),
                          **QUICK), log=lambda s: None)
    with pytest.raises(ValueError, match="no images"):
        TexturePool.from_dir(tmp_path / "s1")


def test_cli_stage2_without_init_is_a_clear_error(tmp_path: Path):
    for stage in ("2", "3"):
        r = CliRunner().invoke(main, ["train", "--stage", stage, "--out", str(tmp_path / "x")])
        assert r.exit_code == 1 and f"stage {stage} needs trained weights to start from: pass --init CKPT" in r.output
    r = CliRunner().invoke(main, ["train", "--stage", "1", "--crop", "100x200"])
    assert r.exit_code == 2 and "multiples of 32" in r.output


def test_recorded_train_command_parses_back_to_the_same_config(tmp_path: Path):
    import shlex
    from dataclasses import asdict

    from litematch_sdk.cli.train_cmd import command
    from litematch_sdk.data.provenance import train_command

    tex = tmp_path / "tex"
    tex.mkdir()
    cfg = TrainConfig(stage=2, variant="ir", iters=4, textures=str(tex), init="runs/s1/last.pt", steps=100000,
                      minutes=45.0, batch=2, crop=(128, 256), lr=5e-4, seed=3, val_every=250, threads=1, out="runs/ir",
                      readout="subbin", cvc_target="twohot", scenes="curved,thin")
    argv = shlex.split(train_command(asdict(cfg)))
    assert argv[:2] == ["litematch", "train"]
    params = command.make_context("train", argv[2:]).params
    for key in ("stage", "variant", "iters", "textures", "init", "steps", "minutes", "batch", "lr", "seed",
                "val_every", "threads", "readout", "cvc_target", "scenes"):
        assert params[key] == getattr(cfg, key), key
    assert params["crop"] == "128x256" and params["out_dir"] == "runs/ir"


def test_copy_skimage_textures_names_the_missing_dependency(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import sys

    from litematch_sdk.data.textures import copy_skimage_textures

    monkeypatch.setitem(sys.modules, "skimage", None)
    monkeypatch.setitem(sys.modules, "skimage.data", None)
    with pytest.raises(ImportError, match="pip install scikit-image"):
        copy_skimage_textures(tmp_path / "tex")


def test_bf16_steps_lower_the_loss_and_keep_fp32_where_it_matters():
    # bf16 autocast of the forward pass; master weights, cost volumes and losses stay float32.
    # The tiny config: on a CPU without native bf16 (AVX2 only) the emulated bf16 backward of
    # the full base model took 10 minutes here; what is tested does not depend on the size.
    from helpers import TINY
    from litematch_sdk.core.config import LiteMatchConfig
    from litematch_sdk.training.train import autocast, to_float32, to_tensors

    torch.manual_seed(0)
    # soft-argmax, what a volume trained from scratch uses (the sub-bin arg-max's L1 reaches 3 bins)
    model = build_model("base", config=LiteMatchConfig(variant="base", readout="softargmax", **TINY)).train()
    left, right, disp, valid = to_tensors([render_pair(7, 64, 96)], "cpu")
    opt = torch.optim.AdamW([p for n, p in model.named_parameters() if is_stage1_param(n)], lr=1e-2)
    losses = []
    for _ in range(6):
        with autocast("bf16", "cpu"):
            out = model(left, right, intermediates=True, stage=1)
        assert out["C0"].dtype == out["C2"].dtype == out["D2"].dtype == torch.float32
        loss, _ = stage1_loss(to_float32(out), disp, valid, model.cfg.downsample)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert np.isfinite(losses).all() and losses[-1] < 0.9 * losses[0], losses


def test_precision_auto_follows_the_cpu_and_unknown_is_refused(monkeypatch: pytest.MonkeyPatch):
    import litematch_sdk.training.train as train_mod

    monkeypatch.setattr(train_mod, "cpu_has_native_bf16", lambda: True)
    assert train_mod.resolve_precision("auto", "cpu") == "bf16"
    monkeypatch.setattr(train_mod, "cpu_has_native_bf16", lambda: False)
    assert train_mod.resolve_precision("auto", "cpu") == "f32"
    assert train_mod.resolve_precision("fp32", "cpu") == "f32"                   # the other spelling, accepted
    assert train_mod.resolve_precision("bf16", "cpu") == "bf16"
    with pytest.raises(ValueError, match="unknown precision 'fp8'"):
        train_mod.resolve_precision("fp8", "cpu")


def test_cli_minutes_alone_is_not_capped_by_the_default_step_count(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    import litematch_sdk.training.train as train_mod

    seen = {}
    monkeypatch.setattr(train_mod, "train", lambda cfg, log: seen.setdefault("cfg", cfg) and tmp_path / "last.pt")
    for args, steps in ((["--minutes", "5"], 10 ** 12), ([], 1000), (["--minutes", "5", "--steps", "7"], 7)):
        seen.clear()
        result = CliRunner().invoke(main, ["train", "--stage", "1", "--out", str(tmp_path), *args])
        assert result.exit_code == 0, result.output
        assert seen["cfg"].steps == steps


def test_prefetch_raises_what_the_renderer_raised_instead_of_hanging():
    from litematch_sdk.training.train import prefetch

    def batches():
        yield [1]
        raise ValueError("corrupt pair 7")

    it = prefetch(batches())
    assert next(it) == [1]
    with pytest.raises(ValueError, match="corrupt pair 7"):
        next(it)


def test_folder_data_fine_tunes_on_three_pairs_and_evaluates_on_them(tmp_path: Path, init_ckpt: Path):
    """A user's own three pairs (left/, right/, disp/): train validates on the held-out one and says so,
    logs steps/s and an ETA from the first step, and eval reports on the same folder."""
    import json

    from litematch_sdk.io import write_pfm

    data = tmp_path / "mine"
    for i in range(3):
        s = render_pair(100 + i, 64, 96)
        save_image(data / "left" / f"p{i}_left.png", s.left)
        save_image(data / "right" / f"p{i}_right.png", s.right)
        (data / "disp").mkdir(exist_ok=True)
        write_pfm(data / "disp" / f"p{i}.pfm", np.where(s.valid, s.disp, np.inf))
    out = tmp_path / "run"
    r = CliRunner().invoke(main, ["train", "--stage", "3", "--init", str(init_ckpt), "--data", f"folder:{data}",
                                  "--steps", "2", "--batch", "1", "--crop", "64x96", "--val-every", "2",
                                  "--log-every", "1", "--threads", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert f"validation: 1 pair(s) of folder:{data} (held out of --data's 3" in r.output and "p2" in r.output
    steps = [line for line in r.output.splitlines() if line.startswith("step ")]
    assert len(steps) == 2 and all("steps/s ETA " in line for line in steps)
    meta = read_checkpoint(out / "last.pt").meta
    assert meta["steps"] == 2 and set(meta["val"]) == {"epe", "d1"}
    assert meta["train_config"]["data"] == f"folder:{data}" and meta["train_config"]["val_data"] is None

    report = tmp_path / "eval.json"
    r = CliRunner().invoke(main, ["eval", "--data", f"folder:{data}", "--model", str(out / "last.pt"),
                                  "--backend", "torch", "--json", str(report)])
    assert r.exit_code == 0, r.output
    result = json.loads(report.read_text())
    assert result["dataset"] == "folder" and result["pairs"] == 3
    assert [im["name"] for im in result["results"]["model"]["images"]] == ["p0", "p1", "p2"]

    (data / "disp" / "p1.pfm").unlink()                     # checked before any model loads
    r = CliRunner().invoke(main, ["train", "--stage", "1", "--data", f"folder:{data}", "--out", str(out)])
    assert r.exit_code == 1 and "--data: no ground truth" in r.output and "p1" in r.output
    r = CliRunner().invoke(main, ["train", "--stage", "1", "--data", "folder", "--out", str(out)])
    assert r.exit_code == 1 and "give 'synthetic' or NAME:PATH" in r.output
