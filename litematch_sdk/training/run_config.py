"""`TrainConfig`: every setting of one `litematch train` run, and the trainer's stage numbers."""
from __future__ import annotations

from dataclasses import dataclass

from .train_ddp import DEFAULT_TIMEOUT_S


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
