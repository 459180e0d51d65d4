"""The weights manifest: where entries and files live, schema validation, lookup, registration.

Entries come from the shipped manifest (``litematch_sdk.weights_manifest``, or the directory in
``$LITEMATCH_MANIFEST_DIR``) and from the user's manifest ``<home>/manifest/``, where ``<home>``
is ``$LITEMATCH_HOME``, else ``$XDG_CACHE_HOME/litematch``, else ``~/.cache/litematch``.
A checkpoint file is looked up in ``<shipped manifest>/files/`` and then in ``<home>/weights/``.
"""
from __future__ import annotations

import functools
import json
import os
import re
import shutil
from collections.abc import Iterable
from importlib import resources
from pathlib import Path
from typing import Any

from ..core.config import LiteMatchConfig
from ..data.provenance import KEYS as PROVENANCE_KEYS
from ..data.provenance import of_meta
from ..io import atomic_write
from ..io.cache import home_dir
from .files import FORMAT, PathLike, WeightsError, sha256_file

PACKAGE = "litematch_sdk.weights_manifest"
SCHEMA_FILE = "schema.json"
ENV_MANIFEST_DIR = "LITEMATCH_MANIFEST_DIR"

_SCHEMA_KEYWORDS = {"$schema", "title", "description", "type", "enum", "const", "pattern", "minLength",
                    "minimum", "required", "properties", "additionalProperties", "items"}
_JSON_TYPES: dict[str, type | tuple[type, ...]] = {
    "object": dict, "array": list, "string": str, "integer": int, "number": (int, float),
    "boolean": bool, "null": type(None)}


# --------------------------------------------------------------------------- locations

def shipped_dir() -> Path:
    """The shipped manifest directory, or ``$LITEMATCH_MANIFEST_DIR`` when set."""
    override = os.environ.get(ENV_MANIFEST_DIR)
    return Path(override) if override else Path(str(resources.files(PACKAGE)))


def user_manifest_dir() -> Path:
    return home_dir() / "manifest"


def cache_path(entry: dict[str, Any]) -> Path:
    """Where a downloaded (or user-registered) checkpoint file of `entry` lives."""
    return home_dir() / "weights" / entry["file"]


def local_path(entry: dict[str, Any]) -> Path | None:
    """The shipped file, else the cached file, of `entry`; None when neither exists (unverified)."""
    for path in (shipped_dir() / "files" / entry["file"], cache_path(entry)):
        if path.is_file():
            return path
    return None


# --------------------------------------------------------------------------- validation

def _is_type(value: Any, name: str) -> bool:
    if isinstance(value, bool) and name in ("integer", "number"):
        return False
    return isinstance(value, _JSON_TYPES[name])


def _json_type(value: Any) -> str:
    return next((name for name in _JSON_TYPES if _is_type(value, name)), type(value).__name__)


def _object_errors(value: dict[str, Any], schema: dict[str, Any], where: str) -> list[str]:
    errs = [f"{where}: missing key {k!r}" for k in schema.get("required", ()) if k not in value]
    props, extra = schema.get("properties", {}), schema.get("additionalProperties", True)
    for key, item in value.items():
        sub = props.get(key, extra)
        if sub is False:
            errs.append(f"{where}: unexpected key {key!r}")
        elif isinstance(sub, dict):
            errs += schema_errors(item, sub, f"{where}.{key}")
    return errs


