"""Output files checked before any work and written together after it.

`check_targets` refuses, before the model runs: two outputs that are one file (``-o X.png --raw
X.png``; pair a's ``a_disp.png`` and the colour map of an input named ``a_disp.png``), an output
that is an input (``-o left.png``) or an existing image in an input's folder (a batch ``-o`` equal
to ``--left-dir``), and any target that cannot be written (`check_writable`). `write_together`
writes every file of one result to a temporary next to its target and renames them only once
all were written, so a failure leaves the previous files (or none), never a mixed set.
"""
from __future__ import annotations

import os
import tempfile
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from .atomic import temp_path
from .pairing import IMAGE_SUFFIXES


class OutputError(ValueError):
    """An output path that would clobber an input or another output, or that cannot be written."""


def _key(path: Path) -> Path:
    return Path(os.path.realpath(path))


def check_writable(path: Path, what: str = "output") -> None:
    """Refuse `path` unless a file can be created there: not a folder, below folders (not files), and
    the nearest existing folder accepts a new file (tried, so read-only mounts and ACLs count)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{what} {path} is a folder; give a file name such as {path / 'out.png'}")
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"cannot write {what} {path}: {parent} is a file, not a folder; choose another path")
    try:
        with tempfile.NamedTemporaryFile(dir=parent, prefix=".litematch-probe-"):
            pass
    except OSError as e:
        raise OutputError(f"cannot write {what} {path}: the folder {parent} is not writable ({e.strerror}); "
                          "choose another folder or fix its permissions") from None


def check_output_dir(path: Path, option: str = "-o") -> None:
    """Refuse a batch output folder that is a file or cannot be created or written, once for the batch."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path} is a file, but a batch writes into a folder: give a folder path")
    check_writable(path / "probe", f"{option} folder")


def protected_files(inputs: Iterable[Path]) -> set[Path]:
    """The inputs and every existing image in their folders: outputs must not replace any of them."""
    inputs = [Path(p) for p in inputs]
    found = {_key(p) for p in inputs}
    for folder in {_key(p).parent for p in inputs}:
        if folder.is_dir():
            found |= {_key(p) for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()}
    return found


def check_targets(targets: Sequence[tuple[Path, str]], inputs: Iterable[Path], *, protect_folders: bool) -> None:
    """Refuse colliding, input-clobbering or unwritable targets; each target comes with a label
    (e.g. ``"--raw of a.png"``) for the message. With `protect_folders` every existing image in an
    input's folder counts as an input (batch mode)."""
    keys = [_key(p) for p, _ in targets]
    dupes = [k for k, n in Counter(keys).items() if n > 1]
    if dupes:
        clash = "; ".join(f"{' and '.join(label for (_, label), k2 in zip(targets, keys) if k2 == k)} are all {k}"
                          for k in dupes[:5])
        raise OutputError(f"outputs collide: {clash}; give each output its own name")
    inputs = [Path(p) for p in inputs]
    input_keys = {_key(p) for p in inputs}
    protected = protected_files(inputs) if protect_folders else input_keys
    for (path, label), key in zip(targets, keys):
        if key in input_keys or (path.is_file() and any(i.is_file() and os.path.samefile(path, i) for i in inputs)):
            raise OutputError(f"{label} {path} is an input image: writing it would destroy the input; write the "
                              "outputs somewhere else")
        if key in protected:
            raise OutputError(f"{label} {path} would overwrite the image {key} in an input folder; write the "
                              "outputs to another folder")
    for path, label in targets:
        check_writable(path, label)


def write_together(writes: Sequence[tuple[Path, Callable[[Path], Any]]]) -> list[Path]:
    """Call each ``write(tmp)`` for a temporary next to its target, then rename all of them.

    If any write fails, every temporary is removed and no target has changed.
    """
    staged: list[tuple[Path, Path]] = []
    try:
        for target, write in writes:
            target = Path(target)
            staged.append((temp_path(target), target))
            try:
                target.parent.mkdir(parents=True, exist_ok=True)
                write(staged[-1][0])
            except OSError as e:
                raise OutputError(f"cannot write {target}: {e.strerror or e}") from None
        for tmp, target in staged:
            os.replace(tmp, target)
    finally:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
    return [target for _, target in staged]
