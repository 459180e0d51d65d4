"""The two-stage trainer of section 3.4 and supplement S3.

Stage 1 trains the dual encoder and the cost-volume refinement with L_stage1 (CVC + Smooth-L1 on
D0, D2). Stage 2 freezes every stage-1 parameter and trains the refinement module (and the IR
head for ``ir``) with L_stage2. Stage 3 is supplement S3's optional joint fine-tune: "few low-LR
steps from (theta*, phi*)" on L_stage1 + L_stage2 with every parameter free, so the full-resolution
loss reaches the cost volume. AdamW with a OneCycle schedule, as in the paper. Under torchrun
the same loop runs on every rank (`train_ddp`); --batch is then the global batch.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections import defaultdict
from dataclasses import asdict
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch

from ..core.config import LiteMatchConfig, variant_config
from ..core.hardware import cpu_has_native_bf16
from ..core.precision import ALIASES as PRECISION_ALIASES
from ..data import provenance
from ..data.sample import StereoSample
from ..model import STAGE1_MODULES, LiteMatch, build_model
from ..model.fullres_refinement import CONFIDENT_WITHIN_PX
from .batches import dataset_batches, prefetch, to_tensors
from .losses import fullres_loss, stage1_loss, stage2_loss
from .run_config import FULLRES_STAGE, JOINT_STAGE, PRECISIONS, TrainConfig
from .schedules import lr_multiplier
from .train_ddp import Job, joined
from .training_data import progress_line, validation_set
from .trunk_pool import TrunkPool, stage_outputs


def forward_stage(stage: int) -> int:
    """The model's forward `stage` a trainer stage runs: the joint stage runs the whole model, as stage 2."""
    return 1 if stage == 1 else 2


def grown_config(start: LiteMatchConfig, variant: str, e_corr: str | None = None,
                 readout: str | None = None, fullres: str | None = None) -> LiteMatchConfig:
    """The config of a `variant` model grown from a checkpoint's config `start`: its fields, except
    the IR head's (``ir_*``, today's defaults when the variant changes: base -> ir gets a new
    RAFT-sized head, trained from scratch), when `e_corr` is given, E_corr's (that form's), and
    when `readout` is given, the read-out (which changes no weight), and when `fullres` is given,
    the full-resolution stage's form (a new one trains from scratch)."""
    fresh = variant_config(variant, e_corr=e_corr or "conv")
    renewed = {"variant"} | ({f for f in fresh.to_dict() if f.startswith("ir_")} if variant != start.variant else set())
    if e_corr is not None and e_corr != start.e_corr:
        renewed |= {"e_corr", "corr_cost_dims", "corr_disp_dims", "corr_feat_dim", "corr_dim", "corr_level_dims"}
    if fullres is not None and fullres != start.fullres:
        renewed |= {"fullres", "fullres_radius", "fullres_dims"}
        fresh = dataclasses.replace(fresh, fullres=fullres)
    if readout is not None:
        renewed.add("readout")
        fresh = dataclasses.replace(fresh, readout=readout)
    kept = {f.name: getattr(start, f.name) for f in dataclasses.fields(start) if f.name not in renewed}
    return dataclasses.replace(fresh, **kept)


def grow(model: LiteMatch, cfg: LiteMatchConfig) -> LiteMatch:
    """A model of `cfg` holding every weight of `model` that fits; only a new IR head, E_corr and
    Psi (whose input width follows E_corr's form) and a new full-resolution stage may start fresh."""
    new = build_model(cfg.variant, config=cfg)
    want = new.state_dict()
    fits = {k: v for k, v in model.state_dict().items() if k in want and want[k].shape == v.shape}
    missing = new.load_state_dict(fits, strict=False).missing_keys
    may = ("ir.", "fullres.") + (("refine.corr.", "refine.psi.") if cfg.e_corr != model.cfg.e_corr else ())
    if any(not k.startswith(may) for k in missing):
        raise ValueError(f"cannot initialise {cfg.variant} from this checkpoint: missing {missing[:5]}")
    return new


def resolve_precision(precision: str, device: str) -> str:
    """'auto' -> 'bf16' on CUDA with bf16 support or a CPU with AMX/AVX512-BF16, else 'f32'."""
    precision = PRECISION_ALIASES.get(precision, precision)
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; choose one of {', '.join(PRECISIONS)}")
    if precision != "auto":
        return precision
    if device.startswith("cuda"):
        return "bf16" if torch.cuda.is_bf16_supported() else "f32"
    return "bf16" if cpu_has_native_bf16() else "f32"


