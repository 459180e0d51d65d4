"""Weight maps: declarative files (YAML or TOML) that say how a foreign checkpoint's tensors become
this SDK's, read and checked without torch (`litematch_sdk.weights.importing` applies them).

    format: litematch-map/1
    description: what the file is for
    variant: ir                       # optional: the variant the map is written for
    config: {ir_gate: none}           # LiteMatchConfig fields over the variant's paper config
    rename:                           # foreign name -> ours; first full regex match wins, \\1 groups
      - {from: 'update_block\\.flow_head\\.conv1\\.(weight|bias)', to: 'ir.disp_head.conv1.\\1'}
    keep: ['(e1|e2)\\..*']            # foreign names that are ours already
    ignore: ['cnet\\..*']             # foreign tensors deliberately left unused
    transforms:                       # on our names, after renaming, each op in order
      - tensor: 'ir\\.disp_head\\.conv2\\.(weight|bias)'
        ops: [{op: slice, dim: 0, start: 0, stop: 1}, {op: scale, factor: -1}]

Ops: ``slice`` (dim, start, stop), ``reshape`` (shape; -1 infers one side), ``flip`` (dim), ``scale``
(factor; with dim and index, only that one index of the dim). A map's sha256 is recorded with
every checkpoint imported through it.
"""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from ..core.config import VARIANTS, LiteMatchConfig
from .files import PathLike, WeightsError

MAP_FORMAT = "litematch-map/1"
#: Shipped maps live in ``weights_manifest/maps/``; `--map NAME` finds ``NAME.yaml`` or ``NAME.toml`` there.
MAPS_PACKAGE = "litematch_sdk.weights_manifest"
MAP_SUFFIXES = (".yaml", ".yml", ".toml")
_TOP_KEYS = {"format", "description", "variant", "config", "rename", "keep", "ignore", "transforms"}
#: Each op's required arguments and their types (a scale's dim/index come together or not at all).
OPS: dict[str, dict[str, type | tuple[type, ...]]] = {
    "slice": {"dim": int, "start": int, "stop": int},
    "reshape": {"shape": list},
    "flip": {"dim": int},
    "scale": {"factor": (int, float)},
}
_OPTIONAL = {"scale": {"dim": int, "index": int}}


@dataclass(frozen=True)
class Rename:
    pattern: re.Pattern[str]
    target: str


@dataclass(frozen=True)
class Transform:
    pattern: re.Pattern[str]
    ops: tuple[dict[str, Any], ...]
    where: str                       # e.g. "transforms[2]", for error messages


@dataclass(frozen=True)
class WeightMap:
    """A parsed map file; `sha256` is the digest of its bytes."""

    name: str
    path: Path | None
    sha256: str
    description: str
    variant: str | None
    config: dict[str, Any]
    rename: tuple[Rename, ...]
    keep: tuple[re.Pattern[str], ...]
    ignore: tuple[re.Pattern[str], ...]
    transforms: tuple[Transform, ...]

    def target(self, foreign: str) -> str | None:
        """Our name for a foreign tensor, or None when the map neither renames nor keeps it."""
        for rule in self.rename:
            if m := rule.pattern.fullmatch(foreign):
                return m.expand(rule.target)
        return foreign if any(p.fullmatch(foreign) for p in self.keep) else None

    def ignored(self, foreign: str) -> bool:
        return any(p.fullmatch(foreign) for p in self.ignore)


#: The map of `weights add` for a bare state dict: every tensor is already ours.
IDENTITY = WeightMap(name="identity", path=None, sha256=hashlib.sha256(b"").hexdigest(),
                     description="names as they are", variant=None, config={}, rename=(), keep=(re.compile(".*"),),
                     ignore=(), transforms=())


def shipped_maps_dir() -> Path:
    """The maps shipped with the package (``weights_manifest/maps``)."""
    return Path(str(resources.files(MAPS_PACKAGE))) / "maps"


def find_map(ref: PathLike) -> Path:
    """A map file: `ref` itself when it is a file, else a shipped map of that name."""
    path = Path(ref)
    if path.is_file():
        return path
    shipped = shipped_maps_dir()
    for suffix in ("", *MAP_SUFFIXES):
        candidate = shipped / f"{ref}{suffix}"
        if candidate.is_file():
            return candidate
    names = sorted(p.stem for p in shipped.glob("*") if p.suffix in MAP_SUFFIXES)
    raise WeightsError(f"map {str(ref)!r} is neither a file nor a shipped map; shipped maps: "
                       f"{', '.join(names) or 'none'} (in {shipped})")


def _regex(value: Any, where: str) -> re.Pattern[str]:
    if not isinstance(value, str):
        raise WeightsError(f"{where} must be a regular expression string, got {value!r}")
    try:
        return re.compile(value)
    except re.error as e:
        raise WeightsError(f"{where} {value!r} is not a valid regular expression ({e})") from None


def _list(raw: dict[str, Any], key: str) -> list[Any]:
    value = raw.get(key, [])
    if not isinstance(value, list):
        raise WeightsError(f"{key} must be a list, got {type(value).__name__}")
    return value


