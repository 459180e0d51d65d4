"""The LiteMatch checkpoint file (needs torch): atomic save, safe read, wrapper prefixes stripped.

A checkpoint is a ``torch.save`` of a plain dict that ``torch.load(..., weights_only=True)``
reads without executing code::

    {"format": "litematch-checkpoint/1",
     "config": LiteMatchConfig.to_dict(),
     "state_dict": {name: tensor},          # float tensors in fp16 when saved with half=True
     "meta": {"sdk_version": ..., "created": ..., "stage": ..., "steps": ..., ...}}
"""
from __future__ import annotations

import json
import pickletools
import re
import zipfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .. import __version__
from ..core.config import LiteMatchConfig
from ..core.extras import require
from ..io import atomic_write
from .files import FORMAT, ChecksumError, PathLike, UnsafeCheckpointError, WeightsError, sha256_file

torch = require("torch", "reading or writing LiteMatch checkpoints (.pt)")

from ..model import LiteMatch  # noqa: E402 (after the torch check, so a light install gets its message)

__all__ = ["FORMAT", "Checkpoint", "ChecksumError", "UnsafeCheckpointError", "WeightsError",
           "read_checkpoint", "save_checkpoint", "sha256_file", "strip_wrappers"]

_WRAPPER_PREFIXES = ("module.", "model.")


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint as read from disk; `state_dict` holds float32 tensors."""

    config: LiteMatchConfig
    state_dict: dict[str, torch.Tensor]
    meta: dict[str, Any]
    path: Path


def _unwrap(model: torch.nn.Module) -> LiteMatch:
    """The LiteMatch inside DataParallel/DistributedDataParallel (.module) or torch.compile (._orig_mod)."""
    while not isinstance(model, LiteMatch):
        inner = getattr(model, "module", None) or getattr(model, "_orig_mod", None)
        if inner is None:
            raise TypeError(f"save_checkpoint needs a LiteMatch model, got {type(model).__name__}")
        model = inner
    return model


def _json_like(meta: dict[str, Any]) -> dict[str, Any]:
    try:
        return json.loads(json.dumps(meta))
    except (TypeError, ValueError) as e:
        raise WeightsError(f"checkpoint meta must be JSON-like (dicts, lists, strings, numbers, booleans, "
                           f"None): {e}") from e


def save_checkpoint(path: PathLike, model: torch.nn.Module, *, meta: dict[str, Any] | None = None,
                    half: bool = True) -> Path:
    """Atomically write `model` (its config and weights) as a LiteMatch checkpoint.

    Float tensors are stored in fp16 when `half` (about half the size; `read_checkpoint`
    casts them back to float32). `meta` is merged over ``sdk_version`` and ``created``.
    """
    net = _unwrap(model)
    state = {k: (v.detach().cpu().half() if half and v.is_floating_point() else v.detach().cpu())
             for k, v in net.state_dict().items()}
    info = {"sdk_version": __version__, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            **_json_like(meta or {})}
    payload = {"format": FORMAT, "config": net.cfg.to_dict(), "state_dict": state, "meta": info}
    return atomic_write(path, lambda tmp: torch.save(payload, tmp))


#: Globals a torch checkpoint's pickle legitimately imports (tensor rebuilding, ordered dicts).
_SAFE_GLOBAL_PREFIXES = ("torch.", "collections.OrderedDict")


def _pickle_globals(path: Path) -> list[str]:
    """The globals (``module.name``) a pickle file, or a torch zip's ``data.pkl``, would import,
    beyond torch's own; read with `pickletools`, so nothing in the file runs."""
    found: list[str] = []
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as z:
                name = next((n for n in z.namelist() if n.endswith("data.pkl")), None)
                data = z.read(name) if name else b""
        else:
            data = path.read_bytes()
        strings: list[str] = []
        for op, arg, _ in pickletools.genops(data):
            if op.name in ("GLOBAL", "INST"):
                found.append(str(arg).replace(" ", "."))
            elif op.name == "STACK_GLOBAL" and len(strings) >= 2:
                found.append(f"{strings[-2]}.{strings[-1]}")
            if isinstance(arg, str):
                strings.append(arg)
    except Exception:                       # a damaged pickle: report what was found before the damage
        pass
    return sorted({g for g in found if not g.startswith(_SAFE_GLOBAL_PREFIXES)})


