"""Resolving a checkpoint name to a verified local file, downloading it when needed.

Order: an existing path as given -> the shipped ``files/`` -> the cache -> the entry's URLs
(streamed into ``<file>.part``, size and sha256 checked, then renamed into the cache).
``LITEMATCH_OFFLINE=1`` forbids the download.
"""
from __future__ import annotations

import hashlib
import http.client
import os
import sys
import urllib.request
from pathlib import Path
from typing import Any, BinaryIO

import click

from .files import ChecksumError, PathLike, WeightsError, sha256_file
from .manifest import cache_path, find_entry, local_path, shipped_dir

ENV_OFFLINE = "LITEMATCH_OFFLINE"
TIMEOUT_S = 60.0
_CHUNK = 1 << 16


def offline() -> bool:
    """True when ``$LITEMATCH_OFFLINE`` is set to anything but '', '0', 'false' or 'no'."""
    return os.environ.get(ENV_OFFLINE, "").strip().lower() not in ("", "0", "false", "no")


def _label(entry: dict[str, Any]) -> str:
    """What a file record is, for messages: an entry's checkpoint, or the record's own ``label``
    (`litematch_sdk.weights.graph` passes an entry's exported graph through these functions)."""
    return entry.get("label") or f"checkpoint {entry['name']!r}"


def _expected(entry: dict[str, Any]) -> str:
    return f"sha256 {entry['sha256']}, {entry['size_bytes']} bytes"


def _fix(path: Path, entry: dict[str, Any]) -> str:
    if path.resolve().is_relative_to(shipped_dir().resolve()):
        return "it ships with the package: reinstall litematch-sdk"
    return f"delete it and fetch it again with `litematch weights fetch {entry['name']}`"


def verify_file(path: Path, entry: dict[str, Any]) -> None:
    """Raise `ChecksumError` unless `path` has the size and sha256 of `entry`."""
    size = path.stat().st_size
    if size != entry["size_bytes"]:
        raise ChecksumError(f"{path} has {size} bytes but {_label(entry)} has "
                            f"{entry['size_bytes']} (sha256 {entry['sha256']}): the file is truncated or "
                            f"altered; {_fix(path, entry)}")
    actual = sha256_file(path)
    if actual != entry["sha256"]:
        raise ChecksumError(f"checksum mismatch for {path}: expected sha256 {entry['sha256']}, got {actual}; "
                            f"the file is corrupt or altered: {_fix(path, entry)}")


def is_path(source: PathLike) -> bool:
    """True when `source` must be a file path (not a str, or has a separator or a .pt/.pth suffix)."""
    text = os.fspath(source)
    return not isinstance(source, str) or os.sep in text or "/" in text or Path(text).suffix in (".pt", ".pth")


def resolve_entry(source: PathLike) -> tuple[Path, dict[str, Any] | None]:
    """(verified local file, manifest entry) for a name or alias; (path, None) for an existing file."""
    path = Path(source)
    if path.is_file():
        return path, None
    if is_path(source):
        raise WeightsError(f"checkpoint file not found: {path}; check the path, or pass a manifest name "
                           "(see `litematch weights list`)")
    entry = find_entry(os.fspath(source))
    local = local_path(entry)
    if local is None:
        return download(entry), entry
    verify_file(local, entry)
    return local, entry


def resolve(source: PathLike) -> Path:
    """The local, verified checkpoint file for a manifest name, alias or existing path."""
    return resolve_entry(source)[0]


def _stream(resp: BinaryIO, out: BinaryIO, entry: dict[str, Any]) -> str:
    """Copy the response into `out` with a progress bar; return the sha256 of what was written."""
    digest, total, count = hashlib.sha256(), entry["size_bytes"], 0
    with click.progressbar(length=total, label=f"downloading {entry['file']}", file=sys.stderr) as bar:
        while chunk := resp.read(_CHUNK):
            count += len(chunk)
            if count > total:
                raise ChecksumError(f"the server sent more than the expected {total} bytes")
            digest.update(chunk)
            out.write(chunk)
            bar.update(len(chunk))
    if count != total:
        raise ChecksumError(f"the transfer stopped after {count} of {total} bytes")
    return digest.hexdigest()


def _download_url(url: str, dest: Path, entry: dict[str, Any]) -> None:
    part = dest.with_name(dest.name + ".part")
    dest.parent.mkdir(parents=True, exist_ok=True)
    try:
        with urllib.request.urlopen(url, timeout=TIMEOUT_S) as resp, part.open("wb") as out:
            actual = _stream(resp, out, entry)
            out.flush()
            os.fsync(out.fileno())
        if actual != entry["sha256"]:
            raise ChecksumError(f"the server sent a file with sha256 {actual}, expected {entry['sha256']}")
        os.replace(part, dest)
    finally:
        part.unlink(missing_ok=True)


def download(entry: dict[str, Any]) -> Path:
    """Download `entry` into the cache from the first of its URLs that serves the right file."""
    dest = cache_path(entry)
    where = f"put the file at {dest} ({_expected(entry)})"
    if offline():
        urls = f" (it can be downloaded from {', '.join(entry['urls'])})" if entry["urls"] else ""
        raise WeightsError(f"{_label(entry)} is not on this machine and {ENV_OFFLINE} forbids "
                           f"downloading it; {where}{urls}, or unset {ENV_OFFLINE}")
    if not entry["urls"]:
        raise WeightsError(f"{_label(entry)} is not on this machine and its manifest entry "
                           f"lists no download URL; {where}")
    failures = []
    for url in entry["urls"]:
        try:
            _download_url(url, dest, entry)
            return dest
        except (OSError, http.client.HTTPException, ChecksumError) as e:
            failures.append(f"{url}: {str(e) or type(e).__name__}")
    raise WeightsError(f"could not download {_label(entry)}: {'; '.join(failures)}; check the "
                       f"network and retry, or {where}")
