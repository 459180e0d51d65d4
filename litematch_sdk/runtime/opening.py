"""Choosing and opening the backend a `StereoMatcher` runs: one typed `OpenRequest` in, a backend and
its weights facts out.

The graph is the ``.onnx`` given, or the one exported once from trained weights into
``<home>/onnx/<key>.onnx`` (``<home>`` as in `litematch_sdk.io.cache.home_dir`: ``$LITEMATCH_HOME``,
else ``~/.cache/litematch``), used only after it proves it belongs to the checkpoint. Random-init
weights (never cached) run on torch unless a graph runtime is asked for. A manifest name whose entry
lists an exported graph (`litematch_sdk.weights.graph`, shipped for the released checkpoints) runs
that graph, checked against the entry, with no export step and without torch: what a light install
runs. Which runtime runs what comes from the backend table (`litematch_sdk.backends.registry`).
"""
from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..backends import PRECISIONS, Backend, BackendError, check_precision, registry
from ..backends.registry import GraphRequest, auto_backend
from ..core.caller import warn
from ..core.extras import require

PathLike = str | os.PathLike
Facts = dict[str, Any]           # model, weights_path, weights_sha256, random_init: for the metadata
_LOG = logging.getLogger(__name__)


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
        if self.backend != registry.AUTO:
            registry.spec(self.backend)
        return replace(self, precision=check_precision(self.precision, PRECISIONS, "StereoMatcher"))

    @property
    def is_graph(self) -> bool:
        return isinstance(self.model, (str, os.PathLike)) and Path(self.model).suffix.lower() == ".onnx"

    def graph(self) -> GraphRequest:
        return GraphRequest(self.device, self.precision, self.threads, self.providers, self.strict_providers)

    def auto(self, *, graph: bool) -> str:
        """The runtime: the one named, or the table's choice for "auto"."""
        if self.backend != registry.AUTO:
            return self.backend
        return auto_backend(self.device, graph=graph, random_init=self.random_init and not graph,
                            precision=self.precision, providers=self.providers)


def open_backend(request: OpenRequest) -> tuple[Backend, Facts]:
    """The backend `request` asks for, and the facts about its weights."""
    request = request.checked()
    return _open_graph_file(request) if request.is_graph else _open_checkpoint(request)


def _open_graph_file(req: OpenRequest) -> tuple[Backend, Facts]:
    if req.backend != registry.AUTO and not registry.spec(req.backend).needs_graph:
        first, *others = registry.graph_backends()
        raise BackendError(f"{req.model} is an exported ONNX graph, which only {first} runs (or {', '.join(others)}); "
                           f"use backend='auto', {', '.join(repr(r) for r in (first, *others))}, or pass the "
                           f"checkpoint (.pt) to use {req.backend}")
    if req.random_init:
        raise BackendError(f"random_init does not apply to {req.model}: an ONNX graph carries its own weights")
    impl = registry.open_graph(req.auto(graph=True), Path(req.model), req.graph())
    for key, want in (("variant", req.variant), ("iters", req.iters)):
        if want is not None and impl.meta.get(key) != want:
            raise BackendError(f"{req.model} was exported with {key}={impl.meta.get(key)!r}, not {want!r}; "
                               f"re-export the checkpoint with that {key}, or drop {key}")
    return impl, {"model": str(req.model), "weights_path": None}


def _weights_facts(info: Any) -> Facts:
    return {"model": info.name, "weights_path": None if info.path is None else str(info.path),
            "weights_sha256": info.sha256, "random_init": info.random_init}


def _export_random(net: Any, workdir: Path, info: Any) -> Path:
    from ..exporting.cache import say_notice
    from ..exporting.export import export_onnx

    path = workdir / "random_init.onnx"
    say_notice(net, info.iters)
    _LOG.info("exporting the random-init %s model to ONNX (this can take a few minutes)", info.variant)
    export_onnx(net, path, dynamic=True, weights_sha256=None, iters=info.iters, random_init=True)
    return path


def _graph_of(net: Any, info: Any, workdir: Path) -> Path:
    """The exported graph of `net`: verified from the cache for trained weights, in `workdir` for random ones."""
    if info.random_init:
        return _export_random(net, workdir, info)
    from ..exporting.cache import cached_graph

    return cached_graph(net, weights_sha256=info.sha256, variant=info.variant, iters=info.iters)


