"""Provenance of a trained checkpoint: data, steps, hardware and the command that reproduces it.

The trainer writes ``meta["provenance"]`` into every checkpoint; `litematch weights add` copies
it into the manifest entry. A stage-2 checkpoint nests the provenance of its ``--init``
checkpoint under ``"init"``, so a manifest entry shows the whole chain of runs.
"""
from __future__ import annotations

import os
import shlex
from pathlib import Path
from typing import Any

from ..core.hardware import cpu_name

#: The keys every provenance record has (the manifest schema requires them).
KEYS = ("data", "steps", "hardware", "command")
#: TrainConfig fields that `litematch train` exposes, in the order its command line lists them.
CLI_FIELDS = ("stage", "variant", "iters", "data", "val_data", "textures", "scenes", "init", "resume", "steps",
              "minutes", "batch", "crop", "lr", "device", "seed", "val_every", "log_every", "threads", "precision",
              "readout", "cvc_target", "workers", "schedule", "fullres", "dense_c2", "replay", "out")


#: Values the recorded command leaves out: each is its option's default.
DEFAULTS_LEFT_OUT = (("scenes", "planar"), ("schedule", "ours"), ("dense_c2", 0.0), ("replay", 1))


def train_command(train_config: dict[str, Any]) -> str:
    """The `litematch train` invocation that reproduces a run with this TrainConfig (as a dict)."""
    parts = ["litematch", "train"]
    for key in CLI_FIELDS:
        value = train_config.get(key)
        if value is None or (key, value) in DEFAULTS_LEFT_OUT:
            continue
        if key == "crop":
            value = "x".join(map(str, value))
        parts += [f"--{key.replace('_', '-')}", str(value)]
    return shlex.join(parts)


def hardware(device: str, threads: int) -> str:
    """E.g. ``"cpu: Intel(R) Xeon(R) Processor, 2 cores, 1 torch thread"`` or the CUDA device name."""
    if device.startswith("cuda"):
        import torch

        return f"{device}: {torch.cuda.get_device_name(torch.device(device))}"
    return f"cpu: {cpu_name()}, {os.cpu_count()} cores, {threads} torch thread{'s' if threads != 1 else ''}"


def data_description(data: str, textures: str | None, scenes: str = "planar") -> str:
    if data != "synthetic":
        return data
    desc = "procedural pairs from litematch_sdk.data.synthetic (layered slanted planes, exact ground truth)"
    if scenes != "planar":
        desc += f", scene features {scenes}"
    if textures:
        from .textures import image_files

        names = [p.name for p in image_files(textures)] if Path(textures).is_dir() else []
        desc += f", photograph textures from {textures}: {', '.join(names) or '(folder missing)'}"
    return desc


def of_meta(meta: dict[str, Any]) -> dict[str, Any] | None:
    """A checkpoint's provenance: its own record, else one rebuilt from its train_config, else its
    plain ``data``/``steps``/``hardware``/``command`` meta keys; None when it has none of these."""
    if "provenance" in meta:
        return meta["provenance"]
    if cfg := meta.get("train_config"):
        data = data_description(cfg["data"], cfg.get("textures"), cfg.get("scenes", "planar"))
        return {"data": data, "steps": meta.get("steps"),
                "hardware": None, "command": train_command(cfg)}
    plain = {k: meta.get(k) for k in KEYS}
    return plain if any(v is not None for v in plain.values()) else None


def record(train_config: dict[str, Any], steps: int, hardware_desc: str,
           init_meta: dict[str, Any] | None) -> dict[str, Any]:
    """The provenance the trainer stores in a checkpoint it writes."""
    prov: dict[str, Any] = {"data": data_description(train_config["data"], train_config.get("textures"),
                                                     train_config.get("scenes", "planar")),
                            "steps": steps, "hardware": hardware_desc, "command": train_command(train_config)}
    if init_meta is not None and (init := of_meta(init_meta)) is not None:
        prov["init"] = init
    return prov


def _nodes(prov: dict[str, Any]) -> list[dict[str, Any]]:
    """Every record of a provenance tree: itself, its ``init`` and both ``composed`` parents, recursively."""
    children = [prov["init"]] if isinstance(prov.get("init"), dict) else []
    children += [p for p in (prov.get("composed") or {}).values() if isinstance(p, dict)]
    return [prov] + [n for child in children for n in _nodes(child)]


def lineage(prov: dict[str, Any] | None) -> str:
    """A one-line history: the distinct training runs (a run both parents of a composed file share counts
    once), their steps, and whether it was composed or imported; "-" when nothing is recorded."""
    nodes = _nodes(prov or {})
    runs = {(n.get("command"), n.get("steps")) for n in nodes if isinstance(n.get("steps"), int) and n["steps"] > 0}
    marks = [m for m, key in (("composed", "composed"), ("imported", "imported")) if any(key in n for n in nodes)]
    if not runs and not marks:
        return "-"
    text = f"{len(runs)} run{'s' if len(runs) != 1 else ''}, {sum(s for _, s in runs):,} steps" if runs else ""
    return ", ".join(filter(None, [text, *marks]))
