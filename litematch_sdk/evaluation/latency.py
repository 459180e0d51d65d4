"""Latency benchmark of the LiteMatch network on the torch, onnxruntime and OpenVINO backends (and SGBM).

Method, so each number can be read without the code:

- The models are randomly initialised: latency does not depend on the weights' values. Every
  backend runs the deployment form `LiteMatch.infer` (disparity and confidence), as
  `StereoMatcher` does; onnxruntime and OpenVINO run the one graph `export_onnx(dynamic=True)`
  wrote. Each row names its compute precision: OpenVINO is measured in bf16 (where the CPU has
  it natively) and f32 unless one precision is asked for; ``setup_ms`` is the backend's start
  (OpenVINO: compiling, without a blob cache).
- The input is one rendered synthetic pair (`render_pair(0, H, W)`); H and W must be multiples
  of 32 because the network itself is timed (no padding or resizing).
- Each (backend, size) is measured in a fresh ``python -m litematch_sdk.evaluation.latency`` process, so
  memory peaks are per measurement. After setup (imports, model or session, input) the kernel's
  peak-RSS mark is reset (``/proc/self/clear_refs``), `warmup` untimed and `runs` timed calls
  follow, and ``peak_mem_mb`` is the process's VmHWM over those calls: resident runtime, weights
  and activations. Where the reset is not allowed it is the whole-process peak (``peak_mem_method``).
- MACs are counted once per size by `torch.utils.flop_counter.FlopCounterMode` on the meta
  device (matmul, convolution and attention ops; MACs = FLOPs / 2).
- The compute floor is this machine's measured float32 matmul throughput with the same thread
  count (`matmul_gmac_per_s`); ``floor_ms = MACs / throughput``, ``ratio_to_floor = median / floor``.
- Other processes slow every number down (5-10x under training), so a run on a machine whose
  1-minute load average is above `QUIET_LOAD` measures with a loud warning, recorded in each row's
  ``machine["load_warning"]`` (``strict`` refuses to start instead). Each row's ``machine`` records
  the load averages at start and end, the CPU model, its speed flags (AVX2, AVX-512*, AMX*,
  AVX-VNNI) and the thread count.
"""
from __future__ import annotations

import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..backends import registry
from ..backends.registry import bench_runner
from ..core.config import PAD_MULTIPLE
from ..core.hardware import load_average
from .latency_machine import QUIET_LOAD, load_problem, machine_info  # noqa: F401
from .latency_report import SGBM, add_latency_exponents, add_speed_ratios, latency_exponent, plot_latency  # noqa: F401

#: The backends timed, from the backend table (`litematch_sdk.backends.registry`).
BACKENDS = registry.names()
ROW_KEYS = ("backend", "precision", "variant", "iters", "size", "median_ms", "p90_ms", "fps", "peak_mem_mb")
WEIGHTS_NOTE = "random init (timing only: latency does not depend on weight values)"
MATMUL_N = 2048

Size = tuple[int, int]


class BenchError(ValueError):
    """A benchmark that cannot run as asked; the message says how to fix it."""


# --------------------------------------------------------------------------- sizes

