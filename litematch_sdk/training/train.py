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
import queue
import threading
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np
import torch

from ..core.config import LiteMatchConfig, variant_config
from ..core.hardware import cpu_has_native_bf16
from ..core.precision import ALIASES as PRECISION_ALIASES
from ..data import provenance
from ..data.sample import StereoSample
from ..data.scenes import SceneSpec
from ..data.synthetic import render_pair
from ..data.textures import TexturePool
from ..model import STAGE1_MODULES, LiteMatch, build_model
from ..model.fullres_refinement import CONFIDENT_WITHIN_PX
from .losses import fullres_loss, stage1_loss, stage2_loss
from .schedules import lr_multiplier
from .train_ddp import DEFAULT_TIMEOUT_S, Job, joined
from .training_data import held_out, open_training_data, progress_line, validation_set
from .trunk_pool import TrunkPool, stage_outputs


@dataclass
class TrainConfig:
    stage: int = 1                   # 1, 2, or 3 (JOINT_STAGE)
    variant: str = "base"
    data: str = "synthetic"
    textures: str | None = None      # folder of photographs for natural-image textures (synthetic data)
    scenes: str = "planar"           # synthetic scene features (data.scenes.SceneSpec spelling)
    steps: int = 1000
    batch: int = 2
    crop: tuple[int, int] = (128, 256)
    lr: float = 2e-4
    out: str = "runs/train"
    init: str | None = None          # checkpoint to start from (stage 2 needs the stage-1 weights)
    resume: str | None = None        # a trainer_state.pt to continue from
    device: str = "cpu"
    seed: int = 0
    iters: int | None = None         # IR iterations during training
    e_corr: str | None = None        # switch an --init checkpoint's E_corr ("conv" | "transformer"); trained afresh
    fullres: str | None = None       # add (or drop) the full-resolution stage on an --init checkpoint (FULLRES_FORMS)
    dense_c2: float = 0.0            # weight of the dense soft-argmax L1 on C2 beside the sub-bin one (stages 1, 3)
    replay: int = 1                  # stage 4: steps per fresh batch from a pool of trunk outputs (trunk_pool)
    pool: int = 32                   # stage 4 with replay > 1: batches kept in that pool
    val_every: int = 250
    ckpt_every: int = 250
    val_pairs: int = 8
    val_data: str | None = None      # "synthetic" or NAME:PATH; None: a held-out split of a dataset, procedural pairs
    log_every: int = 20              # steps between progress lines (steps/s, ETA)
    threads: int | None = None
    minutes: float | None = None     # wall-clock budget; the schedule then runs on elapsed time
    precision: str = "auto"          # bf16 | f32 (fp32) | auto (bf16 where the device runs it natively)
    readout: str | None = None       # config.READOUTS; None: the --init checkpoint's (new models: the default)
    cvc_target: str = "onehot"       # losses.CVC_TARGETS: the paper's one-hot or the sub-bin two-hot
    workers: int = 0                 # processes rendering synthetic pairs (0: a thread of this process)
    ddp_timeout: float = DEFAULT_TIMEOUT_S   # under torchrun: seconds a collective waits for the other ranks
    schedule: str = "ours"           # schedules.SCHEDULES: our OneCycle (one_cycle) or Selective-IGEV's (paper)


PRECISIONS = ("auto", "bf16", "f32")      # in litematch_sdk.core.precision's spelling; fp32 is accepted
#: Supplement S3's optional joint fine-tune of a trained model: every parameter, L_stage1 + L_stage2.
JOINT_STAGE = 3
#: Ours: the full-resolution refinement stage alone (every other parameter frozen), its own loss.
FULLRES_STAGE = 4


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


def prefetch(batches: Iterator, depth: int = 2) -> Iterator:
    """Render the next batches on a thread while the current step runs (numpy and OpenCV release the GIL).

    Raises in the training loop what the renderer or dataset raised (a bare thread would die
    silently and leave the loop waiting forever)."""
    q: queue.Queue = queue.Queue(maxsize=depth)

    def work() -> None:
        try:
            for b in batches:
                q.put((b, None))
        except BaseException as e:               # noqa: BLE001 - handed to the consumer, which re-raises it
            q.put((None, e))

    threading.Thread(target=work, daemon=True).start()
    while True:
        batch, error = q.get()
        if error is not None:
            raise error
        yield batch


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


def pair_seeds(batch: int, seed: int, start: int, share: Sequence[int]) -> Iterator[list[int]]:
    """The seeds of this rank's pairs of each batch from step `start`: pair k is `seed * 1_000_003 + k`."""
    k = start * batch
    while True:
        yield [seed * 1_000_003 + k + i for i in share]
        k += batch


