"""A prediction as the bytes of one response: coloured PNG, raw .npy / .pfm, or JSON.

Disparity and depth answer alike; a `Quantity` holds the values, their validity, their unit and
the SDK writer of their raw files (`io.write_disparity`: inf = invalid; `pointcloud.write_depth`:
NaN = invalid), so the raw bodies are byte for byte what `litematch infer` writes.
"""
from __future__ import annotations

import base64
import json
import string
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

import cv2
import numpy as np

from ..geometry.depth_limits import kept_range
from ..geometry.pointcloud import write_depth
from ..io import write_disparity
from ..runtime.result import StereoResult
from ..runtime.viz import ROBUST_PERCENTILES, colorize

MEDIA_TYPES = {"png": "image/png", "npy": "application/octet-stream", "pfm": "application/x-pfm",
               "json": "application/json"}
#: Colour bar under the image: its height and the label band below it, in pixels.
BAR_HEIGHT, LABEL_HEIGHT = 16, 22
#: What a header value keeps as it is: printable ASCII but "%", which marks the percent-escapes.
_HEADER_SAFE = "".join(c for c in string.printable if c not in "%\t\n\r\x0b\x0c")


@dataclass(frozen=True)
class Rendered:
    body: bytes
    media_type: str
    headers: dict[str, str]


@dataclass(frozen=True, eq=False)
class Quantity:
    """One HxW map to answer with: its name ("disparity", "depth"), values, validity and unit."""

    name: str
    values: np.ndarray
    valid: np.ndarray
    unit: str
    write: Callable[[Path, np.ndarray, np.ndarray], Path]


def disparity_of(result: StereoResult) -> Quantity:
    return Quantity("disparity", result.disparity, result.valid, "px", write_disparity)


def depth_of(result: StereoResult, unit: str, min_depth: float | None = None,
             max_depth: float | None = None) -> Quantity:
    """Depth in the rig's `unit` (the result must come from ``predict(..., rig=)``), beyond the rig's far
    limit dropped unless `max_depth` is given (`geometry.depth_limits.kept_range`, which records the range)."""
    min_depth, max_depth = kept_range(result, (min_depth, max_depth))
    depth = result.to_depth(min_depth=min_depth, max_depth=max_depth)
    return Quantity("depth", depth, np.isfinite(depth), unit,
                    lambda path, values, _valid: write_depth(path, values, unit))


def color_range(q: Quantity) -> tuple[float, float]:
    """The (vmin, vmax) the colour map spans: the robust percentiles of the valid values."""
    v = q.values[q.valid]
    if v.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(v, ROBUST_PERCENTILES)
    return float(lo), float(max(hi, lo + 1e-3))


def _png(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]) if rgb.ndim == 3 else rgb)
    if not ok:
        raise RuntimeError("OpenCV could not encode a PNG")
    return buf.tobytes()


def _with_colorbar(colored: np.ndarray, cmap: str, vmin: float, vmax: float, unit: str) -> np.ndarray:
    """`colored` with a bar of the colour map below it, its ends labelled in `unit`."""
    w = colored.shape[1]
    ramp = np.tile(np.linspace(vmin, vmax, w, dtype=np.float32), (BAR_HEIGHT, 1))
    bar = colorize(ramp, cmap=cmap, vmin=vmin, vmax=vmax)
    labels = np.full((LABEL_HEIGHT, w, 3), 255, np.uint8)
    font, size, digits = cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1 if unit == "px" else 2
    for text, left in ((f"{vmin:.{digits}f} {unit}", True), (f"{vmax:.{digits}f} {unit}", False)):
        (tw, _), _ = cv2.getTextSize(text, font, size, 1)
        cv2.putText(labels, text, (2 if left else max(w - tw - 2, 0), LABEL_HEIGHT - 6), font, size, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return np.concatenate([colored, bar, labels], axis=0)


def colored_png(q: Quantity, cmap: str, colorbar: bool) -> tuple[bytes, tuple[float, float]]:
    vmin, vmax = color_range(q)
    colored = colorize(q.values, cmap=cmap, vmin=vmin, vmax=vmax, valid=q.valid)
    if colorbar:
        colored = _with_colorbar(colored, cmap, vmin, vmax, q.unit)
    return _png(colored), (vmin, vmax)


def _raw(q: Quantity, suffix: str) -> bytes:
    """The values as the SDK writes them to a file, read back as bytes."""
    with tempfile.TemporaryDirectory(prefix="litematch-serve-") as tmp:
        return q.write(Path(tmp) / f"{q.name}{suffix}", q.values, q.valid).read_bytes()


def summary(name: str, result: StereoResult) -> dict[str, Any]:
    """What every response says about the prediction (JSON body, or X-LiteMatch-* headers)."""
    m = result.metadata
    limits = {"depth_limits": m["depth_limits"]} if "depth_limits" in m else {}
    return {**limits, "model": name, "backend": m.get("backend"), "device": m.get("device"),
            "variant": m.get("variant"),
            "iters": m.get("iters"), "random_init": bool(m.get("random_init")),
            "weights_sha256": m.get("weights_sha256"), "height": int(result.disparity.shape[0]),
            "width": int(result.disparity.shape[1]), "network_size": list(m["network_size"]),
            "latency_ms": {k: round(v, 2) for k, v in m["latency_ms"].items()}}


def header_value(text: str) -> str:
    """`text` as a header value: printable ASCII kept, anything else (non-ASCII, CR/LF, "%") percent-encoded
    as UTF-8, so a model file named "modèle" neither fails every response (HTTP headers are latin-1)
    nor injects a header."""
    return quote(text, safe=_HEADER_SAFE)


def _headers(info: dict[str, Any]) -> dict[str, str]:
    return {"X-LiteMatch-Model": header_value(info["model"]), "X-LiteMatch-Backend": str(info["backend"]),
            "X-LiteMatch-Random-Init": str(info["random_init"]).lower(),
            "X-LiteMatch-Size": f"{info['width']}x{info['height']}",
            "X-LiteMatch-Latency-Ms": f"{info['latency_ms']['total']:.2f}",
            **({"X-LiteMatch-Max-Depth": f"{info['depth_limits']['max_depth']:g}"} if "depth_limits" in info else {})}


def render(name: str, result: StereoResult, q: Quantity, output: str, *, cmap: str = "turbo",
           colorbar: bool = False, confidence: bool = False) -> Rendered:
    """The response for `output` (png, npy, pfm or json); json carries base64 PNGs and the summary."""
    info = summary(name, result)
    headers = {**_headers(info), "X-LiteMatch-Unit": q.unit}
    if output in ("npy", "pfm"):
        return Rendered(_raw(q, f".{output}"), MEDIA_TYPES[output], headers)
    png, (vmin, vmax) = colored_png(q, cmap, colorbar)
    headers["X-LiteMatch-Range"] = f"{vmin:.3f},{vmax:.3f}"
    if output == "png":
        return Rendered(png, MEDIA_TYPES["png"], headers)
    body: dict[str, Any] = {
        **info, "range": {"vmin": vmin, "vmax": vmax, "cmap": cmap, "unit": q.unit},
        "valid_share": float(q.valid.mean()),
        f"{q.name}_median": float(np.median(q.values[q.valid])) if q.valid.any() else None,
        f"{q.name}_png": base64.b64encode(png).decode(),
    }
    if confidence:
        body["confidence_mean"] = float(result.confidence.mean())
        body["confidence_png"] = base64.b64encode(_png(result.confidence_image())).decode()
    return Rendered(json.dumps(body).encode(), MEDIA_TYPES["json"], headers)
