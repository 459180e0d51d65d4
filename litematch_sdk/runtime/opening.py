"""Opening the backend a `StereoMatcher` runs: carry out the `OpenPlan` the backend table made of the
`OpenRequest` (`litematch_sdk.backends.planning.plan`), without deciding again.

Each source opens one way: a given ``.onnx`` on the plan's graph runtime (its variant and iters checked);
a manifest entry's shipped graph, checked against the entry, with no export step and without torch
(what a light install runs); a checkpoint's graph, exported once into ``<home>/onnx/<key>.onnx`` and
used only after it proves it belongs to the checkpoint (`litematch_sdk.exporting.cache`); random
weights exported to a temporary graph; or the torch model itself. The facts returned hold the plan
(``open_plan``) for the metadata.
"""
from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import Any

from ..backends import Backend, BackendError, registry
from ..backends.planning import OpenPlan, OpenRequest, plan
from ..core.caller import warn
from ..core.extras import require

Facts = dict[str, Any]           # model, weights_path, weights_sha256, random_init: for the metadata
_LOG = logging.getLogger(__name__)


def open_backend(request: OpenRequest) -> tuple[Backend, Facts]:
    """The backend `request` asks for, and the facts about its weights (with the plan carried out)."""
    return open_plan(plan(request))


def open_plan(p: OpenPlan) -> tuple[Backend, Facts]:
    """Carry out `p`; under "auto" a checkpoint whose export fails runs on torch (the plan says so)."""
    if p.source == "given graph":
        return _open_given_graph(p), {"model": str(p.request.model), "weights_path": None, "open_plan": p.as_dict()}
    if p.source == "shipped graph":
        return _open_shipped_graph(p)
    return _open_checkpoint(p)


def _open_given_graph(p: OpenPlan, path: Path | None = None) -> Backend:
    req = p.request
    impl = registry.open_graph(p.runtime, path or Path(req.model), p.graph_request())
    for key, want in (("variant", req.variant), ("iters", req.iters if path is None else None)):
        if want is not None and impl.meta.get(key) != want:
            raise BackendError(f"{req.model} was exported with {key}={impl.meta.get(key)!r}, not {want!r}; "
                               f"re-export the checkpoint with that {key}, or drop {key}")
    return impl


def _open_shipped_graph(p: OpenPlan) -> tuple[Backend, Facts]:
    """The entry's exported graph, verified against the manifest (size, sha256) and its metadata
    against the entry's checkpoint."""
    from ..weights import check_graph_metadata, fetch_graph

    entry = p.entry
    path = fetch_graph(entry)
    impl = _open_given_graph(p, path)
    check_graph_metadata(impl.meta, entry, path)
    return impl, {"model": entry["name"], "weights_path": None, "weights_sha256": entry["sha256"],
                  "random_init": False, "open_plan": p.as_dict()}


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


def _weights_facts(info: Any, p: OpenPlan) -> Facts:
    return {"model": info.name, "weights_path": None if info.path is None else str(info.path),
            "weights_sha256": info.sha256, "random_init": info.random_init, "open_plan": p.as_dict()}


def _open_checkpoint(p: OpenPlan) -> tuple[Backend, Facts]:
    req = p.request
    require("torch", _torch_purpose(req))
    from ..backends.torch_backend import TorchBackend
    from ..weights import load_model

    if req.backend != registry.AUTO:
        registry.preflight(req.backend, req.device)
    net, info = load_model(req.model, variant=req.variant, iters=req.iters, random_init=req.random_init)
    if p.source == "torch":
        return TorchBackend(net, p.device, req.threads, p.precision), _weights_facts(info, p)
    with tempfile.TemporaryDirectory(prefix="litematch-") as workdir:
        try:
            graph = _graph_of(net, info, Path(workdir))
        except Exception as e:       # exporting can fail in many torch/onnx ways; auto falls back to torch
            if req.backend != registry.AUTO:
                raise BackendError(f"exporting {info.name} to ONNX failed ({type(e).__name__}: {e}); "
                                   "use backend='torch'") from e
            warn(f"could not export {info.name} to ONNX ({type(e).__name__}: {e}); using the torch backend")
            torch_plan = p.fell_back(e)
            return (TorchBackend(net, p.device, req.threads, torch_plan.precision),
                    _weights_facts(info, torch_plan))
        return _open_exported(p, graph, net, info, Path(workdir)), _weights_facts(info, p)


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


def _open_exported(p: OpenPlan, graph: Path, net: Any, info: Any, workdir: Path) -> Backend:
    """The plan's runtime over the exported `graph`; a verified graph the runtime cannot read is rebuilt once."""
    from ..backends import GraphLoadError

    try:
        return registry.open_graph(p.runtime, graph, p.graph_request())
    except GraphLoadError as e:
        if info.random_init:
            raise
        from ..exporting.cache import record_path
        from ..io.cache import discard, warn_discarded

        warn_discarded("ONNX graph", graph, str(e), "exporting the checkpoint again")
        discard(graph, record_path(graph))
        return registry.open_graph(p.runtime, _graph_of(net, info, workdir), p.graph_request())
