"""The metadata an exported LiteMatch graph carries, and a summary of the graph itself.

Every value is stored JSON-encoded in the model's ``metadata_props``, so a reader gets back
ints, bools, lists, null and the config dict, not strings. The keys and values all come
from `litematch_sdk.core.config` and the exported model's config; export/README.md documents them.

This module never imports torch, and imports onnx only where a function needs it (not for an
onnxruntime session): the onnxruntime backend and ``litematch info`` use it on machines without
torch, and the CLI starts without loading onnx.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
from collections import Counter
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from .. import __version__
from .config import (
    DISPARITY_CONVENTION,
    INPUT_COLOR_ORDER,
    INPUT_RANGE,
    MIN_SIDE,
    PAD_MULTIPLE,
    VARIANTS,
    LiteMatchConfig,
)

if TYPE_CHECKING:
    import onnx

#: The dynamo exporter's lowest opset, and the one TensorRT parses best (see export/README.md).
DEFAULT_OPSET = 18
#: Graph input and output names: (N,3,H,W) float32 RGB pairs in, (N,1,H,W) maps out.
INPUT_NAMES = ("left", "right")
OUTPUT_NAMES = ("disparity", "confidence")
PRECISIONS = ("fp32", "fp16")

#: Every key `build_metadata` writes, in a stable order.
METADATA_KEYS = (
    "sdk_version", "variant", "iters", "max_disp", "disp_bins", "pad_multiple", "min_side",
    "input_names", "output_names", "input_range", "color_order", "disparity_convention",
    "weights_sha256", "random_init", "config", "opset", "precision", "dynamic", "height", "width",
    "batch", "export_date",
)


def build_metadata(config: LiteMatchConfig, *, weights_sha256: str | None, random_init: bool, opset: int,
                   precision: str, height: int | None, width: int | None, batch: int | None) -> dict[str, Any]:
    """The metadata of a graph exported from a model of `config`.

    `height`/`width` are the static input size, or None for a dynamic graph; `batch` is the
    static batch size, or None for a dynamic batch. `iters` is the IR iteration count baked
    into the graph (None for the single-pass base variant).
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if (height is None) != (width is None):
        raise ValueError("give both height and width for a static graph, or neither for a dynamic one")
    return {
        "sdk_version": __version__,
        "variant": config.variant,
        "iters": config.ir_iters if config.variant == "ir" else None,
        "max_disp": config.max_disp,
        "disp_bins": config.disp_bins,
        "pad_multiple": PAD_MULTIPLE,
        "min_side": MIN_SIDE,
        "input_names": list(INPUT_NAMES),
        "output_names": list(OUTPUT_NAMES),
        "input_range": list(INPUT_RANGE),
        "color_order": INPUT_COLOR_ORDER,
        "disparity_convention": DISPARITY_CONVENTION,
        "weights_sha256": weights_sha256,
        "random_init": bool(random_init),
        "config": config.to_dict(),
        "opset": opset,
        "precision": precision,
        "dynamic": height is None,
        "height": height,
        "width": width,
        "batch": batch,
        "export_date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def write_metadata(model: onnx.ModelProto, metadata: Mapping[str, Any]) -> None:
    """Store `metadata` in `model.metadata_props`, each value JSON-encoded (replaces existing keys)."""
    import onnx

    props = {p.key: p.value for p in model.metadata_props}
    props.update({k: json.dumps(v) for k, v in metadata.items()})
    onnx.helper.set_model_props(model, props)


def _decode(value: str) -> Any:
    try:
        return json.loads(value)
    except json.JSONDecodeError:              # a key written by another tool as a bare string
        return value


def _raw_props(source: Any) -> Mapping[str, str]:
    if isinstance(source, Mapping):
        return source
    if hasattr(source, "metadata_props"):      # an onnx.ModelProto
        return {p.key: p.value for p in source.metadata_props}
    if hasattr(source, "get_modelmeta"):       # an onnxruntime.InferenceSession
        return source.get_modelmeta().custom_metadata_map
    if isinstance(source, (str, os.PathLike)):
        import onnx

        if not os.path.isfile(source):
            raise FileNotFoundError(f"ONNX graph not found: {source}; check the path")
        return _raw_props(onnx.load(os.fspath(source), load_external_data=False))
    raise TypeError(f"cannot read ONNX metadata from {type(source).__name__}; pass a path, an onnx.ModelProto, "
                    "an onnxruntime.InferenceSession or its custom_metadata_map")


def read_metadata(source: str | os.PathLike | onnx.ModelProto | Any) -> dict[str, Any]:
    """Decoded metadata of a graph: from a path, a ModelProto, an onnxruntime session or its
    ``get_modelmeta().custom_metadata_map``. Values that are not JSON come back as strings."""
    return {k: _decode(v) for k, v in _raw_props(source).items()}


def missing_keys(metadata: Mapping[str, Any]) -> list[str]:
    """The LiteMatch keys absent from `metadata` (empty for a graph `litematch export` wrote)."""
    return [k for k in METADATA_KEYS if k not in metadata]


def _is_int(value: Any, lowest: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= lowest


def metadata_errors(metadata: Mapping[str, Any]) -> list[str]:
    """What is wrong with the values of a LiteMatch graph's metadata (empty when it is sound).

    Checked: the keys are all there; `variant` is known and `iters` fits it; `pad_multiple` is a
    positive power of two (the network halves its input several times) and `min_side` a positive
    integer; a static graph names its `height` and `width`, multiples of `pad_multiple`; `batch`,
    `dynamic`, `random_init`, `precision` and `weights_sha256` have their types.
    """
    missing = missing_keys(metadata)
    if missing:
        return [f"it lacks {', '.join(missing)}"]
    m, errors = metadata, []
    if m["variant"] not in VARIANTS:
        errors.append(f"variant={m['variant']!r} is not one of {', '.join(VARIANTS)}")
    elif m["variant"] == "ir" and not _is_int(m["iters"], 1):
        errors.append(f"iters={m['iters']!r} (an ir graph needs an iteration count >= 1)")
    elif m["variant"] == "base" and m["iters"] is not None:
        errors.append(f"iters={m['iters']!r} (a base graph has none)")
    pad = m["pad_multiple"]
    pad_ok = _is_int(pad, 1) and not pad & (pad - 1)
    if not pad_ok:
        errors.append(f"pad_multiple={pad!r} (must be a positive power of two; this SDK exports {PAD_MULTIPLE})")
    if not _is_int(m["min_side"], 1):
        errors.append(f"min_side={m['min_side']!r} (must be a positive integer)")
    if not isinstance(m["dynamic"], bool):
        errors.append(f"dynamic={m['dynamic']!r} (must be true or false)")
    elif not m["dynamic"]:
        for key in ("height", "width"):
            v = m[key]
            if not _is_int(v, 1) or (pad_ok and v % pad):
                errors.append(f"{key}={v!r} (a static graph needs a positive {key}, a multiple of pad_multiple)")
    if m["batch"] is not None and not _is_int(m["batch"], 1):
        errors.append(f"batch={m['batch']!r} (must be a positive integer, or null for a dynamic batch)")
    if not isinstance(m["random_init"], bool):
        errors.append(f"random_init={m['random_init']!r} (must be true or false)")
    if m["precision"] not in PRECISIONS:
        errors.append(f"precision={m['precision']!r} (must be one of {', '.join(PRECISIONS)})")
    sha = m["weights_sha256"]
    if sha is not None and not (isinstance(sha, str) and len(sha) == 64 and set(sha) <= set("0123456789abcdef")):
        errors.append(f"weights_sha256={sha!r} (must be 64 hex digits or null)")
    return errors


def op_histogram(model: onnx.ModelProto) -> dict[str, int]:
    """Node count per op type of the main graph, most frequent first."""
    return dict(Counter(n.op_type for n in model.graph.node).most_common())


def _value_info(v: onnx.ValueInfoProto) -> dict[str, Any]:
    import onnx

    t = v.type.tensor_type
    shape = [d.dim_param or (d.dim_value if d.HasField("dim_value") else None) for d in t.shape.dim]
    return {"name": v.name, "dtype": onnx.helper.tensor_dtype_to_np_dtype(t.elem_type).name, "shape": shape}


def graph_summary(model: onnx.ModelProto) -> dict[str, Any]:
    """Inputs and outputs (name, dtype, shape with symbolic dims as strings), node count, op histogram."""
    return {
        "inputs": [_value_info(v) for v in model.graph.input],
        "outputs": [_value_info(v) for v in model.graph.output],
        "node_count": len(model.graph.node),
        "op_histogram": op_histogram(model),
    }