def autocast(precision: str, device: str) -> contextlib.AbstractContextManager:
    """bf16 autocast of the forward pass (master weights, losses, softmax and CVC stay float32)."""
    if precision == "bf16":
        return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def to_float32(outputs: dict) -> dict:
    """The model's outputs as float32 for the losses (lists of tensors included)."""
    return {k: [t.float() for t in v] if isinstance(v, list) else v.float() for k, v in outputs.items()}


def one_cycle(progress: float, pct_start: float = 0.05, floor: float = 0.02) -> float:
    """OneCycle-shaped multiplier of the peak LR: linear warm-up, then linear decay to `floor`."""
    if progress < pct_start:
        return floor + (1 - floor) * progress / pct_start
    return max(floor, 1 - (1 - floor) * (progress - pct_start) / (1 - pct_start))


def is_stage1_param(name: str) -> bool:
    return name.split(".", 1)[0] in STAGE1_MODULES


def trainable_parameters(model: LiteMatch, stage: int) -> list[torch.nn.Parameter]:
    """Stage 1: encoders + cost refinement. Stage 2: everything else; stage-1 params frozen. Stage 3: all.
    Stage 4: the full-resolution stage only."""
    if stage == FULLRES_STAGE and model.fullres is None:
        raise ValueError("stage 4 trains the full-resolution stage, which this model lacks: add --fullres local")
    params = []
    for name, p in model.named_parameters():
        if stage == FULLRES_STAGE:
            train = name.startswith("fullres.")
        else:
            train = stage == JOINT_STAGE or is_stage1_param(name) == (stage == 1)
        p.requires_grad_(train)
        if train:
            params.append(p)
    return params


@torch.no_grad()
def validate(model: LiteMatch, pairs: list[StereoSample], stage: int, device: str) -> dict[str, float]:
    """EPE and D1 (>3 px and >5 %) on the held-out pairs, full resolution; stage 1 scores D2 upsampled."""
    stage = forward_stage(stage)
    model.eval()
    errs, d1s = [], []
    for s in pairs:
        left, right, disp, valid = to_tensors([s], device)
        out = model(left, right, intermediates=True, stage=stage)
        pred = out["D2"] * model.cfg.downsample if stage == 1 else out["disparity"]
        if stage == 1:
            pred = torch.nn.functional.interpolate(pred, size=disp.shape[-2:], mode="bilinear", align_corners=False)
        e = (pred[:, 0] - disp).abs()[valid]
        errs.append(e.mean().item())
        d1s.append(((e > 3) & (e > 0.05 * disp[valid])).float().mean().item())
    model.train()
    return {"epe": float(np.mean(errs)), "d1": float(np.mean(d1s))}


def training_loss(stage: int, outputs: dict, disp: torch.Tensor, valid: torch.Tensor, factor: int,
                  denominator: Callable[[torch.Tensor], torch.Tensor], cvc_target: str = "onehot",
                  dense_c2: float = 0.0) -> torch.Tensor:
    """L_stage1 (stage 1), L_stage2 (stage 2), or their sum (the joint stage 3 of supplement S3); with
    a full-resolution stage, its loss is added in stages 2-4 (stage 4 has it alone)."""
    loss = torch.zeros((), device=disp.device)
    if stage in (1, JOINT_STAGE):
        loss = loss + stage1_loss(outputs, disp, valid, factor, denominator=denominator, cvc_target=cvc_target,
                                  dense_c2=dense_c2)[0]
    if stage in (2, JOINT_STAGE):
        loss = loss + stage2_loss(outputs, disp, valid, denominator=denominator)[0]
    if stage != 1 and "conf_logit" in outputs:
        loss = loss + fullres_loss(outputs, disp, valid, CONFIDENT_WITHIN_PX, denominator=denominator)[0]
    return loss


def replay_pool(cfg: TrainConfig, model: LiteMatch, batches: Iterator, world: int) -> TrunkPool | None:
    """Stage 4 with `cfg.replay` > 1: the pool of trunk outputs it replays (one process only); else None."""
    if cfg.replay == 1:
        return None
    if cfg.stage != FULLRES_STAGE:
        raise ValueError(f"--replay applies to stage {FULLRES_STAGE} (its trunk is frozen), not stage {cfg.stage}")
    if world > 1:
        raise ValueError("--replay runs in one process; under torchrun train stage 4 with --replay 1")
    return TrunkPool(model, batches, cfg.pool, cfg.replay, cfg.seed, cfg.iters)


def _lap(phase: dict, name: str, tick: float) -> float:
    now = time.perf_counter()
    phase[name] += now - tick
    return now


def save_trainer_state(path: Path, model, opt, step: int, elapsed: float, cfg: TrainConfig, world: int = 1) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step, "elapsed": elapsed,
                "world": world, "train_config": json.dumps(asdict(cfg))}, tmp)
    tmp.replace(path)


