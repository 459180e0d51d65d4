"""Importing a foreign checkpoint: read it safely, apply a weight map, load strictly, check that it
runs, and register it as a LiteMatch checkpoint (`litematch weights import`, and `weights add` of a
bare state dict).

A foreign file is read with ``torch.load(weights_only=True)`` only (`safe_torch_load`): a bare state
dict, ``{"model": ...}`` or ``{"state_dict": ...}``, with ``module.`` / ``model.`` prefixes shared by
every key stripped. Nothing is registered unless every model tensor is filled with the right shape
and every foreign tensor is used or ignored by name.
"""
from __future__ import annotations

import dataclasses
import shlex
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.config import LiteMatchConfig, variant_config
from ..core.extras import require
from .checkpoint import safe_torch_load, save_checkpoint, strip_wrappers
from .files import PathLike, WeightsError, sha256_file
from .load import check_finite
from .manifest import add_entry
from .maps import IDENTITY, WeightMap, read_map

torch = require("torch", "importing a foreign checkpoint")

from ..model import LiteMatch, build_model  # noqa: E402 (after the torch check, so a light install gets its message)

#: Where a foreign file may keep its weights, tried in order (a bare state dict is the last resort).
CONTAINER_KEYS = ("state_dict", "model")
#: Size of the pair an imported model is run on before it is registered.
CHECK_SIZE = (64, 128)


@dataclass(frozen=True)
class Imported:
    """A foreign checkpoint mapped onto a LiteMatch (eval mode) and what the import recorded."""

    model: LiteMatch
    provenance: dict[str, Any]


def read_state_dict(path: PathLike) -> tuple[dict[str, Any], str]:
    """(tensors by name, where they were: "state_dict", "model" or "bare") of a foreign file."""
    p = Path(path)
    if not p.is_file():
        raise WeightsError(f"checkpoint file not found: {p}; check the path")
    obj = safe_torch_load(p, "a checkpoint")
    if not isinstance(obj, dict):
        raise WeightsError(f"{p} holds a {type(obj).__name__}, not a state dict; save model.state_dict() "
                           "(or {'model': model.state_dict()})")
    layout = next((k for k in CONTAINER_KEYS if isinstance(obj.get(k), dict)), "bare")
    state = obj if layout == "bare" else obj[layout]
    others = sorted(str(k) for k, v in state.items() if not isinstance(v, torch.Tensor))
    if others:
        raise WeightsError(f"{p}: the weights (the {layout} dict) hold non-tensor entries {others[:8]}; keep tensors "
                           f"only, or nest them under one of {', '.join(CONTAINER_KEYS)}")
    return strip_wrappers(dict(state)), layout


def _shape(t: torch.Tensor) -> str:
    return "x".join(map(str, t.shape)) or "scalar"


def _apply_op(t: torch.Tensor, op: dict[str, Any]) -> torch.Tensor:
    kind = op["op"]
    if kind == "slice":
        if not -t.dim() <= op["dim"] < t.dim() or not 0 <= op["start"] < op["stop"] <= t.shape[op["dim"]]:
            raise ValueError(f"slice {op['start']}:{op['stop']} of dim {op['dim']} is outside shape {_shape(t)}")
        return t.narrow(op["dim"], op["start"], op["stop"] - op["start"])
    if kind == "reshape":
        return t.reshape(op["shape"])
    if kind == "flip":
        return t.flip(op["dim"])
    if "dim" not in op:
        return t * op["factor"]
    t = t.clone()
    t.select(op["dim"], op["index"]).mul_(op["factor"])
    return t


def _transform(state: dict[str, torch.Tensor], wmap: WeightMap) -> list[str]:
    """Apply the map's transforms in place; the problems found (a rule matching nothing, an op that fails)."""
    errors = []
    for rule in wmap.transforms:
        names = [k for k in state if rule.pattern.fullmatch(k)]
        if not names:
            errors.append(f"{rule.where} tensor {rule.pattern.pattern!r} matches no mapped tensor")
        for name in names:
            for i, op in enumerate(rule.ops):
                try:
                    state[name] = _apply_op(state[name], op)
                except (RuntimeError, IndexError, ValueError) as e:
                    errors.append(f"{rule.where}.ops[{i}] ({op['op']}) on {name} {_shape(state[name])}: "
                                  f"{str(e).splitlines()[0]}")
                    break
    return errors


def _mapped(foreign: dict[str, torch.Tensor], wmap: WeightMap) -> tuple[dict[str, torch.Tensor], dict[str, str],
                                                                         list[str], list[str]]:
    """(tensors by our name, our name -> foreign name, problems, ignored foreign names)."""
    state: dict[str, torch.Tensor] = {}
    origin: dict[str, str] = {}
    errors, unused, ignored = [], [], []
    for key, tensor in foreign.items():
        target = wmap.target(key)
        if target is None:
            (ignored if wmap.ignored(key) else unused).append(key)
        elif target in state:
            errors.append(f"{key} and {origin[target]} both map to {target}")
        else:
            state[target], origin[target] = tensor.detach().float() if tensor.is_floating_point() else tensor, key
    if unused:
        errors.append(f"{len(unused)} unused foreign tensor(s) (no rename, keep or ignore rule): "
                      + ", ".join(f"{k} {_shape(foreign[k])}" for k in unused))
    return state, origin, errors, ignored


