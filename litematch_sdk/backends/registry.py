"""The backend table: every fact about each runtime, in one place.

``backend="auto"`` (`auto_backend`), opening a graph (`open_graph`), the pre-flight check before
weights load (`preflight`), `litematch bench` (its runners and the backends it times) and the CLI's
``--backend`` choices and help all read `BACKENDS`, as ultralytics' ``export_formats()`` feeds both
its exporter and ``AutoBackend``. Adding a runtime is one row here and one module in this package
that defines the row's class, ``open_graph(path, request)`` (graph runtimes) and ``preflight(device)``,
plus its bench runner (see `litematch_sdk.backends.runners`).

The row order is the order ``auto`` prefers on a device: OpenVINO, then onnxruntime, then torch.
Importing this module imports no runtime.
"""
from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import BackendError


@dataclass(frozen=True)
class BackendSpec:
    """One runtime: where it lives and what it can do."""

    name: str                      # the ``backend=`` value
    module: str                    # module of this package holding `cls`, `preflight` and `open_graph`
    cls: str
    devices: tuple[str, ...]       # device kinds it runs on
    precisions: tuple[str, ...]    # compute precisions it runs ("auto" is its own choice)
    needs_graph: bool              # runs an exported ONNX graph (else the torch model itself)
    probe: str                     # the module whose presence says the runtime is installed
    install: str                   # how to install it
    bench: str                     # its runner in `litematch_sdk.backends.runners`
    summary: str                   # one line for the CLI help
    auto_precision: str | None = None   # what precision="auto" computes in (None: the graph's own precision)
    takes_providers: bool = False  # onnxruntime's execution providers pick it under "auto"
    bench_reference: bool = False  # `litematch bench` gives every other row's speed against its f32 row


BACKENDS: tuple[BackendSpec, ...] = (
    BackendSpec("openvino", "openvino_backend", "OpenVinoBackend", ("cpu",), ("auto", "bf16", "f16", "f32"),
                needs_graph=True, probe="openvino",
                install="pip install 'litematch-sdk[openvino]' (or pip install openvino)",
                bench="openvino_runner", auto_precision="f32",
                summary="the exported graph on Intel's CPU runtime (f32; bf16 opt-in where native)"),
    BackendSpec("onnxruntime", "ort_backend", "OrtBackend", ("cpu", "cuda"), ("auto", "f32"),
                needs_graph=True, probe="onnxruntime",
                install="pip install onnxruntime (or onnxruntime-gpu for CUDA)",
                bench="ort_runner", summary="the exported graph; CUDA / TensorRT providers on a GPU",
                takes_providers=True, bench_reference=True),
    BackendSpec("torch", "torch_backend", "TorchBackend", ("cpu", "cuda"), ("auto", "bf16", "f16", "f32"),
                needs_graph=False, probe="torch", install="pip install 'litematch-sdk[torch]'",
                bench="torch_runner", summary="the PyTorch model (checkpoints, random weights, autocast)",
                auto_precision="f32",
                bench_reference=True),
)
#: The ``backend=`` value that picks a runtime by the table (`auto_backend`).
AUTO = "auto"


def names() -> tuple[str, ...]:
    """The runtimes' names, the most general first: torch, onnxruntime, openvino (the order of the
    docs, the CLI choices and `litematch bench`'s rows)."""
    return tuple(s.name for s in reversed(BACKENDS))


def choices() -> tuple[str, ...]:
    """What ``backend=`` accepts: "auto" and every runtime."""
    return (AUTO, *names())


def devices() -> tuple[str, ...]:
    """Every device kind some runtime runs on."""
    return tuple(dict.fromkeys(d for s in BACKENDS for d in s.devices))


def spec(name: str) -> BackendSpec:
    for s in BACKENDS:
        if s.name == name:
            return s
    raise BackendError(f"unknown backend {name!r}; use one of {', '.join(choices())}")


def graph_backends() -> tuple[str, ...]:
    """The runtimes that run an exported graph."""
    return tuple(n for n in names() if spec(n).needs_graph)


