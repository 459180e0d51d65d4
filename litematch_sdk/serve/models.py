"""The models and camera rigs a server holds: loaded once at start-up, named, described for ``GET /v1/models``."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.precision import canonical
from ..runtime.matcher import MatcherSpec, StereoMatcher

if TYPE_CHECKING:
    from ..camera import StereoRig

#: Suffixes that make a --model value a file rather than a manifest name.
MODEL_FILE_SUFFIXES = (".pt", ".pth", ".onnx")


def model_name(spec: str) -> str:
    """The name a request picks a model by: a manifest name as given, a file by its stem."""
    return Path(spec).stem if Path(spec).suffix.lower() in MODEL_FILE_SUFFIXES else spec


def _unique(names: list[str], option: str) -> None:
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"two {option} values share the name {', '.join(dupes)}; requests pick one by that "
                         "name: rename one of the files")


def load_models(specs: list[str], *, backend: str = "auto", device: str = "cpu", iters: int | None = None,
                threads: int | None = None, random_init: bool = False,
                precision: str = "auto") -> dict[str, StereoMatcher]:
    """One `StereoMatcher` per spec (manifest name, .pt or .onnx), by `model_name`; the first is the default.

    Each has run once (`warm_up`) before this returns, so a server built on them is never ready
    before its models' first inference, and the first requests meet no one-time set-up cost.
    """
    if not specs:
        raise ValueError("give at least one model (--model base)")
    names = [model_name(s) for s in specs]
    _unique(names, "--model")
    matchers = {name: MatcherSpec(spec, backend=backend, device=device, iters=iters, threads=threads,
                                  random_init=random_init, precision=precision).build()
                for name, spec in zip(names, specs)}
    for matcher in matchers.values():
        warm_up(matcher)
    return matchers


def warm_up(matcher: StereoMatcher) -> None:
    """One network run of `matcher`'s backend on its smallest input (a static graph's own size), on
    this thread: what a backend initialises on its first call (OpenVINO: its numpy binding;
    compiled kernels, allocations) is done before any request thread calls it."""
    b = matcher.backend
    h, w = matcher.plan((b.min_side, b.min_side)).padded_size
    zeros = np.zeros((1, 3, h, w), np.float32)
    b.run(zeros, zeros)


def load_rigs(paths: list[str], unit: str | None = None) -> "dict[str, StereoRig]":
    """One `StereoRig` per calibration file, by file stem; `unit` overrides the files' length unit."""
    from ..camera import StereoRig

    names = [Path(p).stem for p in paths]
    _unique(names, "--rig")
    return {name: StereoRig.from_file(path, unit=unit) for name, path in zip(names, paths)}


def _precision(matcher: StereoMatcher) -> str:
    """The compute precision in the spelling result metadata uses (`litematch_sdk.core.precision`)."""
    reported = matcher.info.get("precision")
    if not reported:
        meta = getattr(matcher.backend, "meta", None)
        reported = meta.get("precision") if isinstance(meta, dict) else None
    try:
        return canonical(reported) if reported else "unknown"
    except ValueError:
        return str(reported)


def describe(name: str, matcher: StereoMatcher) -> dict[str, Any]:
    """name, variant, iters, sha256, backend, device, precision and whether the weights are random."""
    i = matcher.info
    return {"name": name, "variant": i.get("variant"), "iters": i.get("iters"), "sha256": i.get("weights_sha256"),
            "backend": i.get("backend"), "device": i.get("device"), "precision": _precision(matcher),
            "random_init": bool(i.get("random_init"))}
