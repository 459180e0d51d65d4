"""The exported ONNX graph a manifest entry ships beside its checkpoint, so a light install runs it.

An entry may carry a ``graph`` record (see ``weights_manifest/README.md``)::

    "graph": {"file": "litematch-base-x.onnx", "size_bytes": 13512345, "sha256": "...",
              "checkpoint_sha256": "<the entry's sha256>", "precision": "fp32", "iters": null,
              "command": "litematch export --weights litematch-base-x -o litematch-base-x.onnx",
              "urls": []}

The graph file is found and checked like a checkpoint: ``files/`` of the shipped manifest, then
the cache ``<home>/weights/``, then its ``urls``; its size and sha256 are verified before every
use, and its metadata must name the entry's checkpoint. `add_graph` (``litematch weights
add-graph NAME``) exports the checkpoint with the settings of ``litematch export --weights NAME``,
which it records as ``command``, and writes the record. Only `add_graph` needs torch.
"""
from __future__ import annotations

import json
import shlex
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ..io import atomic_path, atomic_write
from .fetch import download, is_path, verify_file
from .files import PathLike, WeightsError, sha256_file
from .manifest import (
    SCHEMA_FILE,
    _names,
    _read_entry,
    cache_path,
    entry_errors,
    find_entry,
    local_path,
    user_manifest_dir,
)


def graph_file(entry: Mapping[str, Any]) -> dict[str, Any] | None:
    """`entry`'s graph as a file record that `local_path`, `verify_file` and `download` take;
    None when the entry lists no graph."""
    graph = entry.get("graph")
    if graph is None:
        return None
    return {"name": entry["name"], "label": f"the exported graph of {entry['name']!r}", "file": graph["file"],
            "size_bytes": graph["size_bytes"], "sha256": graph["sha256"], "urls": graph["urls"]}


def fetch_graph(entry: Mapping[str, Any]) -> Path:
    """The verified local graph file of `entry` (which must list one), downloading it if needed."""
    record = graph_file(entry)
    if record is None:
        raise WeightsError(f"checkpoint {entry['name']!r} lists no exported graph; add one with "
                           f"`litematch weights add-graph {entry['name']}`")
    local = local_path(record)
    if local is None:
        return download(record)
    verify_file(local, record)
    return local


def graph_entry(source: PathLike) -> dict[str, Any] | None:
    """The manifest entry `source` names when it lists an exported graph (`fetch_graph` gives the
    file); None for a file path or an entry without one. An unknown name is a `WeightsError`."""
    if not isinstance(source, str) or Path(source).is_file() or is_path(source):
        return None
    entry = find_entry(source)
    return entry if entry.get("graph") is not None else None


def check_graph_metadata(meta: Mapping[str, Any], entry: Mapping[str, Any], path: Path) -> None:
    """Refuse a graph whose metadata does not say it is `entry`'s checkpoint, trained, with its iterations."""
    want = {"weights_sha256": entry["sha256"], "variant": entry["variant"], "iters": entry["graph"]["iters"],
            "random_init": False}
    wrong = [f"{k}={meta.get(k)!r} (the entry has {v!r})" for k, v in want.items() if meta.get(k) != v]
    if wrong:
        raise WeightsError(f"{path} is listed as the exported graph of {entry['name']!r}, but its metadata says "
                           f"{'; '.join(wrong)}: it was exported from other weights. Export it again with "
                           f"`litematch weights add-graph {entry['name']} --force`")


# --------------------------------------------------------------------------- registration (needs torch)

def export_command(name: str, *, fp16: bool = False, size: tuple[int, int] | None = None) -> str:
    """The ``litematch export`` command that regenerates the graph `add_graph` writes for `name`."""
    args = ["litematch", "export", "--weights", name, "-o", f"{name}.onnx"]
    if fp16:
        args += ["--precision", "f16"]
    if size is not None:
        args += ["--height", str(size[0]), "--width", str(size[1])]
    return shlex.join(args)


