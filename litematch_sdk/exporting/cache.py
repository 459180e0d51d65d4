"""The graphs of trained weights, exported once into ``<home>/onnx`` and reused after they verify,
and how long an export is expected to take.

``<home>/onnx/<key>.onnx`` (``<home>`` as in `litematch_sdk.io.cache.home_dir`) is the graph
`cached_graph` exported, with ``<key>.json`` beside it recording the file's sha256 and whose weights
it holds (weights sha256, variant, iters, SDK version). A cached graph is used only when that record
matches the file and both the record and the graph's own metadata name the checkpoint.

The expected time, said on stderr before an export that takes more than a few seconds, is a
simple fit to exports timed on the project's 2-core CPU (`EXPORT_SECONDS`): tracing and
verifying cost a fixed part (the exporter's own work) plus a part per million parameters and per
pass through the network; the IR loop is unrolled in the graph, so each iteration is one more pass:

    seconds = FIXED_S + PER_MPARAM_PASS_S * million parameters * (1 + IR iterations)

A faster or quieter CPU takes less; a loaded one more.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import __version__
from ..core.onnx_meta import DEFAULT_OPSET, op_histogram, read_metadata
from ..io import atomic_path
from ..io.cache import discard, home_dir, read_json, sha256_of, warn_discarded, write_json
from . import export  # export.export_onnx looked up at each call (tests replace it)
from .export import DEFAULT_EXAMPLE_SIZE, ExportReport, Log, Parity

if TYPE_CHECKING:
    import torch

#: Least-squares fit to `EXPORT_SECONDS`: `litematch export --random-weights` (tracing plus
#: verification at two sizes) with one torch thread on a 2-core Intel Xeon (AMX, AVX-512) at load 5-8;
#: within 15 % of each timing, and about 90 s for the 0.16M-parameter test model (measured 1-2 min).
FIXED_S = 90.0
PER_MPARAM_PASS_S = 5.6
#: Verification's share of those exports (10-15 %): what ``verify=False`` saves.
VERIFY_SHARE = 0.12
#: Measured export timings that the expected time printed before an export is scaled from:
#: (variant, IR iterations, million parameters, export s, verification s).
EXPORT_SECONDS = (("base", None, 3.41, 106.2, 18.3), ("ir", 1, 9.59, 156.4, 16.6), ("ir", 4, 9.59, 323.1, 45.7))
#: Below this, nothing is said before an export.
NOTICE_ABOVE_S = 5.0
#: What a cached graph must say about itself: in its metadata and in its record.
IDENTITY_KEYS = ("weights_sha256", "variant", "iters", "sdk_version", "random_init")


# --------------------------------------------------------------------------- the cache's records

def onnx_cache_dir() -> Path:
    """Where exported graphs of trained weights are cached: ``<home>/onnx``."""
    return home_dir() / "onnx"


def onnx_cache_key(weights_sha256: str, variant: str, iters: int | None) -> str:
    """sha256 of weights sha256 + variant + iters + SDK version."""
    return hashlib.sha256(f"{weights_sha256}|{variant}|{iters}|{__version__}".encode()).hexdigest()


def graph_identity(weights_sha256: str, variant: str, iters: int | None) -> dict[str, Any]:
    """What the cached graph of these trained weights must say about itself."""
    return {"weights_sha256": weights_sha256, "variant": variant, "iters": iters, "sdk_version": __version__,
            "random_init": False}


def record_path(graph: Path) -> Path:
    return graph.with_suffix(".json")


def write_record(graph: Path, identity: dict[str, Any]) -> None:
    """Record `graph`'s sha256 and `identity` beside it (call right after exporting it)."""
    write_json(record_path(graph), {"sha256": sha256_of(graph), **identity})


def _mismatch(source: dict[str, Any], identity: dict[str, Any]) -> str | None:
    keys = [k for k in IDENTITY_KEYS if source.get(k) != identity[k]]
    return ", ".join(f"{k}={source.get(k)!r} (the checkpoint's: {identity[k]!r})" for k in keys) or None


def graph_problem(graph: Path, identity: dict[str, Any]) -> str | None:
    """Why the cached `graph` cannot be trusted to be the export of `identity`'s weights, or None."""
    record = read_json(record_path(graph))
    if not isinstance(record, dict) or not isinstance(record.get("sha256"), str):
        return f"its integrity record {record_path(graph).name} is missing or unreadable"
    if not graph.is_file():
        return "the graph file is missing or not a regular file"
    try:
        digest = sha256_of(graph)
    except OSError as e:
        return f"it cannot be read ({e})"
    if digest != record["sha256"]:
        return "its sha256 differs from the one recorded at export: the file is corrupt or was replaced"
    wrong = _mismatch(record, identity)
    if wrong:
        return f"its record names other weights: {wrong}"
    try:
        meta = read_metadata(graph)
    except Exception as e:        # onnx's DecodeError and friends: the file is not a readable graph
        return f"it cannot be read as ONNX ({type(e).__name__})"
    wrong = _mismatch(meta, identity)
    return None if wrong is None else f"its metadata names other weights: {wrong}"


# --------------------------------------------------------------------------- export time

def expected_export_s(params: int, iters: int | None, verify: bool = True) -> float:
    """The expected seconds of one export of a model with `params` parameters (`iters` None: base)."""
    seconds = FIXED_S + PER_MPARAM_PASS_S * params / 1e6 * (1 + (iters or 0))
    return seconds if verify else (1 - VERIFY_SHARE) * seconds