def synthetic_batches(batch: int, crop: tuple[int, int], seed: int, start: int,
                      textures: TexturePool | None = None, share: Sequence[int] | None = None,
                      scenes: str = "planar") -> Iterator[list[StereoSample]]:
    """Endless batches of procedural pairs rendered in this process (seeds: `pair_seeds`).

    `share`: the positions of each batch this rank renders (all of them in one process), so
    ranks never render the same pair and together render what one process would."""
    share = range(batch) if share is None else share
    for seeds in pair_seeds(batch, seed, start, share):
        yield [render_pair(s, crop[0], crop[1], textures=textures, scenes=scenes) for s in seeds]


def to_tensors(samples: list[StereoSample], device: str) -> tuple[torch.Tensor, ...]:
    """Batch tensors; images channels-last (NHWC memory), which makes depth-wise convs ~10x faster on CPU."""
    def stack(key: str) -> np.ndarray:
        return np.stack([getattr(s, key) for s in samples])

    left = torch.from_numpy(stack("left")).permute(0, 3, 1, 2).float().contiguous(memory_format=torch.channels_last)
    right = torch.from_numpy(stack("right")).permute(0, 3, 1, 2).float().contiguous(memory_format=torch.channels_last)
    disp = torch.from_numpy(stack("disp"))
    valid = torch.from_numpy(stack("valid"))
    return tuple(t.to(device) for t in (left, right, disp, valid))


def dataset_batches(cfg: TrainConfig, start: int, share: range | None = None) -> Iterator[list[StereoSample]]:
    """This rank's `share` of each global batch (all of it in one process)."""
    share = range(cfg.batch) if share is None else share
    if cfg.data == "synthetic" and cfg.workers:
        from ..data.render_pool import rendered_batches

        return rendered_batches(pair_seeds(cfg.batch, cfg.seed, start, share), cfg.crop, cfg.textures, cfg.workers,
                                scenes=cfg.scenes)
    if cfg.data == "synthetic":
        pool = TexturePool.from_dir(cfg.textures) if cfg.textures else None
        return synthetic_batches(cfg.batch, cfg.crop, cfg.seed, start, pool, share, cfg.scenes)
    if cfg.textures:
        raise ValueError("--textures applies to --data synthetic only; drop it for a real dataset")
    if str(SceneSpec.parse(cfg.scenes)) != "planar":
        raise ValueError("--scenes applies to --data synthetic only; drop it for a real dataset")
    from ..data.augment import Augmenter

    ds = open_training_data(cfg.data)
    keep = held_out(len(ds), cfg.val_data, cfg.val_pairs)[0]
    # every rank draws the same global index stream and keeps its share (a distributed sampler);
    # augmentation draws its own stream per rank (rank 0's is the one-process stream)
    aug = Augmenter(crop=cfg.crop, seed=[cfg.seed + start, share.start] if share.start else cfg.seed + start)
    rng = np.random.default_rng(cfg.seed + start)

    def gen() -> Iterator[list[StereoSample]]:
        while True:
            picks = rng.integers(0, len(keep), cfg.batch)
            yield [aug(ds[keep[int(picks[i])]]) for i in share]
    return gen()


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