def _entry_file(name: str, directory: Path) -> tuple[Path, dict[str, Any]]:
    """The JSON file of `directory` whose entry has the name or alias `name`, and the entry
    (``<name>.json`` first, so other entries are read only to resolve an alias)."""
    exact = directory / f"{name}.json"
    paths = [exact] if exact.is_file() else sorted(p for p in directory.glob("*.json") if p.name != SCHEMA_FILE)
    for path in paths:
        if name in _names(entry := _read_entry(path)):
            return path, entry
    raise WeightsError(f"no entry named {name!r} in {directory}; register the checkpoint first "
                       "(`litematch weights add FILE --name N --variant V`), or pass --manifest-dir of the "
                       "manifest that holds it")


def _checkpoint_of(entry: dict[str, Any], directory: Path) -> Path:
    """The entry's checkpoint file, in ``<directory>/files/`` or where `resolve` looks, verified."""
    shipped = directory / "files" / entry["file"]
    path = shipped if shipped.is_file() else local_path(entry)
    if path is None:
        raise WeightsError(f"the checkpoint of {entry['name']!r} ({entry['file']}) is not on this machine; "
                           f"get it with `litematch weights fetch {entry['name']}` first")
    verify_file(path, entry)
    return path


def add_graph(name: str, *, manifest_dir: PathLike | None = None, fp16: bool = False,
              size: tuple[int, int] | None = None, replace: bool = False,
              log: Callable[[str], None] | None = None) -> Path:
    """Export the checkpoint of entry `name` to ONNX and record the graph in the entry; returns the graph.

    The entry is read from and written back to `manifest_dir` (default: the user manifest).
    The graph is ``<manifest_dir>/files/<entry name>.onnx`` (shipped with the package when that is
    ``weights_manifest/``), or for the user manifest ``<home>/weights/<entry name>.onnx``. The export
    is dynamic in H and W and verified against torch (at `size`, default
    `litematch_sdk.exporting.export.DEFAULT_EXAMPLE_SIZE`), exactly as ``litematch export --weights NAME``
    with the same options, whose command line is recorded. `fp16` stores an fp16 graph
    (float32 I/O). An existing graph is replaced only with `replace`.
    """
    from ..exporting.export import ExportError, export_onnx
    from .load import load_model

    directory = Path(manifest_dir) if manifest_dir is not None else user_manifest_dir()
    json_path, entry = _entry_file(name, directory)
    if entry.get("graph") is not None and not replace:
        raise WeightsError(f"{entry['name']!r} already lists the graph {entry['graph']['file']}; pass replace=True "
                           "(`litematch weights add-graph --force`) to export it again")
    file = f"{entry['name']}.onnx"
    dest = directory / "files" / file if manifest_dir is not None else cache_path({"file": file})
    if dest.exists() and not replace:
        raise WeightsError(f"{dest} already exists; pass replace=True (`--force`) to overwrite it")
    model, info = load_model(_checkpoint_of(entry, directory), iters=entry["default_iters"])
    height, width = size if size is not None else (None, None)
    with atomic_path(dest) as tmp:            # dest changes only once the export verified and the entry is valid
        try:
            report = export_onnx(model, tmp, dynamic=True, height=height, width=width, fp16=fp16,
                                 weights_sha256=entry["sha256"], iters=info.iters, random_init=False, log=log)
        except ExportError as e:
            raise WeightsError(f"exporting {entry['name']!r} failed: {e}") from None
        graph = {"file": file, "size_bytes": report.size_bytes, "sha256": sha256_file(tmp),
                 "checkpoint_sha256": entry["sha256"], "precision": report.metadata["precision"],
                 "iters": report.metadata["iters"], "command": export_command(entry["name"], fp16=fp16, size=size),
                 "urls": []}
        updated = {**entry, "graph": graph}
        errors = entry_errors(updated, json_path.stem)
        if errors:
            raise WeightsError(f"cannot record the graph of {entry['name']!r}: {'; '.join(errors)}")
    text = json.dumps(updated, indent=2) + "\n"
    atomic_write(json_path, lambda t: t.write_text(text, encoding="utf-8"))
    return dest
