"""Optional dependencies: which pip extra installs a module, and a clear error when one is missing.

The core install (``pip install litematch-sdk``) runs exported ONNX graphs: numpy, OpenCV,
Pillow, click and onnxruntime. PyTorch, onnx and onnxscript (the torch backend, checkpoints,
export, training) come with ``pip install "litematch-sdk[torch]"``. A module that needs one of
them imports it with `require`, so a light install gets the install command, not a bare
``ModuleNotFoundError``.
"""
from __future__ import annotations

import importlib
from types import ModuleType

#: Top-level module -> the extra of litematch-sdk that installs it.
EXTRA_OF = {"torch": "torch", "onnx": "torch", "onnxscript": "torch"}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra that installs it."""


def missing_extra(module: str, purpose: str) -> MissingExtraError:
    """The error for `purpose` needing `module` (a key of `EXTRA_OF`, or a submodule of one)."""
    top = module.split(".")[0]
    extra = EXTRA_OF[top]
    return MissingExtraError(
        f"{purpose} needs {top}, which is not installed: pip install \"litematch-sdk[{extra}]\" "
        "(the core install runs exported ONNX graphs only)", name=top)


def is_missing(error: ImportError) -> bool:
    """True when `error` says a module of `EXTRA_OF` is absent (not that an installed one is broken)."""
    return isinstance(error, ModuleNotFoundError) and (error.name or "").split(".")[0] in EXTRA_OF


def require(module: str, purpose: str) -> ModuleType:
    """``import module``, or raise `MissingExtraError` naming the extra when it is not installed.

    An installed module that fails to import for another reason re-raises its own error.
    """
    try:
        return importlib.import_module(module)
    except ImportError as e:
        if is_missing(e):
            raise missing_extra(e.name or module, purpose) from None
        raise
