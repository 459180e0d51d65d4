"""litematch-sdk: LiteMatch stereo matching (Khan et al.) as an inference SDK.

The package is cut in layers (docs/design.md): core, io, geometry (+ camera), model and data,
runtime (+ backends, weights), training and evaluation, and the front ends (cli, serve,
distributed, video). The modules that sat flat at the top before 0.2 still import under their old
names (``litematch_sdk.config`` is ``litematch_sdk.core.config``, the same module object).
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
from typing import Any

__version__ = "0.1.0"

#: Public names loaded on first access, so ``import litematch_sdk`` stays light (no torch, no onnxruntime).
_LAZY_EXPORTS = {"StereoMatcher": "runtime.matcher", "StereoResult": "runtime.result"}
#: Where each module that sat at the package top lives now, by layer.
MOVED = {
    "core": ("caller", "config", "extras", "hardware", "onnx_meta", "precision"),
    "io": ("output_plan", "pairing", "stems", "stereo_input"),
    "geometry": ("pointcloud", "ros"),
    "data": ("provenance",),
    "runtime": ("cache", "disparity_range", "export", "matcher", "memory", "opening", "options", "output_checks",
                "outputs", "preprocess", "result", "validity", "viz"),
    "training": ("losses", "train", "train_ddp"),
    "evaluation": ("baselines", "bench", "evaluate", "metrics"),
}
_ALIASES = {f"{__name__}.{m}": f"{__name__}.{layer}.{m}" for layer, mods in MOVED.items() for m in mods}


class _OldNames(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """``import litematch_sdk.config`` (an old flat name) gives the module at its new place."""

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> Any:
        return importlib.util.spec_from_loader(name, self) if name in _ALIASES else None

    specs: dict[str, Any] = {}

    def create_module(self, spec: Any) -> Any:
        module = importlib.import_module(_ALIASES[spec.name])
        self.specs[module.__name__] = module.__spec__
        return module

    def exec_module(self, module: Any) -> None:
        module.__spec__ = self.specs.pop(module.__name__, module.__spec__)    # keep the module's own spec


if not any(isinstance(f, _OldNames) for f in sys.meta_path):
    sys.meta_path.insert(0, _OldNames())         # before an editable install's finder of the old layout


def __getattr__(name: str) -> object:
    if name in _LAZY_EXPORTS:
        return getattr(importlib.import_module(f".{_LAZY_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