def schema_errors(value: Any, schema: dict[str, Any], where: str = "$") -> list[str]:
    """Problems of `value` against a JSON schema using only the keywords of ``schema.json``."""
    unknown = set(schema) - _SCHEMA_KEYWORDS
    if unknown:
        raise ValueError(f"schema at {where} uses unsupported keywords {sorted(unknown)}; "
                         f"this validator knows {sorted(_SCHEMA_KEYWORDS)}")
    types = schema.get("type")
    names = [types] if isinstance(types, str) else types
    if names and not any(_is_type(value, t) for t in names):
        return [f"{where}: expected {' or '.join(names)}, got {_json_type(value)}"]
    errs = []
    if "enum" in schema and value not in schema["enum"]:
        errs.append(f"{where}: {value!r} is not one of {schema['enum']}")
    if "const" in schema and value != schema["const"]:
        errs.append(f"{where}: must be {schema['const']!r}, got {value!r}")
    if isinstance(value, str) and "pattern" in schema and not re.search(schema["pattern"], value):
        errs.append(f"{where}: {value!r} does not match {schema['pattern']!r}")
    if isinstance(value, str) and len(value) < schema.get("minLength", 0):
        errs.append(f"{where}: must have at least {schema['minLength']} characters")
    if _is_type(value, "number") and value < schema.get("minimum", value):
        errs.append(f"{where}: {value} is below the minimum {schema['minimum']}")
    if isinstance(value, dict):
        errs += _object_errors(value, schema, where)
    if isinstance(value, list) and "items" in schema:
        for i, item in enumerate(value):
            errs += schema_errors(item, schema["items"], f"{where}[{i}]")
    return errs


@functools.cache
def load_schema() -> dict[str, Any]:
    """The manifest entry schema shipped with the package."""
    return json.loads(resources.files(PACKAGE).joinpath(SCHEMA_FILE).read_text(encoding="utf-8"))


def entry_errors(entry: Any, stem: str | None = None) -> list[str]:
    """Schema problems of a manifest entry, plus its config, variant and (given `stem`) file name."""
    errs = schema_errors(entry, load_schema())
    if errs:
        return errs
    if stem is not None and entry["name"] != stem:
        errs.append(f"$.name {entry['name']!r} must equal the JSON file's name {stem!r}")
    if (entry["default_iters"] is None) != (entry["variant"] == "base"):
        errs.append("$.default_iters must be null for the base variant and an integer for ir")
    errs += _graph_errors(entry)
    try:
        variant = LiteMatchConfig.from_dict(entry["config"]).variant
    except (TypeError, ValueError) as e:
        return errs + [f"$.config: {e}"]
    if variant != entry["variant"]:
        errs.append(f"$.config is for variant {variant!r} but $.variant is {entry['variant']!r}")
    return errs


def _graph_errors(entry: dict[str, Any]) -> list[str]:
    """A graph record must be of this entry's checkpoint, with its default iterations."""
    graph = entry.get("graph")
    if graph is None:
        return []
    errs = []
    if graph["checkpoint_sha256"] != entry["sha256"]:
        errs.append("$.graph.checkpoint_sha256 differs from $.sha256: the graph was exported from other weights; "
                    f"export it again with `litematch weights add-graph {entry['name']} --force`")
    if graph["iters"] != entry["default_iters"]:
        errs.append(f"$.graph.iters {graph['iters']!r} must equal $.default_iters {entry['default_iters']!r}")
    if graph["file"] == entry["file"]:
        errs.append("$.graph.file must differ from $.file")
    return errs


# --------------------------------------------------------------------------- lookup

def _read_entry(path: Path) -> dict[str, Any]:
    try:
        entry = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise WeightsError(f"manifest file {path} is not readable JSON ({e}); fix or delete it") from None
    errs = entry_errors(entry, path.stem)
    if errs:
        raise WeightsError(f"manifest file {path} is invalid: {'; '.join(errs)}; fix or delete it")
    return entry


def _names(entry: dict[str, Any]) -> set[str]:
    return {entry["name"], *entry["aliases"]}


def _load() -> list[tuple[Path, dict[str, Any]]]:
    """(file, entry) of the shipped then the user manifest; names and aliases must be unique."""
    items = [(path, _read_entry(path)) for d in (shipped_dir(), user_manifest_dir()) if d.is_dir()
             for path in sorted(d.glob("*.json")) if path.name != SCHEMA_FILE]
    owner: dict[str, Path] = {}
    for path, entry in items:
        for key in _names(entry):
            if key in owner:
                raise WeightsError(f"checkpoint name {key!r} is defined by both {owner[key]} and {path}; "
                                   "rename or delete one of them")
            owner[key] = path
    return items