def train(cfg: TrainConfig, log: Callable[[str], None] = print) -> Path:
    """Run one stage; writes `<out>/last.pt` (a LiteMatch checkpoint) and `<out>/trainer_state.pt`.

    Under torchrun every rank runs this (`train_ddp`); rank 0 alone logs and writes."""
    with joined(cfg.device, cfg.ddp_timeout) as job:
        return _train(cfg, log if job.main else (lambda s: None), job)


def _starting_model(cfg: TrainConfig) -> tuple[LiteMatch, dict | None]:
    """The model a run starts from (--init grown to the asked config, or a fresh one for stage 1) and
    the --init checkpoint's metadata (its provenance is nested in the run's)."""
    from ..weights import load_model, read_checkpoint

    if cfg.init:
        model, init_info = load_model(cfg.init)
        init_meta = read_checkpoint(init_info.path).meta if init_info.path else None
        target = grown_config(model.cfg, cfg.variant, cfg.e_corr, cfg.readout, cfg.fullres)
        return (grow(model, target) if target != model.cfg else model), init_meta
    if cfg.stage != 1:
        raise ValueError(f"stage {cfg.stage} needs trained weights to start from: pass --init CKPT")
    # from scratch the soft-argmax's dense gradient trains the volume; the sub-bin arg-max's reaches
    # three bins (docs/architecture.md item 18): switch with --readout subbin once it is trained
    fresh = variant_config(cfg.variant, e_corr=cfg.e_corr or "conv")
    return build_model(cfg.variant, config=dataclasses.replace(fresh, readout=cfg.readout or "softargmax",
                                                               fullres=cfg.fullres or "none")), None


def _resumed(cfg: TrainConfig, model: LiteMatch, opt: torch.optim.Optimizer, job: Job,
             log: Callable[[str], None]) -> tuple[int, float]:
    """(step, seconds already trained): from --resume's trainer state, else (0, 0)."""
    if not cfg.resume:
        return 0, 0.0
    state = torch.load(cfg.resume, map_location=job.device, weights_only=True)
    if (saved := int(state.get("world", 1))) != job.world:
        raise ValueError(f"{cfg.resume} was saved by a run on {saved} rank(s), this one has {job.world}: resume "
                         f"on {saved} (torchrun --nnodes x --nproc-per-node = {saved}), or start a new run from "
                         f"its weights with --init {Path(cfg.resume).parent / 'last.pt'}")
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["opt"])
    log(f"resumed at step {int(state['step'])}")
    return int(state["step"]), float(state["elapsed"])


def _frozen(model: LiteMatch, stage: int) -> dict[str, torch.Tensor]:
    """Copies of what `stage` must not change (stage 2: stage 1's parameters; stage 4: all but the
    full-resolution stage's), checked at the end of the run."""
    if stage not in (2, FULLRES_STAGE):
        return {}
    keep = is_stage1_param if stage == 2 else (lambda k: not k.startswith("fullres."))
    return {k: v.detach().clone() for k, v in model.state_dict().items() if keep(k)}