def _fit_errors(model: LiteMatch, state: dict[str, torch.Tensor], origin: dict[str, str]) -> list[str]:
    want = model.state_dict()

    def label(k: str) -> str:
        return k if origin.get(k, k) == k else f"{k} (from {origin[k]})"

    unknown = [f"{label(k)} {_shape(v)}" for k, v in state.items() if k not in want]
    shapes = [f"{label(k)}: {_shape(state[k])} vs the model's {_shape(v)}" for k, v in want.items()
              if k in state and state[k].shape != v.shape]
    missing = [f"{k} {_shape(v)}" for k, v in want.items() if k not in state]
    return [f"{len(ks)} {what}: {', '.join(ks)}" for what, ks in (
        ("mapped name(s) that are no tensor of the model", unknown), ("mis-shaped tensor(s)", shapes),
        ("model tensor(s) left unfilled", missing)) if ks]


def import_config(variant: str, wmap: WeightMap, config: dict[str, Any] | None = None) -> LiteMatchConfig:
    """The variant's paper config with the map's fields, then `config`'s, over it."""
    if wmap.variant is not None and wmap.variant != variant:
        raise WeightsError(f"map {wmap.name} is written for the {wmap.variant!r} variant, not {variant!r}; "
                           f"import with --variant {wmap.variant}")
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in {**wmap.config, **(config or {})}.items()}
    try:
        return dataclasses.replace(variant_config(variant), **fields)
    except (TypeError, ValueError) as e:
        raise WeightsError(f"the import's config is invalid: {e}") from None


def _check_runs(model: LiteMatch, source: Path) -> None:
    """Run the model once on a fixed random pair; refuse output that is not finite."""
    gen = torch.Generator().manual_seed(0)
    left, right = (torch.rand(1, 3, *CHECK_SIZE, generator=gen) * 255 for _ in range(2))
    with torch.no_grad():
        disparity, confidence = model.infer(left, right)
    if not (torch.isfinite(disparity).all() and torch.isfinite(confidence).all()):
        raise WeightsError(f"{source} imports, but the model's output on a {CHECK_SIZE[0]}x{CHECK_SIZE[1]} pair is not "
                           "finite (NaN or inf): the map's scales or the config switches do not fit these weights")


def convert(file: PathLike, variant: str, map_ref: PathLike | None = None,
            config: dict[str, Any] | None = None) -> Imported:
    """The LiteMatch that `file`'s weights make through the map (`map_ref`: a path or shipped map name;
    None: names as they are), loaded strictly and checked to run; raises `WeightsError` naming every problem."""
    wmap = IDENTITY if map_ref is None else read_map(map_ref)
    path = Path(file)
    foreign, layout = read_state_dict(path)
    cfg = import_config(variant, wmap, config)
    state, origin, errors, ignored = _mapped(foreign, wmap)
    errors += _transform(state, wmap)
    model = build_model(cfg.variant, config=cfg).eval()
    errors += _fit_errors(model, state, origin)
    if errors:
        raise WeightsError(f"{path} does not fit the LiteMatch {variant!r} model through map {wmap.name}: "
                           + "; ".join(errors) + "; nothing was registered. Fix the map's rename, keep, ignore or "
                           "transforms rules or its config (or give --config when the file's model is not the "
                           "paper's size) and import again")
    check_finite(state, path)
    model.load_state_dict(state, strict=True)
    _check_runs(model, path)
    provenance = {"data": None, "steps": None, "hardware": None, "command": None,
                  "imported": {"file": path.name, "sha256": sha256_file(path), "layout": layout,
                               "map": wmap.name, "map_sha256": wmap.sha256, "tensors": len(foreign),
                               "ignored": len(ignored)}}
    return Imported(model, provenance)


def import_command(file: PathLike, name: str, variant: str, map_ref: PathLike | None) -> str:
    """The command line that repeats an import (`weights add` for a bare state dict without a map)."""
    if map_ref is None:
        return shlex.join(["litematch", "weights", "add", str(file), "--name", name, "--variant", variant])
    return shlex.join(["litematch", "weights", "import", str(file), "--map", str(map_ref), "--name", name,
                       "--variant", variant])


def import_weights(file: PathLike, *, name: str, variant: str, map_ref: PathLike | None = None,
                   config: dict[str, Any] | None = None, aliases: Iterable[str] = (), license: str = "unspecified",
                   manifest_dir: PathLike | None = None, replace: bool = False) -> Path:
    """Convert `file` (`convert`) and register it under `name` like `add_entry`; returns the entry's JSON path.

    The entry's provenance records the foreign file's sha256 and the map's name and sha256."""
    imported = convert(file, variant, map_ref, config)
    provenance = {**imported.provenance, "command": import_command(file, name, variant, map_ref)}
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = save_checkpoint(Path(tmp) / f"{name}.pt", imported.model, half=False,
                               meta={"provenance": provenance})
        return add_entry(ckpt, name=name, variant=variant, aliases=aliases, license=license,
                         provenance=provenance, manifest_dir=manifest_dir, replace=replace)


def is_litematch_checkpoint(path: PathLike) -> bool:
    """Whether `path` claims to be a LiteMatch checkpoint (a dict with a 'format' key), read safely."""
    obj = safe_torch_load(Path(path), "a checkpoint")
    return isinstance(obj, dict) and "format" in obj
