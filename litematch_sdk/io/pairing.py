"""Lists of stereo pairs for batch inference: two folders, two globs, or a CSV / JSONL manifest.

Every pair has an output `name` under which a batch writes its files: a manifest's ``name``, else
for folders and globs the pair's key (`litematch_sdk.io.stems`: ``p0_left.png`` + ``p0_right.png`` ->
``p0``; ``scene/im0.png`` -> ``scene``; folders below the root joined by ``_``), else the left stem;
`check_names` refuses names that would collide or escape the output folder.
"""
from __future__ import annotations

import csv
import glob
import json
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from .stems import LEFT_MARKERS, StemError, glob_root, match_stems, stem_key

#: Extensions taken as images when pairing the files of two folders.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
MANIFEST_SUFFIXES = (".csv", ".jsonl")


class PairingError(ValueError):
    """A folder, glob or manifest that does not give a usable list of pairs."""


@dataclass(frozen=True)
class Pair:
    """One rectified stereo pair and the name its outputs are written under."""

    left: Path
    right: Path
    name: str

    @classmethod
    def of(cls, left: str | os.PathLike, right: str | os.PathLike, name: str | None = None) -> "Pair":
        return cls(Path(left), Path(right), name or Path(left).stem)


def _pairs(lefts: list[Path], left_root: Path, rights: list[Path], right_root: Path) -> tuple[list[Pair], list[str]]:
    try:
        matched, unmatched = match_stems(lefts, left_root, rights, right_root)
    except StemError as e:
        raise PairingError(str(e)) from None
    return [Pair.of(left, right, _key_name(stem_key(left, left_root, LEFT_MARKERS))) for left, right in matched], \
        unmatched


def _key_name(key: str) -> str | None:
    """A pairing key as a file name (its folders joined by ``_``); None (the left stem) for the root's own key."""
    name = "_".join(part for part in key.split("/") if part not in ("", "."))
    return name or None


def dir_pairs(left_dir: Path, right_dir: Path) -> tuple[list[Pair], list[str]]:
    """Pairs of images with a common stem (`litematch_sdk.io.stems`), and a message for each image
    without a partner."""
    def images(d: Path) -> list[Path]:
        if not d.is_dir():
            raise PairingError(f"directory not found: {d}")
        return sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)

    lefts, rights = images(left_dir), images(right_dir)
    if not lefts and not rights:
        raise PairingError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {left_dir} or {right_dir}")
    return _pairs(lefts, left_dir, rights, right_dir)


def glob_pairs(left_glob: str, right_glob: str) -> tuple[list[Pair], list[str]]:
    """The files of two patterns paired by a common stem below each pattern's fixed folders
    (`litematch_sdk.io.stems`), never by position, and a message for each file without a partner."""
    lefts, rights = ([Path(p) for p in sorted(glob.glob(g, recursive=True)) if Path(p).is_file()]
                     for g in (left_glob, right_glob))
    if not lefts:
        raise PairingError(f"--left-glob {left_glob!r} matched no files")
    pairs, unmatched = _pairs(lefts, glob_root(left_glob), rights, glob_root(right_glob))
    if not pairs:
        raise PairingError(f"--left-glob matched {len(lefts)} files and --right-glob {len(rights)}, but no two "
                           f"share a stem: {'; '.join(unmatched[:4])}")
    return pairs, unmatched


def _manifest_rows(path: Path) -> list[tuple[int, dict]]:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise PairingError(f"{path} is not UTF-8 text (byte {e.start}); save the manifest as UTF-8") from None
    if path.suffix.lower() == ".csv":
        reader = csv.DictReader(text.splitlines())
        try:
            if not reader.fieldnames or not {"left", "right"} <= set(reader.fieldnames):
                raise PairingError(f"{path}: the first line must be a header naming the columns left,right "
                                   f"(and optionally name); got {reader.fieldnames}")
            return [(reader.line_num, row) for row in reader]
        except csv.Error as e:
            raise PairingError(f"{path} line {reader.line_num} is not CSV ({e})") from None
    rows = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise PairingError(f"{path} line {number} is not JSON ({e}); each line must be an object "
                               '{"left": ..., "right": ..., "name": ...}') from None
        if not isinstance(row, dict):
            raise PairingError(f"{path} line {number} is a {type(row).__name__}, not a JSON object")
        rows.append((number, row))
    return rows


def read_manifest(path: str | os.PathLike) -> list[Pair]:
    """The pairs of a CSV (header ``left,right[,name]``) or JSONL manifest (objects with those keys).

    Relative paths are taken relative to the manifest's folder; `name` defaults to the left stem.
    """
    path = Path(path)
    if path.suffix.lower() not in MANIFEST_SUFFIXES:
        raise PairingError(f"manifest {path}: unsupported extension {path.suffix or '(none)'!r}; "
                           f"use {' or '.join(MANIFEST_SUFFIXES)}")
    if not path.is_file():
        raise PairingError(f"manifest not found: {path}")
    pairs = []
    for number, row in _manifest_rows(path):
        left, right = row.get("left"), row.get("right")
        if not (isinstance(left, str) and left and isinstance(right, str) and right):
            raise PairingError(f"{path} line {number}: both left and right must be non-empty paths, got "
                               f"left={left!r}, right={right!r}")
        name = row.get("name") or None
        pairs.append(Pair.of(path.parent / left, path.parent / right, None if name is None else str(name)))
    if not pairs:
        raise PairingError(f"manifest {path} lists no pairs")
    return pairs


def check_names(pairs: list[Pair], out_dir: Path) -> None:
    """Refuse output names that are not plain file names or that several pairs share."""
    for p in pairs:
        if not p.name or p.name.startswith(".") or "/" in p.name or "\\" in p.name:
            raise PairingError(f"output name {p.name!r} of {p.left} is not a plain file name (no folders, "
                               "no leading dot); give the pair another name")
    dupes = sorted(n for n, count in Counter(p.name for p in pairs).items() if count > 1)
    if dupes:
        raise PairingError(f"several pairs are named {', '.join(dupes)}; their outputs in {out_dir} would "
                           "overwrite each other: rename them (a manifest's name column) or run them separately")
