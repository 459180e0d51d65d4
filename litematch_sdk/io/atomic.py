"""Atomic writes: a file appears at its path only complete (written to a hidden temporary beside it,
then renamed), so a reader never sees half a file and a failure leaves the old one."""
from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path

PathLike = str | os.PathLike


def temp_path(dest: Path) -> Path:
    """A fresh hidden temporary name next to `dest`, with the same suffix (so writers pick the format)."""
    return dest.with_name(f".{dest.stem}.{secrets.token_hex(4)}.tmp{dest.suffix}")


@contextlib.contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path next to `path` (same suffix); on success it replaces `path`.

    The parent directory is created if needed. If the block raises, the temporary
    file is removed and `path` is left untouched.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(dest)
    try:
        yield tmp
        os.replace(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(path: PathLike, writer: Callable[[Path], None]) -> Path:
    """Call ``writer(tmp)`` to write a temporary file, then rename it over `path`."""
    with atomic_path(path) as tmp:
        writer(tmp)
    return Path(path)


def write_bytes(path: PathLike, data: bytes) -> None:
    atomic_write(path, lambda tmp: tmp.write_bytes(data))
