"""An IR starting point composed of two checkpoints (`litematch weights compose`): the stage-1 weights
(encoders, fusion, cost-volume refinement) of one with the refinement module and IR head of an IR
checkpoint, so IR training continues both instead of training a head from scratch after stage 1
was trained further. The written file's provenance nests both parents' histories."""
from __future__ import annotations

import shlex
from pathlib import Path
from typing import Any

from ..core.extras import require
from ..data.provenance import KEYS, of_meta
from .checkpoint import read_checkpoint, save_checkpoint
from .files import PathLike
from .load import WeightsInfo, load_model

torch = require("torch", "composing checkpoints")

from ..model.litematch import STAGE1_MODULES  # noqa: E402 (after the torch check, so a light install gets its message)


def _history(source: PathLike, info: WeightsInfo) -> dict[str, Any]:
    """A parent's record: where it came from, its sha256 and its own provenance (the manifest's, else the file's)."""
    prov = info.entry["provenance"] if info.entry is not None else of_meta(read_checkpoint(info.path).meta)
    return {**(prov or dict.fromkeys(KEYS)), "source": str(source), "sha256": info.sha256}


def compose_command(stage1: PathLike, ir: PathLike, out: PathLike) -> str:
    return shlex.join(["litematch", "weights", "compose", "--stage1", str(stage1), "--ir", str(ir), "--out", str(out)])


def compose_ir(stage1: PathLike, ir: PathLike, out: PathLike) -> Path:
    """Write `ir`'s IR model with `stage1`'s stage-1 weights to `out` (each a manifest name or checkpoint path).

    The checkpoint's provenance is ``{"command": ..., "steps": 0, "composed": {"stage1": ..., "stage2": ...}}``,
    each parent with its sha256 and whole history; `litematch train --init OUT` nests it under ``init``."""
    s1, s1_info = load_model(stage1)
    model, ir_info = load_model(ir, variant="ir")
    state = model.state_dict()
    state.update({k: v for k, v in s1.state_dict().items() if k.split(".", 1)[0] in STAGE1_MODULES})
    model.load_state_dict(state)
    provenance = {"data": None, "steps": 0, "hardware": None, "command": compose_command(stage1, ir, out),
                  "composed": {"stage1": _history(stage1, s1_info), "stage2": _history(ir, ir_info)}}
    return save_checkpoint(out, model, meta={"provenance": provenance})