def _train(cfg: TrainConfig, log: Callable[[str], None], job: Job) -> Path:
    from ..weights import load_model, read_checkpoint, save_checkpoint

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    device, share = job.device, job.share(cfg.batch)
    out = Path(cfg.out)
    if job.main:
        out.mkdir(parents=True, exist_ok=True)
    init_meta = None
    if cfg.init:
        model, init_info = load_model(cfg.init)
        init_meta = read_checkpoint(init_info.path).meta if init_info.path else None
        target = grown_config(model.cfg, cfg.variant, cfg.e_corr, cfg.readout, cfg.fullres)
        model = grow(model, target) if target != model.cfg else model
    elif cfg.stage != 1:
        raise ValueError(f"stage {cfg.stage} needs trained weights to start from: pass --init CKPT")
    else:
        # from scratch the soft-argmax's dense gradient trains the volume; the sub-bin arg-max's reaches
        # three bins (docs/architecture.md item 18): switch with --readout subbin once it is trained
        fresh = variant_config(cfg.variant, e_corr=cfg.e_corr or "conv")
        model = build_model(cfg.variant, config=dataclasses.replace(fresh, readout=cfg.readout or "softargmax",
                                                                    fullres=cfg.fullres or "none"))
    model.to(device, memory_format=torch.channels_last).train()
    params = trainable_parameters(model, cfg.stage)
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=1e-5)
    step, elapsed_before = 0, 0.0
    if cfg.resume:
        state = torch.load(cfg.resume, map_location=device, weights_only=True)
        if (saved := int(state.get("world", 1))) != job.world:
            raise ValueError(f"{cfg.resume} was saved by a run on {saved} rank(s), this one has {job.world}: resume "
                             f"on {saved} (torchrun --nnodes x --nproc-per-node = {saved}), or start a new run from "
                             f"its weights with --init {Path(cfg.resume).parent / 'last.pt'}")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        step, elapsed_before = int(state["step"]), float(state["elapsed"])
        log(f"resumed at step {step}")
    net = job.wrap(model)                        # DDP under torchrun (after freezing: it syncs trainable params)
    frozen = {k: v.detach().clone() for k, v in model.state_dict().items()
              if (is_stage1_param(k) if cfg.stage == 2 else not k.startswith("fullres."))} \
        if cfg.stage in (2, FULLRES_STAGE) else {}
    val: list[StereoSample] = []                # rendered at the first validation (rank 0 only)
    batches = prefetch(dataset_batches(cfg, step, share))
    pool = replay_pool(cfg, model, (to_tensors(b, device) for b in batches), job.world)
    precision = resolve_precision(cfg.precision, device)
    ranks = f", {job.world} ranks x {len(share)} pairs of the global batch {cfg.batch}" if job.world > 1 else ""
    log(f"precision {precision}, {torch.get_num_threads()} threads, device {device}{ranks}")
    t0, ema, wall = time.time(), None, 0.0      # wall: seconds of this run by rank 0's clock, once per step
    phase = defaultdict(float)                   # seconds per step phase since the last log line
    prov = job.provenance(provenance.record(asdict(cfg), step, provenance.hardware(device, torch.get_num_threads()),
                                            init_meta)) if job.main else {}

    def progress() -> float:
        if cfg.minutes:
            return (elapsed_before + wall) / (60 * cfg.minutes)
        return step / cfg.steps

    first, logged, start_done = step, step, progress()
    while step < cfg.steps and progress() < 1:
        for group in opt.param_groups:
            group["lr"] = cfg.lr * lr_multiplier(cfg.schedule, progress(), ours=one_cycle)
        tick = time.perf_counter()
        if pool is not None:
            entry = pool.next()
            disp, valid = entry[2], entry[3]
            tick = _lap(phase, "data+trunk", tick)
            outputs = stage_outputs(model, entry, lambda: autocast(precision, device))
        else:
            left, right, disp, valid = to_tensors(next(batches), device)
            tick = _lap(phase, "data", tick)
            with autocast(precision, device):
                outputs = net(left, right, iters=cfg.iters, intermediates=True, stage=forward_stage(cfg.stage))
        loss = training_loss(cfg.stage, to_float32(outputs), disp, valid, model.cfg.downsample, job.count,
                             cfg.cvc_target, cfg.dense_c2)
        tick = _lap(phase, "forward", tick)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        tick = _lap(phase, "backward", tick)
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        _lap(phase, "optimiser", tick)
        step += 1
        if cfg.minutes:
            wall = job.agree(time.time() - t0)
        value = job.mean(loss)                   # the global-batch loss
        ema = value if ema is None else 0.95 * ema + 0.05 * value
        if step % cfg.log_every == 0 or step == first + 1:
            done, ran = progress(), time.time() - t0
            rate = (step - first) / max(ran, 1e-9)
            log(progress_line(step, ema, opt.param_groups[0]["lr"], done, rate,
                              ran * (1 - done) / (done - start_done) if done > start_done else float("inf"),
                              phase, step - logged))
            phase.clear()
            logged = step
        last = step == cfg.steps or progress() >= 1
        if job.main and (step % cfg.ckpt_every == 0 or last):
            meta = {"stage": cfg.stage, "steps": step, "train_config": asdict(cfg),
                    "provenance": {**prov, "steps": step}}
            if step % cfg.val_every == 0 or last:
                val = val or validation_set(cfg.data, cfg.val_data, cfg.val_pairs, cfg.crop, log)
                meta["val"] = validate(model, val, cfg.stage, device)
                log(f"val step {step}: EPE {meta['val']['epe']:.3f} px, D1 {100 * meta['val']['d1']:.2f}%")
            save_checkpoint(out / "last.pt", model, meta=meta)
            save_trainer_state(out / "trainer_state.pt", model, opt, step, elapsed_before + time.time() - t0, cfg,
                               job.world)
    for k, v in frozen.items():
        if not torch.equal(v, model.state_dict()[k]):
            raise RuntimeError(f"frozen parameter {k} changed during stage {cfg.stage}")
    return out / "last.pt"