class _Run:
    """One training run's loop state: the schedule's clock, the step, the loss EMA and the logging."""

    def __init__(self, cfg: TrainConfig, job: Job, model: LiteMatch, opt: torch.optim.Optimizer,
                 params: list[torch.nn.Parameter], step: int, elapsed_before: float, init_meta: dict | None,
                 log: Callable[[str], None]):
        self.cfg, self.job, self.model, self.opt, self.params, self.log = cfg, job, model, opt, params, log
        self.net = job.wrap(model)               # DDP under torchrun (after freezing: it syncs trainable params)
        self.step, self.elapsed_before = step, elapsed_before
        self.share = job.share(cfg.batch)
        self.batches = prefetch(dataset_batches(cfg, step, self.share))
        self.pool = replay_pool(cfg, model, (to_tensors(b, job.device) for b in self.batches), job.world)
        self.precision = resolve_precision(cfg.precision, job.device)
        self.t0, self.ema, self.wall = time.time(), None, 0.0   # wall: this run's seconds by rank 0's clock
        self.phase: defaultdict[str, float] = defaultdict(float)  # seconds per step phase since the last log line
        self.val: list[StereoSample] = []       # rendered at the first validation (rank 0 only)
        threads = torch.get_num_threads()
        self.prov = job.provenance(provenance.record(asdict(cfg), step, provenance.hardware(job.device, threads),
                                                     init_meta)) if job.main else {}
        self.first = self.logged = step
        self.start_done = self.progress()

    def progress(self) -> float:
        if self.cfg.minutes:
            return (self.elapsed_before + self.wall) / (60 * self.cfg.minutes)
        return self.step / self.cfg.steps

    def running(self) -> bool:
        return self.step < self.cfg.steps and self.progress() < 1

    def outputs(self) -> tuple[dict, torch.Tensor, torch.Tensor]:
        """This step's model outputs, ground truth and valid mask (from the trunk pool in stage 4 with --replay)."""
        tick = time.perf_counter()
        if self.pool is not None:
            entry = self.pool.next()
            _lap(self.phase, "data+trunk", tick)
            return stage_outputs(self.model, entry, lambda: autocast(self.precision, self.job.device)), *entry[2:4]
        left, right, disp, valid = to_tensors(next(self.batches), self.job.device)
        _lap(self.phase, "data", tick)
        with autocast(self.precision, self.job.device):
            out = self.net(left, right, iters=self.cfg.iters, intermediates=True, stage=forward_stage(self.cfg.stage))
        return out, disp, valid

    def train_step(self) -> None:
        cfg = self.cfg
        for group in self.opt.param_groups:
            group["lr"] = cfg.lr * lr_multiplier(cfg.schedule, self.progress(), ours=one_cycle)
        outputs, disp, valid = self.outputs()
        tick = time.perf_counter()
        loss = training_loss(cfg.stage, to_float32(outputs), disp, valid, self.model.cfg.downsample, self.job.count,
                             cfg.cvc_target, cfg.dense_c2)
        tick = _lap(self.phase, "forward", tick)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        tick = _lap(self.phase, "backward", tick)
        torch.nn.utils.clip_grad_norm_(self.params, 1.0)
        self.opt.step()
        _lap(self.phase, "optimiser", tick)
        self.step += 1
        if cfg.minutes:
            self.wall = self.job.agree(time.time() - self.t0)
        value = self.job.mean(loss)              # the global-batch loss
        self.ema = value if self.ema is None else 0.95 * self.ema + 0.05 * value

    def report(self) -> None:
        """A progress line every --log-every steps (and after the first)."""
        if self.step % self.cfg.log_every and self.step != self.first + 1:
            return
        done, ran = self.progress(), time.time() - self.t0
        rate = (self.step - self.first) / max(ran, 1e-9)
        eta = ran * (1 - done) / (done - self.start_done) if done > self.start_done else float("inf")
        self.log(progress_line(self.step, self.ema, self.opt.param_groups[0]["lr"], done, rate, eta, self.phase,
                               self.step - self.logged))
        self.phase.clear()
        self.logged = self.step

    def checkpoint(self) -> None:
        """Rank 0, every --val-every steps and at the end: validate, write last.pt and trainer_state.pt."""
        cfg, step = self.cfg, self.step
        last = not self.running()
        if not self.job.main or (step % cfg.ckpt_every and not last):
            return
        from ..weights import save_checkpoint

        meta = {"stage": cfg.stage, "steps": step, "train_config": asdict(cfg),
                "provenance": {**self.prov, "steps": step}}
        if step % cfg.val_every == 0 or last:
            self.val = self.val or validation_set(cfg.data, cfg.val_data, cfg.val_pairs, cfg.crop, self.log)
            meta["val"] = validate(self.model, self.val, cfg.stage, self.job.device)
            self.log(f"val step {step}: EPE {meta['val']['epe']:.3f} px, D1 {100 * meta['val']['d1']:.2f}%")
        out = Path(cfg.out)
        save_checkpoint(out / "last.pt", self.model, meta=meta)
        save_trainer_state(out / "trainer_state.pt", self.model, self.opt, step,
                           self.elapsed_before + time.time() - self.t0, cfg, self.job.world)


def _train(cfg: TrainConfig, log: Callable[[str], None], job: Job) -> Path:
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    if job.main:
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
    model, init_meta = _starting_model(cfg)
    model.to(job.device, memory_format=torch.channels_last).train()
    params = trainable_parameters(model, cfg.stage)
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=1e-5)
    step, elapsed_before = _resumed(cfg, model, opt, job, log)
    frozen = _frozen(model, cfg.stage)
    run = _Run(cfg, job, model, opt, params, step, elapsed_before, init_meta, log)
    ranks = f", {job.world} ranks x {len(run.share)} pairs of the global batch {cfg.batch}" if job.world > 1 else ""
    log(f"precision {run.precision}, {torch.get_num_threads()} threads, device {job.device}{ranks}")
    while run.running():
        run.train_step()
        run.report()
        run.checkpoint()
    for k, v in frozen.items():
        if not torch.equal(v, model.state_dict()[k]):
            raise RuntimeError(f"frozen parameter {k} changed during stage {cfg.stage}")
    return Path(cfg.out) / "last.pt"
