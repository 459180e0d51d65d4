"""LiteMatch weights: the checkpoint format, the manifest of released checkpoints, a cache,
verified downloads and safe loading.

    from litematch_sdk.weights import load_model
    model, info = load_model("base")                # a manifest name/alias, or a checkpoint path

Every manifest-resolved file is checked against its entry's size and sha256 before it is read,
checkpoints are read with ``torch.load(weights_only=True)`` only, and a missing checkpoint is
an error: random weights need an explicit ``random_init=True``.
"""
from __future__ import annotations

from .checkpoint import (FOREIGN_KEY_MAPS, FORMAT, Checkpoint, ChecksumError, UnsafeCheckpointError,
                         WeightsError, read_checkpoint, remap_state_dict, save_checkpoint, sha256_file)
from .fetch import ENV_OFFLINE, download, offline, resolve, resolve_entry, verify_file
from .load import WeightsInfo, load_model
from .manifest import (ENV_HOME, ENV_MANIFEST_DIR, add_entry, cache_path, entry_errors, find_entry, home_dir,
                       list_entries, local_path, metrics_from_eval, schema_errors, shipped_dir,
                       user_manifest_dir)

__all__ = [
    "ENV_HOME", "ENV_MANIFEST_DIR", "ENV_OFFLINE", "FOREIGN_KEY_MAPS", "FORMAT", "Checkpoint", "ChecksumError",
    "UnsafeCheckpointError", "WeightsError", "WeightsInfo", "add_entry", "cache_path", "download",
    "entry_errors", "find_entry", "home_dir", "list_entries", "load_model", "local_path", "metrics_from_eval", "offline",
    "read_checkpoint", "remap_state_dict", "resolve", "resolve_entry", "save_checkpoint", "schema_errors",
    "sha256_file", "shipped_dir", "user_manifest_dir", "verify_file",
]
