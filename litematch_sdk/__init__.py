"""litematch-sdk: LiteMatch stereo matching (Khan et al.) as an inference SDK."""
from __future__ import annotations

__version__ = "0.1.0"

#: Public names loaded on first access, so ``import litematch_sdk`` stays light (no torch, no onnxruntime).
_LAZY_EXPORTS = {"StereoMatcher": "matcher", "StereoResult": "result"}


def __getattr__(name: str) -> object:
    if name in _LAZY_EXPORTS:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
