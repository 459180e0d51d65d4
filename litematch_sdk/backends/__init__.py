"""Inference backends behind `StereoMatcher`: PyTorch and onnxruntime.

A backend runs the network on one padded pair and reports the model facts the
pre-processing needs. ``TorchBackend`` reads them from `litematch_sdk.config`,
``OrtBackend`` from the ONNX graph's metadata. Importing this package imports neither
torch nor onnxruntime; the backend classes are loaded on first use.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from ..preprocess import Size

if TYPE_CHECKING:
    from .ort_backend import OrtBackend
    from .torch_backend import TorchBackend


class BackendError(ValueError):
    """A backend that cannot be set up or cannot run an input; the message says how to fix it."""


@runtime_checkable
class Backend(Protocol):
    """What `StereoMatcher` needs from a backend.

    `pad_multiple` and `min_side` constrain the padded input; `fixed_size` is the
    (height, width) of a static graph, or None when any padded size runs.
    """

    pad_multiple: int
    min_side: int
    fixed_size: Size | None

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(1,3,H,W) float32 RGB 0..255 pair -> (disparity, confidence), each (1,1,H,W) float32."""
        ...

    def describe(self) -> dict[str, Any]:
        """Facts for the prediction metadata: backend name, device, providers, ..."""
        ...


_LAZY = {"TorchBackend": ".torch_backend", "OrtBackend": ".ort_backend"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Backend", "BackendError", "OrtBackend", "Size", "TorchBackend"]