def help_text() -> str:
    """The CLI's ``--backend`` help, from the table."""
    cpu = ", else ".join(s.name for s in BACKENDS if "cpu" in s.devices)
    cuda = " or ".join(s.name for s in BACKENDS if "cuda" in s.devices)
    return f"auto: {cpu} on CPU; {cuda} on CUDA. " + "; ".join(f"{s.name}: {s.summary}" for s in BACKENDS) + "."


def device_kind(device: Any) -> str:
    return str(device).split(":")[0]


def module(s: BackendSpec) -> Any:
    return importlib.import_module(f"{__package__}.{s.module}")


def installed(s: BackendSpec) -> bool:
    return importlib.util.find_spec(s.probe) is not None


def available(s: BackendSpec, kind: str) -> bool:
    """Whether `s` is installed and can run on devices of `kind` here (a backend module may define
    ``runs_on(kind)`` for what its device list alone cannot say, e.g. onnxruntime's GPU providers)."""
    if kind not in s.devices or not installed(s):
        return False
    runs_on: Callable[[str], bool] | None = getattr(module(s), "runs_on", None)
    return runs_on is None or runs_on(kind)


def auto_backend(device: str, *, graph: bool, random_init: bool, precision: str = "auto",
                 providers: Any = None) -> str:
    """The backend ``backend="auto"`` runs (the README's table).

    The first row of `BACKENDS` that runs on `device`, is available and computes in `precision`:
    on CPU OpenVINO if installed, else onnxruntime, else torch (on every CPU class measured, the backend
    of its `litematch_sdk.core.precision.auto_choice`, which tests/test_precision_contract.py holds to);
    on CUDA onnxruntime when it has the CUDA or TensorRT provider, else torch. Random weights run on torch
    (they are never exported to the cache); a given ``.onnx`` `graph` runs on a graph runtime only;
    asking for onnxruntime `providers` picks it.
    """
    if providers is not None and (graph or not random_init):
        return next(s.name for s in BACKENDS if s.takes_providers)
    kind = "cuda" if device_kind(device) == "cuda" else "cpu"     # another device fails when opened
    rows = [s for s in BACKENDS if kind in s.devices
            and (s.needs_graph if graph else not (random_init and s.needs_graph))]
    for s in rows:
        if precision in s.precisions and available(s, kind):
            return s.name
    return rows[-1].name


def preflight(name: str, device: str) -> None:
    """Fail before loading weights when backend `name` cannot run at all (not installed, no device)."""
    module(spec(name)).preflight(device)


def check_device(name: str, device: str) -> None:
    """A clear error when runtime `name` does not run on `device`."""
    s = spec(name)
    if device_kind(device) not in s.devices:
        others = " / ".join(repr(o.name) for o in BACKENDS if device_kind(device) in o.devices)
        raise BackendError(f"the {name} backend runs on the {' or '.join(d.upper() for d in s.devices)}, "
                           f"not {device!r}; use device={s.devices[0]!r}, or backend={others} for "
                           f"{device_kind(device).upper()}")


@dataclass(frozen=True)
class GraphRequest:
    """How to open an exported graph: the runtime options every graph backend is given."""

    device: str = "cpu"
    precision: str = "auto"
    threads: int | None = None
    providers: str | Sequence[str] | None = None
    strict_providers: bool = False


def open_graph(name: str, path: Path, request: GraphRequest) -> Any:
    """Runtime `name` (a graph runtime) over the graph at `path`."""
    s = spec(name)
    if not s.needs_graph:
        raise BackendError(f"{path} is an exported ONNX graph, which {' or '.join(graph_backends())} run, "
                           f"not {name}")
    check_device(name, request.device)
    return module(s).open_graph(path, request)


def bench_references() -> tuple[str, ...]:
    """The backends `litematch bench` compares every other row's speed with."""
    return tuple(n for n in names() if spec(n).bench_reference)


def bench_runner(name: str) -> Callable[..., Any]:
    """`litematch bench`'s runner for backend `name`: (measurement, left, right) -> a timed callable."""
    from . import runners

    return getattr(runners, spec(name).bench)
