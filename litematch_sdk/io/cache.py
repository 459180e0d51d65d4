"""The SDK's home directory, reading its cache files safely, and OpenVINO's compiled-blob cache.

- ``<home>/onnx/``: exported graphs of trained weights (`litematch_sdk.exporting.cache`, which
  uses the reading and recording helpers here).
- ``<home>/openvino/<graph sha256>/``: OpenVINO's compiled blobs of one graph, with
  ``record.json`` listing the sha256 of every blob written there.

Anything that fails a check is discarded (with a `CacheWarning`) and rebuilt. The checks catch
corruption, a graph planted or swapped in, and a stale entry; they cannot catch a forger who
rewrites a graph's metadata and its record consistently. Imports neither torch nor a runtime.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
from pathlib import Path
from typing import Any

from ..core.caller import warn
from .atomic import atomic_write

ENV_HOME = "LITEMATCH_HOME"
BLOB_RECORD = "record.json"
#: The largest record read: ours are a few hundred bytes.
RECORD_MAX_BYTES = 1 << 20


class CacheWarning(UserWarning):
    """A cached graph or compiled model failed verification and is discarded and rebuilt."""


def home_dir() -> Path:
    """``$LITEMATCH_HOME``, else ``$XDG_CACHE_HOME/litematch``, else ``~/.cache/litematch``."""
    home = os.environ.get(ENV_HOME)
    if home:
        return Path(home).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache").expanduser() / "litematch"


def open_regular(path: str | os.PathLike) -> Any:
    """`path` opened for binary reading, or OSError unless it is a regular file (after links).

    Opened non-blocking and checked on the open descriptor, so a FIFO (which would block the
    open or the read forever) or a device such as /dev/zero (endless bytes) put at a cache path is
    refused, even one swapped in after an earlier check.
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise OSError(f"{path} is not a regular file ({_kind(mode)}); refusing to read it")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a directory")):
        if test(mode):
            return name
    return "not a plain file"


def sha256_of(path: str | os.PathLike) -> str:
    with open_regular(path) as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def discard(*paths: Path) -> None:
    """Remove cache files or directories; missing ones are fine."""
    for p in paths:
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)


def read_json(path: Path) -> Any:
    """The JSON in regular file `path` (at most RECORD_MAX_BYTES), else None."""
    try:
        with open_regular(path) as f:
            data = f.read(RECORD_MAX_BYTES + 1)
        if len(data) > RECORD_MAX_BYTES:
            return None
        return json.loads(data.decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def write_json(path: Path, data: Any) -> None:
    text = json.dumps(data, indent=2, sort_keys=True) + "\n"
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


# --------------------------------------------------------------------------- OpenVINO compiled blobs

def openvino_cache_dir(graph_sha256: str) -> Path:
    """Where OpenVINO keeps the compiled blobs of the graph with this sha256."""
    return home_dir() / "openvino" / graph_sha256[:32]


def _blobs(folder: Path) -> dict[str, str]:
    """sha256 of each blob in `folder`; anything there but regular files is marked so it never matches."""
    out = {}
    for p in sorted(folder.iterdir()):
        if p.name != BLOB_RECORD and not p.is_dir():
            try:
                out[p.name] = sha256_of(p)
            except OSError:
                out[p.name] = "not a regular file"
    return out


def blobs_problem(folder: Path) -> str | None:
    """Why the compiled blobs in `folder` cannot be trusted (None when they match their record or
    there are none)."""
    if not folder.is_dir() or not any(folder.iterdir()):
        return None
    if any(p.is_dir() for p in folder.iterdir()):
        return "it holds a directory OpenVINO never writes there"
    record = read_json(folder / BLOB_RECORD)
    if not isinstance(record, dict):
        return f"its record {BLOB_RECORD} is missing or unreadable"
    found = _blobs(folder)
    if found != record:
        changed = sorted(set(found) ^ set(record) | {k for k in found.keys() & record.keys() if found[k] != record[k]})
        return f"{', '.join(changed)} differ from the record written when they were compiled"
    return None


def record_blobs(folder: Path) -> None:
    """Record the sha256 of every blob in `folder` (after OpenVINO compiled into it)."""
    if folder.is_dir():
        found = _blobs(folder)
        if found != read_json(folder / BLOB_RECORD):
            write_json(folder / BLOB_RECORD, found)


def warn_discarded(what: str, path: Path, why: str, then: str) -> None:
    warn(f"discarding the cached {what} {path}: {why}; {then}", CacheWarning)