def parse_size(text: str) -> Size:
    """``"384x1248"`` -> (384, 1248): height x width in pixels."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if m is None or min(int(m[1]), int(m[2])) < 1:
        raise ValueError(f"invalid size {text!r}; write HEIGHTxWIDTH with positive integers, e.g. 384x1248")
    return int(m[1]), int(m[2])


def format_size(size: Size) -> str:
    return f"{size[0]}x{size[1]}"


def check_network_size(size: Size) -> None:
    """The benchmark times the bare network, which needs H, W multiples of 32."""
    if size[0] % PAD_MULTIPLE or size[1] % PAD_MULTIPLE:
        up = tuple(-(-s // PAD_MULTIPLE) * PAD_MULTIPLE for s in size)
        raise BenchError(f"size {format_size(size)}: the benchmark runs the network unpadded, so H and W must be "
                         f"multiples of {PAD_MULTIPLE}; use e.g. {format_size(up)}")


# --------------------------------------------------------------------------- machine facts

def check_quiet(strict: bool, log: Callable[[str], None] = lambda _: None
                ) -> tuple[tuple[float, ...] | None, str | None]:
    """The load averages now and what is wrong with measuring at them (None on a quiet machine): a
    loud warning, or with `strict` a BenchError above `QUIET_LOAD`."""
    load = load_average()
    said = load_problem(load)
    if said is None:
        return load, None
    if load is not None and strict:
        raise BenchError(f"{said}. Wait for a quiet machine (pause training, other benchmarks), or drop --strict "
                         "to measure anyway (each row then records the load and this warning)")
    log(f"WARNING: {said}" + ("" if load is None else "; measuring anyway, each row records the load "
                                                    "(--strict refuses to start instead)"))
    return load, said


def check_device(device: str, backends: Sequence[str]) -> None:
    """Raise a BenchError unless `device` can run every backend of `backends`."""
    if device not in registry.devices():
        raise BenchError(f"unknown device {device!r}; choose one of {', '.join(registry.devices())}")
    if device != "cuda":
        return
    import torch

    if not torch.cuda.is_available():
        raise BenchError("--device cuda: CUDA is not available (this torch build is CPU-only or no GPU is visible); "
                         "use --device cpu or install a CUDA build of torch")
    for b in backends:
        if "cuda" not in registry.spec(b).devices:
            raise BenchError(f"--device cuda: the {b} backend runs on the CPU; benchmark it with --device cpu")
    if "onnxruntime" in backends:
        import onnxruntime

        if "CUDAExecutionProvider" not in onnxruntime.get_available_providers():
            raise BenchError("--device cuda: onnxruntime has no CUDAExecutionProvider; install onnxruntime-gpu "
                             "or benchmark onnxruntime with --device cpu")


def matmul_gmac_per_s(threads: int, device: str = "cpu", n: int = MATMUL_N, repeats: int = 5) -> float:
    """Measured float32 matmul throughput (GMAC/s): median of `repeats` timed n x n products."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        a, b = (torch.rand(n, n, device=device) for _ in range(2))
        times = []
        for _ in range(repeats + 1):                # the first product is an untimed warm-up
            t0 = time.perf_counter()
            torch.mm(a, b)
            if device == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(old)
    return n ** 3 / float(np.median(times[1:])) / 1e9


