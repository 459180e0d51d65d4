"""The PyTorch backend: an eval-mode LiteMatch run under ``torch.inference_mode``."""
from __future__ import annotations

import contextlib
from typing import Any

import numpy as np

from ..core import config
from ..core.extras import require
from ..core.precision import precision_note
from . import BackendError, check_precision

torch = require("torch", "the torch backend (backend='torch')")

from ..model import LiteMatch  # noqa: E402 (after the torch check, so a light install gets its message)

#: Autocast dtypes of the reduced precisions; f32 (and auto) run without autocast, exactly.
AUTOCAST = {"bf16": torch.bfloat16, "f16": torch.float16}


def torch_device(device: str | torch.device) -> torch.device:
    """`device` as a torch.device; 'cuda' without a usable GPU is a clear error."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise BackendError(f"invalid device {device!r} ({e}); use 'cpu' or 'cuda' (or 'cuda:N')") from None
    if dev.type not in ("cpu", "cuda"):
        raise BackendError(f"device {device!r} is not supported; use 'cpu' or 'cuda' (or 'cuda:N')")
    if dev.type == "cuda" and not torch.cuda.is_available():
        build = f"built for CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
        raise BackendError(f"device {device!r} was requested but torch sees no CUDA GPU (torch "
                           f"{torch.__version__}, {build}); use device='cpu', or install a CUDA build of torch "
                           "on a machine with an NVIDIA GPU")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise BackendError(f"device {device!r} does not exist: torch sees {torch.cuda.device_count()} GPU(s)")
    return dev


def preflight(device: str) -> None:
    torch_device(device)


class TorchBackend:
    """Runs `model` on `device`. Stateless per call, so one instance serves many threads.

    `threads` sets torch's intra-op thread count, which is process-wide in PyTorch (None: torch's own,
    which honours OMP_NUM_THREADS, as `core.hardware.env_threads` makes the graph runtimes do). Model and
    inputs use the channels-last memory format: oneDNN's depth-wise convolutions (every
    transformer block has two) run ~10x faster in it on CPU. `precision` "bf16" or "f16" runs
    the model under ``torch.autocast``; "f32" and "auto" run it in float32, unchanged.
    """

    pad_multiple = config.PAD_MULTIPLE
    min_side = config.MIN_SIDE
    fixed_size = None
    max_batch = None                 # any batch size runs

    def __init__(self, model: LiteMatch, device: str | torch.device = "cpu", threads: int | None = None,
                 precision: str = "auto"):
        precision = check_precision(precision, ("auto", "f32", *AUTOCAST), "the torch backend")
        self.precision = "f32" if precision == "auto" else precision
        if threads is not None:
            if threads < 1:
                raise BackendError(f"threads must be >= 1, got {threads}")
            torch.set_num_threads(threads)
        self.device = torch_device(device)
        self.model = model.to(self.device, memory_format=torch.channels_last).eval()

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.inference_mode(), self._autocast():
            disp, conf = self.model.infer(self._tensor(left), self._tensor(right))
        return disp.float().cpu().numpy(), conf.float().cpu().numpy()

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        dtype = AUTOCAST.get(self.precision)
        return contextlib.nullcontext() if dtype is None else torch.autocast(self.device.type, dtype=dtype)

    def _tensor(self, image: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(image).to(self.device).contiguous(memory_format=torch.channels_last)

    def describe(self) -> dict[str, Any]:
        cfg = self.model.cfg
        out = {"backend": "torch", "device": str(self.device), "providers": None, "precision": self.precision,
               "threads": torch.get_num_threads(), "variant": cfg.variant,
               "iters": cfg.ir_iters if cfg.variant == "ir" else None}
        note = precision_note("torch", self.precision)
        return out if note is None else {**out, "precision_note": note}
