"""What `litematch bench` records of the machine it measures on, and whether that machine is quiet
enough to measure: other processes slow every number down (5-10x under training)."""
from __future__ import annotations

import os
import platform
from typing import Any

from ..core.hardware import cpu_name, speed_flags

#: The highest 1-minute load average at which a benchmark measures without a warning (``strict``: at all).
QUIET_LOAD = 0.5


def load_problem(load: tuple[float, ...] | None) -> str | None:
    """What is wrong with measuring at `load` (1, 5, 15-minute averages), or None on a quiet machine."""
    if load is None:
        return "this OS reports no load average; make sure nothing else runs during the benchmark"
    if load[0] > QUIET_LOAD:
        return (f"the 1-minute load average is {load[0]:.2f}, above {QUIET_LOAD}: other processes slow every "
                "number down and the figures would not compare with a quiet run")
    return None


def machine_info(device: str, threads: int | None = None,
                 load: tuple[float, ...] | None = None) -> dict[str, Any]:
    """Hardware and software the numbers were measured on, with the load averages at start
    (``loadavg_end`` is filled in when the run ends)."""
    import cv2
    import onnxruntime
    import torch

    info = {"cpu": cpu_name(), "cpu_flags": speed_flags(), "cpu_count": os.cpu_count(), "threads": threads,
            "platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__,
            "onnxruntime": onnxruntime.__version__, "openvino": _openvino_version(), "opencv": cv2.__version__,
            "loadavg_start": None if load is None else list(load), "loadavg_end": None,
            "loadavg_1min": None if load is None else load[0]}
    if device == "cuda":
        info["gpu"] = torch.cuda.get_device_name()
    return info


def _openvino_version() -> str | None:
    from ..backends.openvino_backend import has_openvino

    if not has_openvino():
        return None
    import openvino

    return openvino.__version__
