"""litematch-sdk: LiteMatch stereo matching (Khan et al.) as an inference SDK.

The package is cut in layers (docs/design.md): core, io, geometry (+ camera), model and data,
exporting, weights, backends and runtime, training and evaluation, and the front ends (cli, serve,
ray_inference, video).
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: Public names loaded on first access, so ``import litematch_sdk`` stays light (no torch, no onnxruntime).
_LAZY_EXPORTS = {"StereoMatcher": "runtime.matcher", "StereoResult": "runtime.result"}


def __getattr__(name: str) -> object:
    if name in _LAZY_EXPORTS:
        return getattr(importlib.import_module(f".{_LAZY_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