def list_entries() -> list[dict[str, Any]]:
    """Every manifest entry: the shipped ones, then the user's."""
    return [entry for _, entry in _load()]


def _describe(entries: Iterable[dict[str, Any]]) -> str:
    return ", ".join(e["name"] + (f" (aliases: {', '.join(e['aliases'])})" if e["aliases"] else "")
                     for e in entries)


def find_entry(name: str) -> dict[str, Any]:
    """The entry whose name or alias is `name`; the error lists the valid ones."""
    entries = list_entries()
    for entry in entries:
        if name in _names(entry):
            return entry
    if not entries:
        raise WeightsError(f"unknown checkpoint {name!r}: no checkpoints are registered (manifests: "
                           f"{shipped_dir()}, {user_manifest_dir()}); pass the path of a checkpoint file or "
                           "register one with `litematch weights add FILE --name N --variant V`")
    raise WeightsError(f"unknown checkpoint {name!r}; valid names: {_describe(entries)}; "
                       "or pass the path of a checkpoint file")


# --------------------------------------------------------------------------- registration

def stored_name(src: Path, name: str, manifest_dir: PathLike | None = None) -> str:
    """The file name an entry `name` records for checkpoint `src`: ``<name>.pt``, never `src`'s own
    base name (two runs' ``last.pt`` are different checkpoints; entry names are unique, so file
    names are too). A file already in the ``files/`` folder of the manifest it is registered in
    (a release) keeps its name: that is where `resolve` finds it."""
    src_dir = src.resolve().parent
    if any(src_dir == (Path(d) / "files").resolve() for d in {shipped_dir(), Path(manifest_dir or shipped_dir())}):
        return src.name
    return f"{name}.pt"


def _new_entry(src: Path, *, name: str, variant: str, aliases: Iterable[str], urls: Iterable[str],
               license: str, provenance: dict[str, Any] | None,
               metrics: dict[str, Any] | None, file: str) -> dict[str, Any]:
    from .checkpoint import read_checkpoint

    ckpt = read_checkpoint(src)
    cfg = ckpt.config
    if cfg.variant != variant:
        raise WeightsError(f"{src} holds a {cfg.variant!r} checkpoint, not {variant!r}; "
                           f"register it with variant {cfg.variant!r}")
    return {
        "name": name, "aliases": list(aliases), "variant": variant,
        "default_iters": cfg.ir_iters if variant == "ir" else None,
        "config": json.loads(json.dumps(cfg.to_dict())), "file": file,
        "size_bytes": src.stat().st_size, "params": param_count(cfg), "sha256": sha256_file(src), "urls": list(urls),
        "format": FORMAT, "license": license,
        "provenance": provenance if provenance is not None else _provenance(ckpt.meta),
        "metrics": metrics or {},
    }


def param_count(config: LiteMatchConfig) -> int:
    """Parameters of the model `config` describes, built on torch's meta device (no memory). Needs
    torch; an entry records it (``params``) so that a light install lists it."""
    import torch

    from ..model import build_model

    with torch.device("meta"):
        model = build_model(config.variant, config=config)
    return sum(p.numel() for p in model.parameters())


def _provenance(meta: dict[str, Any]) -> dict[str, Any]:
    """The trainer's record (see `litematch_sdk.data.provenance`), with every required key present."""
    return of_meta(meta) or dict.fromkeys(PROVENANCE_KEYS)


