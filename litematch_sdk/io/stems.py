"""Left and right images paired by a common stem, never by position.

The rule: a file's key is its path below its root (the folder, or a glob's fixed leading
folders) without the extension, and with a trailing side marker dropped from the file name.
The markers are ``left`` / ``right``, ``l`` / ``r`` and ``im0`` / ``im1`` (any case), each either
the whole name or after a separator (``_``, ``-``, ``.`` or a space); a left file drops only left
markers, a right file only right ones. So ``a_left.png`` pairs with ``a_right.png``,
``0001_L.png`` with ``0001_R.png``, ``scene/im0.png`` with ``scene/im1.png`` and ``a.png`` with
``a.png``; ``imL.png`` (no separator) keeps its name. Files whose key has no partner are
reported, and two files of one side with the same key are an error.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path, PurePath

LEFT_MARKERS = ("left", "im0", "l")
RIGHT_MARKERS = ("right", "im1", "r")
SEPARATORS = "_-. "
_MAGIC = "*?["


class StemError(ValueError):
    """Files of one side that share a key, so which one pairs is ambiguous."""


def glob_root(pattern: str) -> Path:
    """The leading folders of a glob pattern that hold no wildcard (``left/*.png`` -> ``left``)."""
    parts = PurePath(pattern).parts[:-1]
    fixed = []
    for part in parts:
        if any(c in part for c in _MAGIC):
            break
        fixed.append(part)
    return Path(*fixed) if fixed else Path(".")


def stem_key(path: Path, root: Path, markers: Sequence[str]) -> str:
    """`path`'s pairing key below `root`, without its side marker (see the module rule)."""
    try:
        rel = path.relative_to(root)
    except ValueError:
        rel = Path(path.name)
    stem = rel.stem
    low = stem.lower()
    for marker in markers:
        if low == marker:
            stem = ""
            break
        if low.endswith(marker) and low[-len(marker) - 1] in SEPARATORS:
            stem = stem[:-len(marker) - 1]
            break
    return (rel.parent / stem).as_posix() if stem else rel.parent.as_posix()


def _keyed(files: Sequence[Path], root: Path, markers: Sequence[str], side: str) -> dict[str, Path]:
    keyed: dict[str, list[Path]] = {}
    for f in files:
        keyed.setdefault(stem_key(f, root, markers), []).append(f)
    clashes = [f"{' and '.join(map(str, fs))} (key {k!r})" for k, fs in sorted(keyed.items()) if len(fs) > 1]
    if clashes:
        raise StemError(f"several {side} images have the same pairing key: {'; '.join(clashes[:5])}; rename them "
                        "or pair them in a --manifest")
    return {k: fs[0] for k, fs in keyed.items()}


def match_stems(lefts: Sequence[Path], left_root: Path, rights: Sequence[Path],
                right_root: Path) -> tuple[list[tuple[Path, Path]], list[str]]:
    """(left, right) pairs sorted by key, and a message for each file without a partner."""
    lk = _keyed(lefts, left_root, LEFT_MARKERS, "left")
    rk = _keyed(rights, right_root, RIGHT_MARKERS, "right")
    both = sorted(lk.keys() & rk.keys())
    unmatched = [f"{files[k]}: no {other} image with the key {k!r} (see litematch_sdk.io.stems for the rule)"
                 for files, other in ((lk, "right"), (rk, "left")) for k in sorted(files.keys() - set(both))]
    return [(lk[k], rk[k]) for k in both], unmatched
