"""Inference backends behind `StereoMatcher`: PyTorch, onnxruntime and OpenVINO.

A backend runs the network on one padded pair and reports the model facts the
pre-processing needs. ``TorchBackend`` reads them from `litematch_sdk.core.config`,
``OrtBackend`` and ``OpenVinoBackend`` from the ONNX graph's metadata. Importing this package
imports no runtime; the backend classes are loaded on first use.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from ..core.config import Size
from ..core.precision import PRECISIONS, canonical

if TYPE_CHECKING:
    from .openvino_backend import OpenVinoBackend
    from .ort_backend import OrtBackend
    from .torch_backend import TorchBackend

#: `PRECISIONS` (`litematch_sdk.core.precision`): what a caller may ask for. "auto" is each backend's fastest
#: choice within the accuracy contract: f32 (bf16 misses it on the shipped weights, so it is opt-in).
#: The `precision` an exported graph's metadata gives, in the names above.
GRAPH_PRECISIONS = {"fp32": "f32", "fp16": "f16"}


class BackendError(ValueError):
    """A backend that cannot be set up or cannot run an input; the message says how to fix it."""


class GraphLoadError(BackendError):
    """A runtime cannot read a graph file: it is corrupt, truncated or not an ONNX graph."""


@runtime_checkable
class Backend(Protocol):
    """What `StereoMatcher` needs from a backend.

    `pad_multiple` and `min_side` constrain the padded input; `fixed_size` is the
    (height, width) of a static graph, or None when any padded size runs.
    """

    pad_multiple: int
    min_side: int
    fixed_size: Size | None
    # Optional: `max_batch`, the batch a graph was exported with (None: any N per run). A backend
    # without it is given one pair per run.

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(1,3,H,W) float32 RGB 0..255 pair -> (disparity, confidence), each (1,1,H,W) float32."""
        ...

    def describe(self) -> dict[str, Any]:
        """Facts for the prediction metadata: backend name, device, providers, ..."""
        ...


def check_precision(precision: str, supported: tuple[str, ...], what: str) -> str:
    """`precision` in the SDK's spelling (fp32 -> f32, ...); a BackendError unless it is known and among
    those `what` (a backend) runs."""
    try:
        precision = canonical(precision)
    except ValueError as e:
        raise BackendError(str(e)) from None
    if precision not in supported:
        raise BackendError(f"{what} runs precision {' or '.join(supported)}, not {precision!r}; use "
                           "backend='openvino' (bf16 or f16 on the CPU) or backend='torch' (bf16/f16 autocast)")
    return precision


def __getattr__(name: str) -> Any:
    """The backend classes of the registry's table, imported on first use."""
    from importlib import import_module

    registry = import_module(f"{__name__}.registry")
    for spec in registry.BACKENDS:
        if spec.cls == name:
            return getattr(registry.module(spec), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["PRECISIONS", "Backend", "BackendError", "GraphLoadError", "OpenVinoBackend", "OrtBackend",
           "TorchBackend", "check_precision"]
