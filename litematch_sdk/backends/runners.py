"""`litematch bench`'s runners, one per row of the backend table (`registry.BackendSpec.bench`).

A runner takes a `litematch_sdk.evaluation.latency.Measurement` (backend, precision, variant, iters, threads,
device and the artifact: a state dict for torch, the exported graph otherwise) and the (1,3,H,W)
pair, and returns the call that is timed: the serving path's backend, as `StereoMatcher` runs it.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def torch_runner(m: Any, left: np.ndarray, right: np.ndarray) -> Callable[[], Any]:
    """The serving path's torch backend (channels-last, inference mode), as StereoMatcher runs it."""
    import torch

    from ..model import build_model
    from .torch_backend import TorchBackend

    model = build_model(m.variant, m.iters)
    model.load_state_dict(torch.load(m.artifact, weights_only=True))
    backend = TorchBackend(model, m.device, m.threads, m.precision)
    return lambda: backend.run(left, right)     # returns numpy, so CUDA work has finished


def ort_runner(m: Any, left: np.ndarray, right: np.ndarray) -> Callable[[], Any]:
    """The serving path's onnxruntime backend, as StereoMatcher runs it."""
    from .ort_backend import OrtBackend

    backend = OrtBackend(Path(m.artifact), "cuda" if m.device == "cuda" else "cpu", m.threads, True)
    return lambda: backend.run(left, right)


def openvino_runner(m: Any, left: np.ndarray, right: np.ndarray) -> Callable[[], Any]:
    """The serving path's OpenVINO backend, compiled afresh (no blob cache) in `m.precision`."""
    from .openvino_backend import OpenVinoBackend

    backend = OpenVinoBackend(Path(m.artifact), m.precision, m.threads, cache_dir=None)
    return lambda: backend.run(left, right)
