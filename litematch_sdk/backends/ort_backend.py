"""The onnxruntime backend: an exported LiteMatch graph and the facts in its metadata.

Imports neither torch nor (until a backend is built) onnxruntime, so a deployment that
only runs ``.onnx`` graphs needs neither installed at import time.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..core.caller import warn
from ..core.hardware import env_threads
from . import GRAPH_PRECISIONS, BackendError, GraphLoadError, check_precision
from .graph_facts import first_line, graph_facts, run_error

CPU = "CPUExecutionProvider"
#: Short provider names accepted wherever providers are given; full names pass through.
PROVIDER_ALIASES = {
    "cpu": CPU,
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "trt": "TensorrtExecutionProvider",
    "rocm": "ROCMExecutionProvider",
    "directml": "DmlExecutionProvider",
    "dml": "DmlExecutionProvider",
    "coreml": "CoreMLExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
}
_INSTALL = {
    "CUDAExecutionProvider": "pip uninstall onnxruntime && pip install onnxruntime-gpu (needs CUDA and cuDNN)",
    "TensorrtExecutionProvider": "pip uninstall onnxruntime && pip install onnxruntime-gpu (needs TensorRT, "
                                 "CUDA and cuDNN)",
    "ROCMExecutionProvider": "install onnxruntime built with ROCm",
    "DmlExecutionProvider": "pip install onnxruntime-directml (Windows)",
    "CoreMLExecutionProvider": "use the standard onnxruntime wheel on macOS",
    "OpenVINOExecutionProvider": "pip install onnxruntime-openvino",
}
_GPU_PROVIDERS = ("CUDAExecutionProvider", "TensorrtExecutionProvider", "ROCMExecutionProvider")


class ProviderFallbackWarning(UserWarning):
    """An asked-for onnxruntime execution provider is missing, so CPU is used instead."""


def import_onnxruntime() -> Any:
    """The onnxruntime module, or a clear error saying how to install it."""
    try:
        import onnxruntime
    except ImportError:
        raise BackendError("the onnxruntime backend needs onnxruntime, which is not installed: pip install "
                           "onnxruntime (or onnxruntime-gpu for CUDA), or use backend='torch'") from None
    return onnxruntime


def gpu_providers() -> list[str]:
    """onnxruntime's TensorRT and CUDA providers present in this build (TensorRT first)."""
    import importlib.util

    if importlib.util.find_spec("onnxruntime") is None:
        return []
    import onnxruntime

    available = onnxruntime.get_available_providers()
    return [p for p in ("TensorrtExecutionProvider", "CUDAExecutionProvider") if p in available]


def runs_on(kind: str) -> bool:
    """CUDA needs a GPU provider in this onnxruntime build (for the backend registry's "auto")."""
    return kind != "cuda" or bool(gpu_providers())


def preflight(device: str) -> None:
    import_onnxruntime()


def default_providers(providers: str | Sequence[str] | None, device: str) -> str | Sequence[str]:
    """The providers asked for, else those of `device`: the GPU ones present for CUDA."""
    if providers is not None:
        return providers
    kind = str(device).split(":")[0]
    if kind not in ("cpu", "cuda"):
        raise BackendError(f"device {device!r} is not supported; use 'cpu' or 'cuda'")
    return (gpu_providers() or "cuda") if kind == "cuda" else kind


def open_graph(path: Path, request: Any) -> OrtBackend:
    """The registry's opener: `request` is a `registry.GraphRequest`."""
    return OrtBackend(path, default_providers(request.providers, request.device), request.threads,
                      request.strict_providers, request.precision)


def provider_names(providers: str | Sequence[str] | None) -> list[str]:
    """Full onnxruntime provider names for aliases such as 'cuda'; None means CPU only."""
    if providers is None:
        return [CPU]
    items = [providers] if isinstance(providers, str) else list(providers)
    out = []
    for p in items:
        name = PROVIDER_ALIASES.get(p.lower(), p)
        if not name.endswith("ExecutionProvider"):
            raise BackendError(f"unknown onnxruntime provider {p!r}; use one of {', '.join(PROVIDER_ALIASES)} "
                               "or a full name such as 'CUDAExecutionProvider'")
        if name not in out:
            out.append(name)
    return out