def _shipped_graph(req: OpenRequest) -> dict[str, Any] | None:
    """The manifest entry of `req.model` when its exported graph (listed in the entry) is to run instead
    of its checkpoint: not for a runtime without graphs, random weights or another IR iteration count,
    and under "auto" only where auto would not pick torch anyway, unless torch is not installed."""
    from ..weights import graph_entry

    if req.random_init or (req.backend != registry.AUTO and not registry.spec(req.backend).needs_graph):
        return None
    entry = graph_entry(req.model)
    if entry is None or req.iters not in (None, entry["graph"]["iters"]):
        return None
    if req.backend == registry.AUTO:
        kind = registry.spec(req.auto(graph=False))
        if not kind.needs_graph and registry.installed(kind):
            return None
    return entry


def _open_shipped_graph(entry: dict[str, Any], req: OpenRequest) -> tuple[Backend, Facts]:
    """Run `entry`'s exported graph, verified against the manifest (size, sha256) and its metadata
    against the entry's checkpoint."""
    from ..weights import check_graph_metadata, fetch_graph

    path = fetch_graph(entry)
    impl, _ = _open_graph_file(replace(req, model=path, iters=None, random_init=False))
    check_graph_metadata(impl.meta, entry, path)
    return impl, {"model": entry["name"], "weights_path": None, "weights_sha256": entry["sha256"],
                  "random_init": False}


def _torch_purpose(req: OpenRequest) -> str:
    """What needs torch when a checkpoint runs without its exported graph (for the missing-torch error)."""
    if req.backend == "torch":
        return "backend='torch'"
    if req.random_init:
        return "random_init=True (an untrained model is built in torch)"
    if req.iters is not None:
        return (f"running {req.model!r} with iters={req.iters} (an exported graph has its iteration count fixed; "
                "`litematch weights list --json` shows the shipped graph's)")
    return (f"running the checkpoint {req.model!r} (its manifest entry lists no exported graph; pass an exported "
            ".onnx graph to run without torch)")


def _open_checkpoint(req: OpenRequest) -> tuple[Backend, Facts]:
    shipped = _shipped_graph(req)
    if shipped is not None:
        return _open_shipped_graph(shipped, req)
    require("torch", _torch_purpose(req))
    from ..backends.torch_backend import TorchBackend
    from ..weights import load_model

    if req.backend != registry.AUTO:
        registry.preflight(req.backend, req.device)
    kind = req.auto(graph=False)
    net, info = load_model(req.model, variant=req.variant, iters=req.iters, random_init=req.random_init)
    facts = _weights_facts(info)
    if not registry.spec(kind).needs_graph:
        return TorchBackend(net, req.device, req.threads, req.precision), facts
    with tempfile.TemporaryDirectory(prefix="litematch-") as workdir:
        try:
            graph = _graph_of(net, info, Path(workdir))
        except Exception as e:       # exporting can fail in many torch/onnx ways; auto falls back to torch
            if req.backend != registry.AUTO:
                raise BackendError(f"exporting {info.name} to ONNX failed ({type(e).__name__}: {e}); "
                                   "use backend='torch'") from e
            warn(f"could not export {info.name} to ONNX ({type(e).__name__}: {e}); using the torch backend")
            return TorchBackend(net, req.device, req.threads, req.precision), facts
        return _open_exported(kind, graph, net, info, Path(workdir), req), facts


def _open_exported(kind: str, graph: Path, net: Any, info: Any, workdir: Path, req: OpenRequest) -> Backend:
    """Runtime `kind` over the exported `graph`; a verified graph the runtime cannot read is rebuilt once."""
    from ..backends import GraphLoadError

    try:
        return registry.open_graph(kind, graph, req.graph())
    except GraphLoadError as e:
        if info.random_init:
            raise
        from ..exporting.cache import record_path
        from ..io.cache import discard, warn_discarded

        warn_discarded("ONNX graph", graph, str(e), "exporting the checkpoint again")
        discard(graph, record_path(graph))
        return registry.open_graph(kind, _graph_of(net, info, workdir), req.graph())