def _rename(item: Any, where: str) -> Rename:
    if not isinstance(item, dict) or set(item) != {"from", "to"} or not isinstance(item["to"], str):
        raise WeightsError(f"{where} must be a mapping with exactly 'from' (a regex) and 'to' (our name, \\1 for "
                           f"groups), got {item!r}")
    pattern = _regex(item["from"], f"{where}.from")
    try:                                 # expand against a match with as many (empty) groups as the pattern
        re.fullmatch("()" * pattern.groups, "").expand(item["to"])
    except (re.error, IndexError) as e:
        raise WeightsError(f"{where}.to '{item['to']}' does not fit {where}.from, which has {pattern.groups} "
                           f"group(s) ({e})") from None
    return Rename(pattern, item["to"])


def _op(op: Any, where: str) -> dict[str, Any]:
    if not isinstance(op, dict) or op.get("op") not in OPS:
        raise WeightsError(f"{where} must be a mapping whose 'op' is one of {', '.join(OPS)}, got {op!r}")
    kind = op["op"]
    required, optional = OPS[kind], _OPTIONAL.get(kind, {})
    unknown = sorted(set(op) - {"op"} - set(required) - set(optional))
    missing = sorted(set(required) - set(op))
    if unknown or missing:
        raise WeightsError(f"{where} ({kind}) takes {', '.join([*required, *optional])}: "
                           + "; ".join(f"{label} {', '.join(ks)}" for label, ks in (("unknown", unknown),
                                                                                  ("missing", missing)) if ks))
    for key, kind_type in {**required, **optional}.items():
        if key in op and (isinstance(op[key], bool) or not isinstance(op[key], kind_type)):
            raise WeightsError(f"{where}.{key} must be a {getattr(kind_type, '__name__', 'number')}, got {op[key]!r}")
    if kind == "scale" and ("dim" in op) != ("index" in op):
        raise WeightsError(f"{where} (scale) needs both dim and index to scale one index, or neither")
    if kind == "reshape" and not all(isinstance(s, int) and not isinstance(s, bool) for s in op["shape"]):
        raise WeightsError(f"{where}.shape must be a list of whole numbers, got {op['shape']!r}")
    return dict(op)


def _transform(item: Any, where: str) -> Transform:
    if not isinstance(item, dict) or set(item) != {"tensor", "ops"} or not isinstance(item["ops"], list):
        raise WeightsError(f"{where} must be a mapping with 'tensor' (a regex on our names) and 'ops' (a list), "
                           f"got {item!r}")
    ops = tuple(_op(op, f"{where}.ops[{i}]") for i, op in enumerate(item["ops"]))
    return Transform(_regex(item["tensor"], f"{where}.tensor"), ops, where)


def _config(value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise WeightsError(f"config must be a mapping of LiteMatchConfig fields, got {value!r}")
    if "variant" in value:
        raise WeightsError("config must not set variant: give it as the map's 'variant' or `--variant`")
    try:
        LiteMatchConfig.from_dict({**LiteMatchConfig().to_dict(), **value})
    except (TypeError, ValueError) as e:
        raise WeightsError(f"config: {e}") from None
    return dict(value)


def _parse_text(data: bytes, path: Path) -> Any:
    """YAML, or TOML for a ``.toml`` file (Python 3.11's tomllib)."""
    if path.suffix != ".toml":
        try:
            return yaml.safe_load(data)
        except yaml.YAMLError as e:
            raise WeightsError(f"map {path} is not valid YAML: {e}") from None
    try:
        import tomllib
    except ImportError:
        raise WeightsError(f"map {path}: TOML maps need Python 3.11 or later; write the map as YAML") from None
    try:
        return tomllib.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise WeightsError(f"map {path} is not valid TOML: {e}") from None


def read_map(ref: PathLike) -> WeightMap:
    """Read and check a map file (path or shipped map name); every error names the key that is wrong."""
    path = find_map(ref)
    data = path.read_bytes()
    raw = _parse_text(data, path)
    try:
        if not isinstance(raw, dict):
            raise WeightsError(f"the file must be a mapping with format: {MAP_FORMAT}")
        unknown = sorted(set(raw) - _TOP_KEYS)
        if unknown:
            raise WeightsError(f"unknown key(s) {unknown}; a map has {sorted(_TOP_KEYS)}")
        if raw.get("format") != MAP_FORMAT:
            raise WeightsError(f"format must be {MAP_FORMAT!r}, got {raw.get('format')!r}")
        variant = raw.get("variant")
        if variant is not None and variant not in VARIANTS:
            raise WeightsError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
        return WeightMap(
            name=path.stem, path=path, sha256=hashlib.sha256(data).hexdigest(),
            description=str(raw.get("description", "")), variant=variant, config=_config(raw.get("config", {})),
            rename=tuple(_rename(r, f"rename[{i}]") for i, r in enumerate(_list(raw, "rename"))),
            keep=tuple(_regex(p, f"keep[{i}]") for i, p in enumerate(_list(raw, "keep"))),
            ignore=tuple(_regex(p, f"ignore[{i}]") for i, p in enumerate(_list(raw, "ignore"))),
            transforms=tuple(_transform(t, f"transforms[{i}]") for i, t in enumerate(_list(raw, "transforms"))))
    except WeightsError as e:
        raise WeightsError(f"map {path}: {e}") from None