def _fallback(missing: list[str], available: Sequence[str], strict: bool) -> None:
    """Announce (warn, or raise when `strict`) that `missing` providers are not usable."""
    hints = "; ".join(f"for {m}: {_INSTALL.get(m, 'install an onnxruntime build that has it')}" for m in missing)
    msg = (f"onnxruntime provider(s) {', '.join(missing)} not available in this onnxruntime build "
           f"(available: {', '.join(available)}); ")
    if strict:
        raise BackendError(msg + f"refusing to fall back to {CPU} because strict_providers=True; {hints}")
    warn(msg + f"falling back to {CPU}. To use them, {hints}", ProviderFallbackWarning)    # at the caller's line


class OrtBackend:
    """Runs the LiteMatch graph at `path` with onnxruntime; `session.run` is thread-safe.

    Pre-processing facts (pad multiple, minimum side) come from the graph metadata. A
    static graph runs only at its exported size: an input that fits is padded up to it
    (edge replication, cropped back afterwards), a larger one is refused.
    """

    def __init__(self, path: str | Path, providers: str | Sequence[str] | None = None,
                 threads: int | None = None, strict: bool = False, precision: str = "auto"):
        ort = import_onnxruntime()
        from ..core.onnx_meta import read_metadata

        self.path = Path(path)
        if not self.path.is_file():
            raise BackendError(f"ONNX graph not found: {self.path}; check the path or export one with "
                               "`litematch export`")
        wanted = provider_names(providers)
        available = ort.get_available_providers()
        missing = [p for p in wanted if p not in available]
        if missing:
            _fallback(missing, available, strict)
        chosen = [p for p in wanted if p in available] + ([CPU] if CPU not in wanted else [])
        self.threads = env_threads() if threads is None else threads      # None: onnxruntime's one per core
        self.session = _session(ort, self.path, _options(ort, self.threads), chosen)
        dropped = [p for p in chosen if p not in self.session.get_providers()]
        if dropped:                  # present in the build but failed to load (e.g. CUDA libraries absent)
            _fallback(dropped, self.session.get_providers(), strict)
        facts = graph_facts(read_metadata(self.session), self.path, [i.name for i in self.session.get_inputs()],
                            [o.name for o in self.session.get_outputs()])
        self.meta = facts.meta
        self._inputs, self._outputs = facts.input_names, list(facts.output_names)
        self.pad_multiple, self.min_side, self.fixed_size = facts.pad_multiple, facts.min_side, facts.fixed_size
        self.max_batch = facts.batch
        self.precision = GRAPH_PRECISIONS.get(self.meta["precision"], self.meta["precision"])
        check_precision(precision, ("auto", self.precision),
                        f"onnxruntime with the {self.precision} graph {self.path}")

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        try:
            disp, conf = self.session.run(self._outputs, {self._inputs[0]: left, self._inputs[1]: right})
        except Exception as e:      # onnxruntime's run errors (Fail, InvalidArgument, ...) derive from Exception
            raise run_error(e, "onnxruntime", self.path, left) from None
        return disp, conf

    def describe(self) -> dict[str, Any]:
        providers = self.session.get_providers()
        return {"backend": "onnxruntime", "device": "cuda" if providers[0] in _GPU_PROVIDERS else "cpu",
                "providers": providers, "precision": self.precision, "graph": str(self.path),
                "dynamic": self.fixed_size is None, "threads": self.threads,
                **{k: self.meta.get(k) for k in ("variant", "iters", "weights_sha256", "random_init")}}


def _session(ort: Any, path: Path, options: Any, providers: list[str]) -> Any:
    try:
        return ort.InferenceSession(str(path), options, providers=providers)
    except Exception as e:          # onnxruntime's errors (InvalidProtobuf, Fail, ...) derive from Exception
        raise GraphLoadError(f"onnxruntime cannot load {path} ({first_line(e)}); the file is corrupt or not an ONNX "
                             "graph: export it again with `litematch export`") from None


def _options(ort: Any, threads: int | None) -> Any:
    """Session options. The CPU memory arena is off: at 384x1248 it raised peak RSS from 795 MB
    to 1,467 MB for the base graph at the same latency (the arena keeps every block it grew)."""
    opts = ort.SessionOptions()
    opts.enable_cpu_mem_arena = False
    if threads is not None:
        if threads < 1:
            raise BackendError(f"threads must be >= 1, got {threads}")
        opts.intra_op_num_threads = threads
    return opts

