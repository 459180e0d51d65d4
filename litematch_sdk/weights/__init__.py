"""LiteMatch weights: the checkpoint format, the manifest of released checkpoints and of their
exported graphs, a cache, verified downloads and safe loading.

    from litematch_sdk.weights import load_model
    model, info = load_model("base")                # a manifest name/alias, or a checkpoint path

Every manifest-resolved file is checked against its entry's size and sha256 before it is read,
checkpoints are read with ``torch.load(weights_only=True)`` only, and a missing checkpoint is
an error: random weights need an explicit ``random_init=True``. Reading checkpoints needs torch;
the manifest and the exported graphs (`graph_entry`, `fetch_graph`) do not.
"""
from __future__ import annotations

from typing import Any

from ..io.cache import ENV_HOME
from .fetch import ENV_OFFLINE, download, offline, resolve, resolve_entry, verify_file
from .files import FORMAT, ChecksumError, UnsafeCheckpointError, WeightsError, sha256_file
from .graph import add_graph, check_graph_metadata, fetch_graph, graph_entry, graph_file
from .manifest import (
    ENV_MANIFEST_DIR,
    add_entry,
    cache_path,
    entry_errors,
    find_entry,
    home_dir,
    list_entries,
    local_path,
    metrics_from_eval,
    schema_errors,
    shipped_dir,
    user_manifest_dir,
)

#: Names that need torch, imported on first access so the manifest, verification and graph lookup
#: work on a light install (without torch the access raises `MissingExtraError` naming the extra).
_NEED_TORCH = {"Checkpoint": ".checkpoint", "read_checkpoint": ".checkpoint", "save_checkpoint": ".checkpoint",
               "WeightsInfo": ".load", "load_model": ".load", "import_weights": ".importing"}


def __getattr__(name: str) -> Any:
    if name in _NEED_TORCH:
        from importlib import import_module

        return getattr(import_module(_NEED_TORCH[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ENV_HOME", "ENV_MANIFEST_DIR", "ENV_OFFLINE", "FORMAT", "Checkpoint", "ChecksumError",
    "UnsafeCheckpointError", "WeightsError", "WeightsInfo", "add_entry", "add_graph", "cache_path",
    "check_graph_metadata", "download", "entry_errors", "fetch_graph", "find_entry", "graph_entry", "graph_file",
    "home_dir", "import_weights", "list_entries", "load_model", "local_path", "metrics_from_eval", "offline",
    "read_checkpoint", "resolve", "resolve_entry", "save_checkpoint", "schema_errors", "sha256_file",
    "shipped_dir", "user_manifest_dir", "verify_file",
]