def count_macs(variant: str, iters: int | None, size: Size) -> int:
    """Multiply-accumulates of one forward pass at `size`, counted on the meta device."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from ..model import build_model

    with torch.device("meta"):
        model = build_model(variant, iters).eval()
        x = torch.zeros(1, 3, *size)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model.infer(x, x)
    return counter.get_total_flops() // 2


# --------------------------------------------------------------------------- one measurement (child process)

@dataclass(frozen=True)
class Measurement:
    """What one fresh process measures: `artifact` is the state dict (torch) or .onnx file."""

    backend: str
    precision: str | None            # None for SGBM (integer arithmetic)
    variant: str
    iters: int | None
    size: Size
    warmup: int
    runs: int
    threads: int
    device: str
    artifact: str | None


def _sgbm_runner(m: Measurement, left: np.ndarray, right: np.ndarray) -> Callable[[], Any]:
    import cv2

    from .baselines import sgbm_disparity

    cv2.setNumThreads(m.threads)
    return lambda: sgbm_disparity(left, right)


def _runner(m: Measurement) -> Callable[[], Any]:
    from ..data.synthetic import render_pair

    pair = render_pair(0, *m.size)
    if m.backend == SGBM:
        return _sgbm_runner(m, pair.left, pair.right)
    left, right = (np.ascontiguousarray(a.transpose(2, 0, 1)[None], dtype=np.float32) for a in (pair.left, pair.right))
    return bench_runner(m.backend)(m, left, right)


def _rss_mb(field: str) -> float:
    """VmHWM / VmRSS of this process in MB; without /proc, ru_maxrss (the process's peak, KB on Linux)."""
    try:
        m = re.search(rf"^{field}:\s*(\d+) kB", Path("/proc/self/status").read_text(), re.M)
    except OSError:
        m = None
    kb = int(m[1]) if m else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024.0


def _reset_peak_rss() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        return False
    return True


def measure(m: Measurement) -> dict[str, Any]:
    """Set up `m`'s backend, reset the RSS peak, run warmup + timed runs; times in ms and memory."""
    t0 = time.perf_counter()
    run = _runner(m)
    setup_ms = (time.perf_counter() - t0) * 1000.0
    setup_mb = _rss_mb("VmRSS")
    reset = _reset_peak_rss()
    for _ in range(m.warmup):
        run()
    times = []
    for _ in range(m.runs):
        t0 = time.perf_counter()
        run()
        times.append((time.perf_counter() - t0) * 1000.0)
    out = {"times_ms": times, "peak_mem_mb": _rss_mb("VmHWM"), "setup_rss_mb": setup_mb, "setup_ms": setup_ms,
           "peak_mem_method": "VmHWM over warmup+runs (reset after setup)" if reset
           else "whole-process peak RSS (setup included)"}
    if m.device == "cuda" and m.backend == "torch":
        import torch

        out["gpu_peak_mem_mb"] = torch.cuda.max_memory_allocated() / 2 ** 20
    return out


def _child_main(spec_path: str, out_path: str) -> None:
    spec = json.loads(Path(spec_path).read_text())
    result = measure(Measurement(**{**spec, "size": tuple(spec["size"])}))
    Path(out_path).write_text(json.dumps(result))


def measure_in_subprocess(m: Measurement, workdir: Path) -> dict[str, Any]:
    """`measure` in a fresh interpreter (same Python), so its memory peak is its own."""
    tag = f"{m.backend}-{m.precision}-{format_size(m.size)}"
    spec, out = workdir / f"{tag}.spec.json", workdir / f"{tag}.out.json"
    spec.write_text(json.dumps(asdict(m)))
    env = {**os.environ, "OMP_NUM_THREADS": str(m.threads)}
    proc = subprocess.run([sys.executable, "-m", __name__, str(spec), str(out)], capture_output=True, text=True,
                          env=env, check=False)
    if proc.returncode != 0:
        raise BenchError(f"the {m.backend} measurement at {format_size(m.size)} failed (exit {proc.returncode}):\n"
                         f"{proc.stderr[-3000:]}")
    return json.loads(out.read_text())


# --------------------------------------------------------------------------- the whole benchmark

@dataclass(frozen=True)
class BenchConfig:
    """What to benchmark; `threads` None means torch's default intra-op thread count."""

    variant: str = "base"
    iters: int | None = None
    backends: tuple[str, ...] = ("torch",)
    sizes: tuple[Size, ...] = ((384, 1248),)
    warmup: int = 3
    runs: int = 20
    threads: int | None = None
    device: str = "cpu"
    baseline_sgbm: bool = False
    precision: str = "auto"
    strict: bool = False             # refuse to start on a loaded machine instead of measuring with a warning


def _check_config(cfg: BenchConfig) -> None:
    from ..core.config import variant_config

    try:
        variant_config(cfg.variant, cfg.iters)
    except ValueError as e:
        raise BenchError(str(e)) from None
    unknown = [b for b in cfg.backends if b not in registry.names()]
    if unknown or not cfg.backends:
        raise BenchError(f"backends must be one or more of {', '.join(registry.names())}, got {list(cfg.backends)}")
    if cfg.runs < 1 or cfg.warmup < 0:
        raise BenchError(f"need runs >= 1 and warmup >= 0, got runs={cfg.runs}, warmup={cfg.warmup}")
    if cfg.threads is not None and cfg.threads < 1:
        raise BenchError(f"threads must be >= 1, got {cfg.threads}")
    for size in cfg.sizes:
        check_network_size(size)
    check_device(cfg.device, cfg.backends)


def targets(cfg: BenchConfig, log: Callable[[str], None] = lambda _: None) -> list[tuple[str, str]]:
    """The (backend, precision) rows `cfg` asks for. Precision "auto" gives torch and onnxruntime
    in f32 and OpenVINO in f32 (its auto) and, where native, in bf16 (opt-in: faster, outside the
    accuracy contract); a forced bf16 gives OpenVINO's f32 row where bf16 is not native (what the
    backend compiles there). OpenVINO missing is skipped when more
    than one backend was asked for, and an error when it alone was."""
    from ..backends import PRECISIONS, BackendError
    from ..backends.openvino_backend import compile_hint, has_openvino, native_bf16, shared_core

    if cfg.precision not in PRECISIONS:
        raise BenchError(f"unknown precision {cfg.precision!r}; use one of {', '.join(PRECISIONS)}")
    rows = []
    for backend in cfg.backends:
        if backend == "openvino":
            if not has_openvino() and len(cfg.backends) > 1:
                log("openvino is not installed: no openvino rows (pip install 'litematch-sdk[openvino]')")
                continue
            try:
                core = shared_core()
            except BackendError as e:
                raise BenchError(str(e)) from None
            native = native_bf16(core)
            if cfg.precision == "auto" and not native:
                log("no openvino bf16 row: this CPU has no native bf16 (AMX / AVX512-BF16); OpenVINO's auto "
                    "precision is f32 on every CPU")
            if cfg.precision == "bf16" and not native:
                log("openvino bf16 is measured in f32: this CPU has no native bf16 (AMX / AVX512-BF16), so "
                    "OpenVINO compiles a forced bf16 in f32 here")
            auto = (["bf16"] if native else []) + ["f32"]
            rows += [(backend, p) for p in (auto if cfg.precision == "auto" else [compile_hint(core, cfg.precision)])]
        elif cfg.precision in registry.spec(backend).precisions:
            rows.append((backend, "f32" if cfg.precision == "auto" else cfg.precision))
        else:
            others = [b.name for b in registry.BACKENDS if cfg.precision in b.precisions]
            raise BenchError(f"--precision {cfg.precision}: {backend} runs the f32 graph only; use --backend "
                             f"{' or '.join(others)}")
    return rows


def _artifacts(cfg: BenchConfig, workdir: Path, log: Callable[[str], None]) -> dict[str, str]:
    """One random-init model, saved as a state dict (torch) and exported once (onnxruntime, OpenVINO)."""
    import torch

    from ..model import build_model

    model = build_model(cfg.variant, cfg.iters).eval()
    paths = {}
    if "torch" in cfg.backends:
        paths["torch"] = str(workdir / "model.pt")
        torch.save(model.state_dict(), paths["torch"])
    graph_backends = registry.graph_backends()
    if set(graph_backends) & set(cfg.backends):
        from ..exporting.export import ExportError, export_onnx

        graph = str(workdir / "model.onnx")
        paths.update(dict.fromkeys(graph_backends, graph))
        log("exporting the model to ONNX (once, dynamic shapes) ...")
        try:
            export_onnx(model, graph, dynamic=True, verify=False)
        except (ExportError, ValueError) as e:
            raise BenchError(f"exporting the {cfg.variant} model to ONNX failed ({e}); "
                             "benchmark --backend torch instead") from e
    return paths


_MAC_KEYS = ("gmacs", "gmac_per_s", "floor_ms", "ratio_to_floor")


def _row(m: Measurement, result: dict[str, Any], macs: int | None, gmac_per_s: float,
         machine: dict[str, Any]) -> dict[str, Any]:
    """One JSON row; `macs` is None for SGBM, whose model and MAC keys are then None."""
    times = result["times_ms"]
    median = float(np.median(times))
    row = {"backend": m.backend, "precision": m.precision, "variant": m.variant, "iters": m.iters,
           "size": format_size(m.size), "pixels": m.size[0] * m.size[1], "median_ms": median,
           "p90_ms": float(np.percentile(times, 90)),
           "fps": 1000.0 / median, "peak_mem_mb": result["peak_mem_mb"], **dict.fromkeys(_MAC_KEYS),
           "matmul_gmac_per_s": gmac_per_s, "threads": m.threads, "device": m.device, "warmup": m.warmup,
           "runs": m.runs, "weights": WEIGHTS_NOTE, "machine": machine,
           **{k: v for k, v in result.items() if k not in ("times_ms", "peak_mem_mb")}, "times_ms": times}
    if macs is None:
        row.update(variant=None, iters=None, weights=None)
        return row
    gmacs = macs / 1e9
    floor_ms = gmacs / gmac_per_s * 1000.0
    row.update(gmacs=gmacs, gmac_per_s=gmacs / median * 1000.0, floor_ms=floor_ms, ratio_to_floor=median / floor_ms)
    return row


def run_bench(cfg: BenchConfig, log: Callable[[str], None] = lambda _: None) -> list[dict[str, Any]]:
    """Measure every (size, backend) of `cfg`, plus SGBM when asked; one row dict per measurement."""
    import torch

    _check_config(cfg)
    load, warning = check_quiet(cfg.strict, log)
    threads = cfg.threads or torch.get_num_threads()
    machine = {**machine_info(cfg.device, threads, load), "load_warning": warning}
    gmac_per_s = matmul_gmac_per_s(threads, cfg.device)
    log(f"matmul floor: {gmac_per_s:.1f} GMAC/s ({MATMUL_N}x{MATMUL_N} float32, {threads} threads, {cfg.device})")
    rows_wanted = targets(cfg, log) + ([(SGBM, None)] if cfg.baseline_sgbm else [])
    rows = []
    with tempfile.TemporaryDirectory(prefix="litematch-bench-") as tmp:
        paths = _artifacts(cfg, Path(tmp), log)
        for size in cfg.sizes:
            macs = count_macs(cfg.variant, cfg.iters, size)
            for backend, precision in rows_wanted:
                m = Measurement(backend, precision, cfg.variant, cfg.iters, size, cfg.warmup, cfg.runs, threads,
                                "cpu" if backend == SGBM else cfg.device, paths.get(backend))
                log(f"measuring {backend} ({precision}) at {format_size(size)} ...")
                result = measure_in_subprocess(m, Path(tmp))
                rows.append(_row(m, result, None if backend == SGBM else macs, gmac_per_s, machine))
    end = load_average()
    machine["loadavg_end"] = None if end is None else list(end)        # every row shares this dict
    add_speed_ratios(rows)
    add_latency_exponents(rows)
    return rows


if __name__ == "__main__":
    _child_main(*sys.argv[1:])
