"""From what `StereoMatcher(...)` was asked (`OpenRequest`) to one frozen decision (`OpenPlan`): which
runtime runs, from which source (a given graph, the graph a manifest entry ships, the cached export of a
checkpoint, a random-init export, or torch on the checkpoint), in which precision on which device, and
why. `litematch_sdk.runtime.opening` carries the plan out without deciding again; `litematch info
--open` prints it and every result's metadata holds it (``open_plan``). Planning loads no weights
and imports no runtime.
"""
from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..core.precision import auto_choice
from . import PRECISIONS, BackendError, check_precision, registry
from .registry import AUTO, GraphRequest

PathLike = str | os.PathLike
#: Where the network comes from, in the order they are tried.
SOURCES = ("given graph", "shipped graph", "cached export", "random-init export", "torch")


@dataclass(frozen=True)
class OpenRequest:
    """Everything `StereoMatcher(...)` was asked for, checked once (`checked`)."""

    model: PathLike = "base"
    backend: str = "auto"
    device: str = "cpu"
    variant: str | None = None
    iters: int | None = None
    precision: str = "auto"
    providers: str | Sequence[str] | None = None
    threads: int | None = None
    strict_providers: bool = False
    random_init: bool = False

    def checked(self) -> OpenRequest:
        """This request with a known backend and the precision in the one spelling, or a BackendError."""
        if self.backend != AUTO:
            registry.spec(self.backend)
        return replace(self, precision=check_precision(self.precision, PRECISIONS, "StereoMatcher"))

    @property
    def is_graph(self) -> bool:
        return isinstance(self.model, (str, os.PathLike)) and Path(self.model).suffix.lower() == ".onnx"

    def auto(self, *, graph: bool) -> str:
        """The runtime: the one named, or the table's choice for "auto"."""
        if self.backend != AUTO:
            return self.backend
        return registry.auto_backend(self.device, graph=graph, random_init=self.random_init and not graph,
                                     precision=self.precision, providers=self.providers)


@dataclass(frozen=True)
class OpenPlan:
    """The decision: `runtime` runs the network from `source` (one of `SOURCES`) in `precision` (what the
    runtime is given: "auto" made concrete where its table row says what auto is) on `device`; `why`
    says how each was chosen. `entry` is the manifest entry of a shipped graph."""

    runtime: str
    source: str
    precision: str
    device: str
    why: str
    request: OpenRequest
    entry: dict[str, Any] | None = None

    def graph_request(self) -> GraphRequest:
        r = self.request
        return GraphRequest(self.device, self.precision, r.threads, r.providers, r.strict_providers)

    def as_dict(self) -> dict[str, str]:
        """The decision for metadata and `litematch info`."""
        return {"runtime": self.runtime, "source": self.source, "precision": self.precision, "device": self.device,
                "why": self.why}

    def fell_back(self, error: Exception) -> OpenPlan:
        """This plan after exporting failed under "auto": torch runs the checkpoint itself."""
        return replace(self, runtime="torch", source="torch", precision=_precision("torch", self.request.precision),
                       why=f"{self.why}; exporting failed ({type(error).__name__}), so torch runs the checkpoint")


def plan(request: OpenRequest) -> OpenPlan:
    """The one decision for `request` (a BackendError when it cannot run as asked)."""
    req = request.checked()
    if req.is_graph:
        return _given_graph(req)
    entry = _shipped_entry(req)
    if entry is not None:
        runtime = req.auto(graph=True)
        why = (f"{entry['name']}'s manifest entry ships a verified exported graph ({entry['graph']['file']}), run "
               f"without torch or an export; {_runtime_why(req, runtime)}")
        return OpenPlan(runtime, "shipped graph", _precision(runtime, req.precision, graph_fp32=True), req.device,
                        why, req, entry)
    runtime = req.auto(graph=False)
    if not registry.spec(runtime).needs_graph:
        why = f"{_no_graph_why(req)}; {_runtime_why(req, runtime)}"
        return OpenPlan(runtime, "torch", _precision(runtime, req.precision), req.device, why, req)
    if req.random_init:
        why = f"random weights are exported to a temporary graph (never cached); {_runtime_why(req, runtime)}"
        return OpenPlan(runtime, "random-init export", _precision(runtime, req.precision, graph_fp32=True),
                        req.device, why, req)
    why = (f"{_no_graph_why(req)}: its graph is exported once into <home>/onnx and reused after it verifies; "
           f"{_runtime_why(req, runtime)}")
    return OpenPlan(runtime, "cached export", _precision(runtime, req.precision, graph_fp32=True), req.device,
                    why, req)