def export_notice(model: torch.nn.Module, iters: int | None = None, verify: bool = True) -> str | None:
    """"exporting the ir graph at 4 iterations: about 6 minutes (...)", or None when the
    export is expected to take no more than `NOTICE_ABOVE_S`."""
    cfg = model.cfg
    iters = (iters or cfg.ir_iters) if cfg.variant == "ir" else None
    seconds = expected_export_s(sum(p.numel() for p in model.parameters()), iters, verify)
    if seconds <= NOTICE_ABOVE_S:
        return None
    at = f" at {iters} iteration{'s' * (iters != 1)}" if iters else ""
    took = f"{seconds:.0f} seconds" if seconds < 90 else f"{seconds / 60:.0f} minutes"
    return (f"exporting the {cfg.variant} graph{at}: about {took} (estimated from the model's size and exports "
            "timed on a loaded 2-core CPU; a faster or quieter machine takes less)")


def say_notice(model: torch.nn.Module, iters: int | None = None, verify: bool = True) -> None:
    """`export_notice` on stderr (a library call that may take minutes says so where a user sees it)."""
    notice = export_notice(model, iters, verify)
    if notice:
        print(notice, file=sys.stderr, flush=True)


def cache_fits(*, random_init: bool, dynamic: bool, height: int | None, width: int | None, batch: int | None,
               dynamic_batch: bool, fp16: bool, opset: int) -> bool:
    """Whether an export with these options is the graph the cache holds: trained weights, f32,
    dynamic H, W traced at the default size, batch 1, the default opset."""
    return (not random_init and dynamic and not dynamic_batch and not fp16 and batch in (None, 1)
            and opset == DEFAULT_OPSET and (height or DEFAULT_EXAMPLE_SIZE[0], width or DEFAULT_EXAMPLE_SIZE[1])
            == DEFAULT_EXAMPLE_SIZE)


def _cache_path(weights_sha256: str, variant: str, iters: int | None) -> tuple[Path, dict[str, Any]]:
    return (onnx_cache_dir() / f"{onnx_cache_key(weights_sha256, variant, iters)}.onnx",
            graph_identity(weights_sha256, variant, iters))


def verified_cached(weights_sha256: str, variant: str, iters: int | None) -> Path | None:
    """The cached graph of these weights when it verifies; one that does not is discarded (CacheWarning)."""
    path, identity = _cache_path(weights_sha256, variant, iters)
    if not (path.exists() or record_path(path).exists()):
        return None
    why = graph_problem(path, identity)
    if why is None:
        return path
    warn_discarded("ONNX graph", path, why, "exporting the checkpoint again")
    discard(path, record_path(path))
    return None


def export_into_cache(model: torch.nn.Module, *, weights_sha256: str, variant: str, iters: int | None,
                      log: Log | None = None) -> tuple[Path, ExportReport]:
    """Export trained weights' graph into the cache (dynamic, verified; the expected time said on
    stderr first) and record its sha256, identity and parity beside it."""
    path, identity = _cache_path(weights_sha256, variant, iters)
    path.parent.mkdir(parents=True, exist_ok=True)
    say_notice(model, iters)
    report = export.export_onnx(model, path, dynamic=True, weights_sha256=weights_sha256, iters=iters,
                                random_init=False, log=log)
    parity = report.parity if isinstance(report, ExportReport) else ()      # a stand-in exporter may say nothing
    write_record(path, {**identity, "parity": [dataclasses.asdict(p) for p in parity]})
    return path, report


def cached_graph(model: torch.nn.Module, *, weights_sha256: str, variant: str, iters: int | None,
                 log: Log | None = None) -> Path:
    """The exported graph of trained weights from ``<home>/onnx`` .

    A cached graph is used only when it proves it is this checkpoint's export (its record's
    sha256 matches the file; record and graph metadata name these weights, variant, iters and
    SDK version). Otherwise it is discarded with a `CacheWarning` and exported again, dynamic and
    verified, and the record is written beside it.
    """
    return (verified_cached(weights_sha256, variant, iters)
            or export_into_cache(model, weights_sha256=weights_sha256, variant=variant, iters=iters, log=log)[0])


def copy_graph(cached: Path, dest: Path) -> None:
    """`cached` copied to `dest` byte for byte; `dest` appears only complete."""
    with atomic_path(dest) as tmp:
        shutil.copyfile(cached, tmp)


def copy_report(cached: Path, dest: Path, *, shipped: str | None = None) -> ExportReport:
    """Copy the verified `cached` graph to `dest` (atomically) and describe it as `export_onnx` would;
    its parity is the one recorded when it was exported (empty for a graph without a record, such as
    the one manifest entry `shipped` ships)."""
    import onnx

    copy_graph(cached, dest)
    proto = onnx.load(str(dest), load_external_data=False)
    try:
        recorded = json.loads(record_path(cached).read_text()).get("parity") or []
        parity = tuple(Parity(**p) for p in recorded)
    except (OSError, ValueError, TypeError):
        parity = ()
    return ExportReport(path=dest, size_bytes=dest.stat().st_size, seconds=0.0, verify_seconds=None,
                        node_count=len(proto.graph.node), op_histogram=op_histogram(proto), parity=parity,
                        metadata=read_metadata(proto), reused=cached, shipped=shipped)