def safe_torch_load(path: Path, what: str = "a LiteMatch checkpoint") -> Any:
    """``torch.load(weights_only=True)`` with errors that say what is wrong: pickled code or objects
    (`UnsafeCheckpointError`; nothing of it ran) or a truncated or foreign file (`WeightsError`)."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:                  # torch raises many types for a damaged file
        named = re.search(r"GLOBAL (\S+)", str(e))     # the weights-only unpickler met a callable or class
        names = _pickle_globals(path) if "Weights only load failed" in str(e) else []
        if names or named:
            raise UnsafeCheckpointError(
                f"refusing to load {path}: it contains pickled Python objects or code (it imports "
                f"{', '.join(names or [named[1]])}), but "
                f"{what} holds only tensors and plain containers. It was not loaded and none of its code "
                "ran; do not load it unless you trust its source, and re-save the weights with "
                "save_checkpoint") from None
        raise WeightsError(f"cannot read {path}: the file is truncated or corrupt, or not {what} "
                           f"({type(e).__name__}: {str(e)[:200]}); delete it and fetch or "
                           "save it again") from None


def _parse(obj: Any, path: Path) -> Checkpoint:
    if not isinstance(obj, dict) or "format" not in obj:
        keys = f" with keys {sorted(map(str, obj))[:8]}" if isinstance(obj, dict) else ""
        bare = isinstance(obj, dict) and obj and all(isinstance(v, torch.Tensor) for v in obj.values())
        hint = ("it looks like a bare state_dict without a config: load it into a model built with "
                "build_model(...) and re-save with save_checkpoint(path, model)" if bare else
                "write checkpoints with litematch_sdk.weights.save_checkpoint")
        raise WeightsError(f"{path} is not a LiteMatch checkpoint: no 'format' key in a "
                           f"{type(obj).__name__}{keys}; {hint}")
    if obj["format"] != FORMAT:
        raise WeightsError(f"{path} has checkpoint format {obj['format']!r}; this SDK ({__version__}) reads "
                           f"{FORMAT!r}: upgrade litematch-sdk or re-save the checkpoint with this version")
    state, meta = obj.get("state_dict"), obj.get("meta", {})
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise WeightsError(f"{path}: 'state_dict' must be a dict of tensors; re-save with save_checkpoint")
    if not isinstance(meta, dict):
        raise WeightsError(f"{path}: 'meta' must be a dict, got {type(meta).__name__}; re-save with save_checkpoint")
    if not isinstance(obj.get("config"), dict):
        raise WeightsError(f"{path} has no model config dict; re-save it with save_checkpoint")
    try:
        config = LiteMatchConfig.from_dict(obj["config"])
    except (TypeError, ValueError) as e:
        raise WeightsError(f"{path}: invalid model config ({e}); re-save with save_checkpoint") from None
    state = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
    return Checkpoint(config=config, state_dict=state, meta=meta, path=path)


def read_checkpoint(path: PathLike) -> Checkpoint:
    """Read a checkpoint with ``weights_only=True``; float tensors come back as float32.

    Raises `UnsafeCheckpointError` for a file with pickled code and `WeightsError` for a
    missing, truncated or foreign file.
    """
    p = Path(path)
    if not p.is_file():
        raise WeightsError(f"checkpoint file not found: {p}; check the path")
    return _parse(safe_torch_load(p), p)


def strip_wrappers(sd: dict[str, Any]) -> dict[str, Any]:
    """`sd` without the ``module.`` / ``model.`` prefixes that every key shares (DataParallel, wrappers)."""
    while sd and (prefix := next((p for p in _WRAPPER_PREFIXES if all(k.startswith(p) for k in sd)), None)):
        sd = {k[len(prefix):]: v for k, v in sd.items()}
    return sd