def metrics_from_eval(report: dict[str, Any], weights_sha256: str | None = None) -> dict[str, dict[str, Any]]:
    """A manifest ``metrics`` set from a `litematch eval --json` report.

    With `weights_sha256`, a report that records other weights is refused.

    The set is named ``<dataset>-<pairs>[x<size>]`` and holds the report's command, the model's
    image-wise metrics over all valid pixels (``epe``, ``d1``, ``bad1`` ...), ``noc_``-prefixed
    ones where the data has an occlusion mask, and ``<baseline>_``-prefixed ones for each baseline
    that ran in the same evaluation.
    """
    try:
        name = f"{report['dataset']}-{report['pairs']}" + (f"x{report['size']}" if report.get("size") else "")
        values: dict[str, Any] = {"command": report["command"]}
        for method, result in report["results"].items():
            prefix = "" if method == "model" else f"{method}_"
            for region, m in result["aggregate"]["image"].items():
                region_prefix = "" if region == "all" else f"{region}_"
                values.update({f"{prefix}{region_prefix}{k}": v for k, v in m.items() if v is not None})
    except (KeyError, TypeError, AttributeError) as e:
        raise WeightsError(f"not a `litematch eval --json` report (missing {e}); write one with "
                           "`litematch eval ... --json OUT.json`") from None
    evaluated = report.get("weights_sha256")
    if weights_sha256 is not None and evaluated not in (None, weights_sha256):
        raise WeightsError(f"the report evaluated weights {evaluated[:12]}..., not these ({weights_sha256[:12]}...); "
                           "evaluate this checkpoint and pass that report")
    if report.get("random_weights"):
        raise WeightsError("this evaluation ran random weights (--random-weights); its metrics describe no checkpoint")
    return {name: values}


def _check_free(entry: dict[str, Any], dest: Path, replace: bool) -> None:
    if dest.exists() and not replace:
        raise WeightsError(f"{dest} already exists; pass replace=True (`litematch weights add --force`) "
                           "to overwrite it")
    for path, other in _load():
        clash = _names(other) & _names(entry)
        if clash and path.resolve() != dest.resolve():
            raise WeightsError(f"name(s) {sorted(clash)} already used by {path}; choose another name or alias")
        if other["file"] == entry["file"] and other["sha256"] != entry["sha256"] and path.resolve() != dest.resolve():
            raise WeightsError(f"{path} keeps another checkpoint as {entry['file']!r}; choose another name")


def _place_file(src: Path, entry: dict[str, Any], replace: bool) -> None:
    """Copy `src` into the cache unless the same file is already where `resolve` looks; with
    `replace` a different cached file of this entry's name (an entry re-registered) is overwritten."""
    local = local_path(entry)
    if local is None or (replace and local == cache_path(entry) and sha256_file(local) != entry["sha256"]):
        atomic_write(cache_path(entry), lambda tmp: shutil.copyfile(src, tmp))
    elif sha256_file(local) != entry["sha256"]:
        hint = ("pass replace=True (`litematch weights add --force`) to replace it" if local == cache_path(entry)
                else "it is shipped with the package; register yours under another name")
        raise WeightsError(f"a different file named {entry['file']!r} is already at {local}; {hint}")


def add_entry(file: PathLike, *, name: str, variant: str, aliases: Iterable[str] = (),
              urls: Iterable[str] = (), license: str = "unspecified",
              provenance: dict[str, Any] | None = None, metrics: dict[str, Any] | None = None,
              manifest_dir: PathLike | None = None, replace: bool = False) -> Path:
    """Register a checkpoint file under `name`; returns the written ``<name>.json``.

    Size, sha256 and config come from the file; provenance defaults to the checkpoint's
    meta. The entry goes to the user manifest unless `manifest_dir` is given, and the file is
    copied into the cache as ``<home>/weights/<name>.pt`` (`stored_name`) unless it is already
    shipped or cached there.
    """
    src = Path(file)
    entry = _new_entry(src, name=name, variant=variant, aliases=aliases, urls=urls, license=license,
                       provenance=provenance, metrics=metrics, file=stored_name(src, name, manifest_dir))
    errs = entry_errors(entry)
    if errs:
        raise WeightsError(f"cannot register {src} as {name!r}: {'; '.join(errs)}")
    dest = Path(manifest_dir or user_manifest_dir()) / f"{name}.json"
    _check_free(entry, dest, replace)
    _place_file(src, entry, replace)
    return atomic_write(dest, lambda tmp: tmp.write_text(json.dumps(entry, indent=2) + "\n", encoding="utf-8"))
