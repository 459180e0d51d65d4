"""Building a LiteMatch from a manifest name or checkpoint file, with a strict key check."""
from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.config import VARIANTS, LiteMatchConfig, check_iters, variant_config
from ..core.extras import require
from .checkpoint import Checkpoint, PathLike, WeightsError, read_checkpoint, sha256_file, strip_wrappers
from .fetch import resolve_entry
from .manifest import find_entry

torch = require("torch", "loading a LiteMatch model from a checkpoint")

from ..model import LiteMatch, build_model  # noqa: E402 (after the torch check, so a light install gets its message)

_MAX_KEYS = 10
#: Seed of a ``random_init`` model, so a demo or test with random weights gives the same output each run.
RANDOM_INIT_SEED = 0


@dataclass(frozen=True)
class WeightsInfo:
    """Where a model's weights came from; `random_init` marks an untrained model."""

    name: str
    variant: str
    iters: int | None
    path: Path | None
    sha256: str | None
    random_init: bool
    entry: dict[str, Any] | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, for prediction metadata."""
        return {**dataclasses.asdict(self), "path": None if self.path is None else str(self.path)}


def _with_iters(cfg: LiteMatchConfig, iters: int | None) -> LiteMatchConfig:
    if iters is None:
        return cfg
    if cfg.variant != "ir":
        raise WeightsError(f"iters={iters} applies only to the 'ir' variant; this model is {cfg.variant!r} "
                           "(single pass): drop iters or load an IR checkpoint")
    try:
        return dataclasses.replace(cfg, ir_iters=check_iters(iters))
    except ValueError as e:
        raise WeightsError(str(e)) from None


def _check_variant(cfg: LiteMatchConfig, variant: str | None, source: PathLike) -> None:
    if variant is not None and variant != cfg.variant:
        raise WeightsError(f"{source} is a {cfg.variant!r} model but variant={variant!r} was requested; "
                           f"load a {variant!r} checkpoint (see `litematch weights list`) or drop variant")


def _keys(label: str, keys: list[str]) -> str:
    more = f" and {len(keys) - _MAX_KEYS} more" if len(keys) > _MAX_KEYS else ""
    return f"{len(keys)} {label} keys: {', '.join(keys[:_MAX_KEYS])}{more}"


def _load_strict(model: LiteMatch, sd: dict[str, torch.Tensor], path: Path) -> None:
    """load_state_dict(strict=True), with an error listing missing, unexpected and mis-shaped keys."""
    want = model.state_dict()
    missing, unexpected = sorted(set(want) - set(sd)), sorted(set(sd) - set(want))
    shapes = [f"{k} {tuple(sd[k].shape)} vs {tuple(v.shape)}" for k, v in want.items()
              if k in sd and sd[k].shape != v.shape]
    parts = [_keys(label, ks) for label, ks in (("missing", missing), ("unexpected", unexpected),
                                                ("mis-shaped (checkpoint vs model)", shapes)) if ks]
    if parts:
        raise WeightsError(f"{path} does not fit the LiteMatch {model.cfg.variant!r} model of its config: "
                           f"{'; '.join(parts)}; it was written by another model version: re-save it with "
                           "save_checkpoint from the matching SDK, or map its names with `litematch weights import "
                           "FILE --map MAP`")
    model.load_state_dict(sd, strict=True)


def check_finite(sd: dict[str, torch.Tensor], path: Path) -> None:
    """Refuse weights holding NaN or inf: they give all-invalid (black) maps, not an error."""
    bad = [f"{k} ({int((~torch.isfinite(v)).sum())} of {v.numel()})" for k, v in sd.items()
           if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise WeightsError(f"refusing to load {path}: {_keys('non-finite (NaN or inf)', bad)}; the "
                           "file is damaged or its training diverged: use another checkpoint (an earlier one of "
                           "the run, or `litematch weights list`)")


def _random_config(source: str) -> tuple[LiteMatchConfig, dict[str, Any] | None]:
    if source in VARIANTS:
        return variant_config(source), None
    entry = find_entry(source)
    return LiteMatchConfig.from_dict(entry["config"]), entry


def _read_weights(source: PathLike) -> tuple[Checkpoint, dict[str, Any] | None, str]:
    """(checkpoint, manifest entry or None, sha256) of a verified manifest file or an explicit path."""
    path, entry = resolve_entry(source)
    ckpt = read_checkpoint(path)
    if entry is None:
        return ckpt, None, sha256_file(path)
    if LiteMatchConfig.from_dict(entry["config"]) != ckpt.config:
        raise WeightsError(f"{path} carries a config different from its manifest entry {entry['name']!r}; "
                           "re-register the file with `litematch weights add --force`")
    return ckpt, entry, entry["sha256"]


def load_model(source: PathLike, *, variant: str | None = None, iters: int | None = None,
               device: str | torch.device = "cpu", random_init: bool = False
               ) -> tuple[LiteMatch, WeightsInfo]:
    """An eval-mode LiteMatch with the weights of `source` (manifest name, alias or checkpoint path).

    The architecture comes from the checkpoint's config; `variant`, when given, must match it.
    `iters` overrides the IR iteration count (else the entry's default_iters). With
    ``random_init=True`` no weights are read: `source` is a variant name or a manifest name and
    the model is randomly initialised (seeded with `RANDOM_INIT_SEED`, the caller's RNG state left as
    it was), which `WeightsInfo.random_init` records.
    """
    ckpt, sha = None, None
    if random_init:
        cfg, entry = _random_config(str(source))
    else:
        ckpt, entry, sha = _read_weights(source)
        cfg = ckpt.config
    _check_variant(cfg, variant, source)
    default_iters = entry["default_iters"] if entry is not None else None
    cfg = _with_iters(cfg, default_iters if iters is None else iters)
    with torch.random.fork_rng(devices=[]) if random_init else contextlib.nullcontext():
        if random_init:
            torch.manual_seed(RANDOM_INIT_SEED)
        model = build_model(cfg.variant, config=cfg)
    if ckpt is not None:
        state = strip_wrappers(ckpt.state_dict)
        check_finite(state, ckpt.path)
        _load_strict(model, state, ckpt.path)
    info = WeightsInfo(name=entry["name"] if entry is not None else str(source), variant=cfg.variant,
                       iters=cfg.ir_iters if cfg.variant == "ir" else None,
                       path=None if ckpt is None else ckpt.path, sha256=sha, random_init=random_init, entry=entry)
    return model.to(device).eval(), info
