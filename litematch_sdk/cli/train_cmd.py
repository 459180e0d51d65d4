"""`litematch train`: the two-stage trainer (section 3.4); under torchrun, one DDP rank of it."""
from __future__ import annotations

from typing import Any

import click

from ..core import config
from ..training.schedules import SCHEDULES
from .common import precision_option
from .option_groups import folded


def _crop(value: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected HxW such as 128x256, got {value!r}") from None
    if min(h, w) < config.MIN_SIDE or h % config.PAD_MULTIPLE or w % config.PAD_MULTIPLE:
        raise click.BadParameter(f"crop sides must be multiples of {config.PAD_MULTIPLE} of at least "
                                 f"{config.MIN_SIDE} px, such as 128x256; got {value}")
    return h, w


def _scenes(ctx: click.Context, param: click.Parameter, value: str) -> str:
    from ..data.scenes import SceneSpec

    try:
        return str(SceneSpec.parse(value))
    except ValueError as e:
        raise click.BadParameter(str(e)) from None


def _check_resume(path: str | None) -> None:
    """Read a --resume file safely up front, so pickled code or a damaged file is a clear message."""
    if path is None:
        return
    from pathlib import Path

    from ..weights.checkpoint import safe_torch_load

    if not Path(path).is_file():
        raise click.ClickException(f"--resume {path}: file not found; give the trainer_state.pt of an earlier run")
    try:
        state = safe_torch_load(Path(path), "a trainer state")
    except ValueError as e:
        raise click.ClickException(str(e)) from None
    if not isinstance(state, dict) or not {"model", "opt", "step"} <= set(state):
        raise click.ClickException(f"--resume {path} is not a trainer state (it lacks model, opt and step); give "
                                   "the trainer_state.pt that `litematch train` writes next to last.pt")


def _check_data(data: str, val_data: str | None) -> None:
    """Open --data and --val-data datasets up front (every file of a folder checked), before a model loads."""
    from ..training.training_data import open_training_data

    for option, spec in (("--data", data), ("--val-data", val_data)):
        if spec is None or spec == "synthetic":
            continue
        try:
            open_training_data(spec)
        except ValueError as e:
            raise click.ClickException(f"{option}: {e}") from None


def _data_fields(data: str, val_data: str | None, textures: str | None, scenes: str, crop: str,
                 workers: int) -> dict[str, Any]:
    _check_data(data, val_data)
    return {"data": data, "val_data": val_data, "textures": textures, "scenes": scenes, "crop": _crop(crop),
            "workers": workers}


#: What the run trains on: the data, its validation, the synthetic generator's options and the crop.
data_options = folded("data_fields", [
    click.option("--data", default="synthetic", show_default=True,
                  help="'synthetic' (procedural pairs) or NAME:PATH: folder:PATH (your own left/ right/ disp/ pairs), "
                       "sceneflow, kitti2012, kitti2015, middlebury, eth3d, drivingstereo (docs/training.md)."),
    click.option("--val-data", default=None,
                  help="What validation scores: 'synthetic' or NAME:PATH. [default: a held-out tenth (at least one "
                       "pair) of a --data dataset, the procedural held-out set for --data synthetic]"),
    click.option("--textures", type=click.Path(exists=True, file_okay=False), default=None,
                  help="Folder of photographs: some synthetic surfaces get patches of them "
                       "(never use images you evaluate on)."),
    click.option("--scenes", default="planar", show_default=True, callback=_scenes,
                  help="Synthetic scene features, each opt-in (comma list): curved (curved surfaces), crowd (tens "
                       "of occluding objects), thin (wires, spokes, slats, fences), jumps (foreground far in front), "
                       "flat (textureless), repeat (periodic textures), misalign (+-0.5 px vertical), blur (unequal "
                       "blur and exposure), scale (RAFT-Stereo-style resize and stretch); presets: planar (none), "
                       "geometry (the first six), camera (the last three), all."),
    click.option("--crop", default="128x256", show_default=True, help="Training crop HxW (multiples of 32)."),
    click.option("--workers", type=click.IntRange(0), default=0, show_default=True,
                  help="Processes rendering synthetic pairs ahead of the trainer (for a GPU); 0: one thread of this "
                       "process."),
], _data_fields)
#: How the cost volumes are read out and supervised.
volume_options = folded("volume_fields", [
    click.option("--readout", type=click.Choice(config.READOUTS), default=None,
                  help="How D0/D2 are read out of the cost volumes: subbin (arg-max + parabola, the SDK's default) or "
                       "softargmax (the v3 starters'); default: the --init checkpoint's, and softargmax from scratch "
                       "(its dense gradient trains a new volume; switch to subbin when fine-tuning)."),
    click.option("--cvc-target", type=click.Choice(config.CVC_TARGETS), default="onehot", show_default=True,
                  help="CVC loss target: the paper's one-hot of the quantised bin, or a two-hot at the two bins around "
                       "the ground truth (sub-bin exact)."),
    click.option("--dense-c2", type=click.FloatRange(min=0), default=0.0, show_default=True,
                  help="Weight of a dense soft-argmax Smooth-L1 on C2 beside the sub-bin one (stages 1 and 3): holds "
                       "the whole refined volume, which a long joint run at a sustained LR otherwise lets drift."),
], dict)
#: The model grown from --init: IR iterations, E_corr's form, the full-resolution stage.
model_options = folded("model_fields", [
    click.option("--iters", type=click.IntRange(1, config.MAX_IR_ITERS), default=None,
                  help="IR iterations during training."),
    click.option("--e-corr", "e_corr", type=click.Choice(config.E_CORR_FORMS), default=None,
                  help="E_corr's form for a model grown from --init: 'transformer' is the figure's (E_corr "
                       "and Psi then train from scratch); default: the checkpoint's."),
    click.option("--fullres", type=click.Choice(config.FULLRES_FORMS), default=None,
                  help="The full-resolution refinement stage after the upsampling (ours, beyond the paper): 'local' "
                       "adds it to --init's model (trained from scratch: --stage 4 first), 'none' drops it; default: "
                       "the checkpoint's."),
], dict)


@click.command("train")
@click.option("--stage", type=click.IntRange(1, 4), required=True,
              help="1: encoders + cost volume; 2: refinement (stage 1 frozen); 3: joint fine-tune of a trained "
                   "model, every parameter, L_stage1 + L_stage2 (supplement S3; use a low --lr); 4: the "
                   "full-resolution stage alone (ours; every other parameter frozen).")
@click.option("--variant", type=click.Choice(config.VARIANTS), default="base", show_default=True)
@data_options
@click.option("--steps", type=click.IntRange(1), default=None,
              help="Steps to train. [default: 1000, or unbounded with --minutes]")
@click.option("--batch", type=click.IntRange(1), default=2, show_default=True,
              help="Pairs per optimiser step; under torchrun the global batch, split evenly over the ranks.")
@click.option("--lr", type=float, default=2e-4, show_default=True, help="OneCycle peak learning rate (paper: 2e-4).")
@click.option("--out", "out_dir", default="runs/train", show_default=True, help="Output folder for checkpoints.")
@click.option("--init", "init", default=None, help="Checkpoint to start from (required for stages 2 and 3).")
@click.option("--resume", default=None, help="A trainer_state.pt to continue an interrupted run.")
@model_options
@volume_options
@click.option("--replay", type=click.IntRange(1), default=1, show_default=True,
              help="Stage 4: train on a pool of 32 batches with their frozen trunk's outputs, rendering one "
                   "fresh batch every REPLAY steps (the trunk's forward pass is most of a stage-4 step).")
@click.option("--device", default="cpu", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--val-every", type=click.IntRange(1), default=250, show_default=True)
@click.option("--log-every", type=click.IntRange(1), default=20, show_default=True,
              help="Steps between progress lines (loss, steps/s, ETA); the first step is always logged.")
@click.option("--threads", type=click.IntRange(1), default=None)
@click.option("--minutes", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Wall-clock budget: the LR schedule runs on elapsed time and training stops when it is spent.")
@precision_option("bf16 autocast of the forward pass (f32 master weights and losses; fp32 is accepted for f32); "
                  "auto: bf16 where the CPU (AMX/AVX512-BF16) or CUDA device runs it natively.",
                  choices=("auto", "bf16", "f32"))
@click.option("--ddp-timeout", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Under torchrun: seconds a rank waits for the others in a collective before the job fails "
                   "(a rank that died or stalled); default torch's 30 minutes.")
@click.option("--schedule", type=click.Choice(SCHEDULES), default="ours", show_default=True,
              help="LR schedule: ours (OneCycle, 5% warm-up, linear decay to a 2% floor; for short CPU runs) or paper "
                   "(Selective-IGEV's OneCycle: 1% warm-up from LR/25, linear decay to LR/250000; for the paper's "
                   "200k-step GPU runs).")
def command(stage, variant, data_fields, steps, batch, lr, out_dir, init, resume, model_fields, volume_fields,
            replay, device, seed, val_every, log_every, threads, minutes, precision, ddp_timeout, schedule):
    """Train LiteMatch on procedural data or a dataset you point at.

    \b
    litematch train --stage 1 --variant base --steps 5000 --out runs/stage1
    litematch train --stage 2 --variant base --init runs/stage1/last.pt --out runs/base
    litematch train --stage 2 --variant ir --iters 4 --init runs/base/last.pt --out runs/ir
    litematch train --stage 3 --variant base --init runs/base/last.pt --lr 1e-4 --out runs/joint
    litematch train --stage 4 --init runs/base/last.pt --fullres local --lr 1e-3 --out runs/fullres
    litematch train --stage 3 --init base --data folder:my_pairs --lr 2e-5 --steps 200 --out runs/mine
    torchrun --nproc-per-node 4 -m litematch_sdk.cli train --stage 1 --batch 8 --device cuda --out runs/stage1
    """
    from ..training.train import TrainConfig, train
    from ..training.train_ddp import RankFailure, ranks_from_env

    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise click.ClickException("--device cuda asked for, but torch sees no CUDA device; use --device cpu")
    _check_resume(resume)
    if steps is None:
        steps = 10 ** 12 if minutes else 1000      # a wall-clock budget alone decides when to stop
    cfg = TrainConfig(stage=stage, variant=variant, **data_fields, **model_fields, **volume_fields, steps=steps,
                      batch=batch, lr=lr, out=out_dir, init=init, resume=resume, device=device, seed=seed,
                      replay=replay, val_every=val_every, ckpt_every=val_every, log_every=log_every, threads=threads,
                      minutes=minutes, precision=precision, schedule=schedule,
                      **({"ddp_timeout": ddp_timeout} if ddp_timeout else {}))
    try:
        path = train(cfg, log=lambda s: click.echo(s, err=True))
    except (ValueError, FileNotFoundError, RankFailure) as e:
        raise click.ClickException(str(e)) from None
    if ranks_from_env().rank == 0:
        click.echo(f"wrote {path}")