def _given_graph(req: OpenRequest) -> OpenPlan:
    if req.backend != AUTO and not registry.spec(req.backend).needs_graph:
        first, *others = registry.graph_backends()
        raise BackendError(f"{req.model} is an exported ONNX graph, which only {first} runs (or {', '.join(others)}); "
                           f"use backend='auto', {', '.join(repr(r) for r in (first, *others))}, or pass the "
                           f"checkpoint (.pt) to use {req.backend}")
    if req.random_init:
        raise BackendError(f"random_init does not apply to {req.model}: an ONNX graph carries its own weights")
    runtime = req.auto(graph=True)
    return OpenPlan(runtime, "given graph", _precision(runtime, req.precision), req.device,
                    f"{req.model} is an exported .onnx graph; {_runtime_why(req, runtime)}", req)


def _precision(runtime: str, precision: str, graph_fp32: bool = False) -> str:
    """`precision` as the runtime is to be given it: "auto" becomes this CPU class's measured precision
    where its `auto_choice` is this runtime, else the row's `auto_precision` (for a runtime that computes
    in its graph's precision, f32 when the graph is known to be f32)."""
    if precision != "auto":
        return precision
    row, measured = registry.spec(runtime), auto_choice()
    if measured.backend == runtime and measured.precision in row.precisions:   # this CPU class's measured choice
        return measured.precision
    return row.auto_precision or ("f32" if graph_fp32 else "auto")


def _runtime_why(req: OpenRequest, runtime: str) -> str:
    if req.backend != AUTO:
        return f"backend={runtime!r} was asked for"
    if req.providers is not None:
        return f"onnxruntime providers were given, so {runtime} runs it"
    if req.random_init and not req.is_graph:
        return f"auto runs random weights on {runtime}"
    return f"auto picked {runtime}, the first runtime of the backend table installed for {req.device}"


def _no_graph_why(req: OpenRequest) -> str:
    """Why the checkpoint runs rather than a shipped graph."""
    if req.random_init:
        return "random weights are built in torch"
    if req.iters is not None:
        return f"{req.model!r} runs as a checkpoint at iters={req.iters} (a shipped graph has its count fixed)"
    if req.backend != AUTO and not registry.spec(req.backend).needs_graph:
        return f"{req.model!r} runs as a checkpoint ({req.backend} runs no graph)"
    return f"{req.model!r} runs as a checkpoint (it ships no exported graph, or no graph runtime is installed)"


def _shipped_entry(req: OpenRequest) -> dict[str, Any] | None:
    """The manifest entry of `req.model` when its exported graph (listed in the entry) is to run instead
    of its checkpoint: not for a runtime without graphs, random weights or another IR iteration count,
    and under "auto" only where auto would not pick torch anyway, unless torch is not installed."""
    from ..weights import graph_entry

    if req.random_init or (req.backend != AUTO and not registry.spec(req.backend).needs_graph):
        return None
    entry = graph_entry(req.model)
    if entry is None or req.iters not in (None, entry["graph"]["iters"]):
        return None
    if req.backend == AUTO:
        kind = registry.spec(req.auto(graph=False))
        if not kind.needs_graph and registry.installed(kind):
            return None
    return entry
