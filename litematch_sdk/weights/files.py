"""What every weights file shares, without torch: the errors, the checkpoint format tag and sha256.

The manifest, verification and downloads (and so a light install serving exported graphs)
need only this; reading or writing a ``.pt`` checkpoint is `litematch_sdk.weights.checkpoint`.
"""
from __future__ import annotations

import hashlib
import os

PathLike = str | os.PathLike

FORMAT = "litematch-checkpoint/1"

_HASH_CHUNK = 1 << 20


class WeightsError(ValueError):
    """A checkpoint, manifest entry or download that cannot be used; the message says how to fix it."""


class ChecksumError(WeightsError):
    """A file whose size or sha256 differs from its manifest entry."""


class UnsafeCheckpointError(WeightsError):
    """A file that holds pickled code or objects beyond tensors and plain containers."""


def sha256_file(path: PathLike) -> str:
    """Hex sha256 of a file, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()
