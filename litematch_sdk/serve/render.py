"""A prediction as the bytes of one response: coloured PNG, raw .npy / .pfm, or JSON."""
from __future__ import annotations

import base64
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..io import write_disparity
from ..matcher import StereoResult
from ..viz import ROBUST_PERCENTILES, colorize

OUTPUTS = ("png", "npy", "pfm", "json")
MEDIA_TYPES = {"png": "image/png", "npy": "application/octet-stream", "pfm": "application/x-pfm",
               "json": "application/json"}
#: Colour bar under the image: its height and the label band below it, in pixels.
BAR_HEIGHT, LABEL_HEIGHT = 16, 22


@dataclass(frozen=True)
class Rendered:
    body: bytes
    media_type: str
    headers: dict[str, str]


def color_range(result: StereoResult) -> tuple[float, float]:
    """The (vmin, vmax) the colour map spans: the robust percentiles of the valid disparity."""
    d = result.disparity[result.valid]
    if d.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(d, ROBUST_PERCENTILES)
    return float(lo), float(max(hi, lo + 1e-3))


def _png(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]) if rgb.ndim == 3 else rgb)
    if not ok:
        raise RuntimeError("OpenCV could not encode a PNG")
    return buf.tobytes()


def _with_colorbar(colored: np.ndarray, cmap: str, vmin: float, vmax: float) -> np.ndarray:
    """`colored` with a bar of the colour map below it, labelled with vmin and vmax in px."""
    w = colored.shape[1]
    ramp = np.tile(np.linspace(vmin, vmax, w, dtype=np.float32), (BAR_HEIGHT, 1))
    bar = colorize(ramp, cmap=cmap, vmin=vmin, vmax=vmax)
    labels = np.full((LABEL_HEIGHT, w, 3), 255, np.uint8)
    font, size = cv2.FONT_HERSHEY_SIMPLEX, 0.45
    for text, left in ((f"{vmin:.1f} px", True), (f"{vmax:.1f} px", False)):
        (tw, _), _ = cv2.getTextSize(text, font, size, 1)
        cv2.putText(labels, text, (2 if left else max(w - tw - 2, 0), LABEL_HEIGHT - 6), font, size, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return np.concatenate([colored, bar, labels], axis=0)


def colored_png(result: StereoResult, cmap: str, colorbar: bool) -> tuple[bytes, tuple[float, float]]:
    vmin, vmax = color_range(result)
    colored = result.colorize(cmap, vmin=vmin, vmax=vmax)
    if colorbar:
        colored = _with_colorbar(colored, cmap, vmin, vmax)
    return _png(colored), (vmin, vmax)


def _raw(result: StereoResult, suffix: str) -> bytes:
    """The disparity as `write_disparity` stores it (invalid pixels inf), read back as bytes."""
    with tempfile.TemporaryDirectory(prefix="litematch-serve-") as tmp:
        path = write_disparity(Path(tmp) / f"disparity{suffix}", result.disparity, result.valid)
        return path.read_bytes()


def summary(name: str, result: StereoResult) -> dict[str, Any]:
    """What every response says about the prediction (JSON body, or X-LiteMatch-* headers)."""
    m = result.metadata
    return {"model": name, "backend": m.get("backend"), "device": m.get("device"), "variant": m.get("variant"),
            "iters": m.get("iters"), "random_init": bool(m.get("random_init")),
            "weights_sha256": m.get("weights_sha256"), "height": int(result.disparity.shape[0]),
            "width": int(result.disparity.shape[1]), "network_size": list(m["network_size"]),
            "latency_ms": {k: round(v, 2) for k, v in m["latency_ms"].items()}}


def _headers(info: dict[str, Any]) -> dict[str, str]:
    return {"X-LiteMatch-Model": info["model"], "X-LiteMatch-Backend": str(info["backend"]),
            "X-LiteMatch-Random-Init": str(info["random_init"]).lower(),
            "X-LiteMatch-Size": f"{info['width']}x{info['height']}",
            "X-LiteMatch-Latency-Ms": f"{info['latency_ms']['total']:.2f}"}


def render(name: str, result: StereoResult, output: str, *, cmap: str = "turbo", colorbar: bool = False,
           confidence: bool = False) -> Rendered:
    """The response for `output` (png, npy, pfm or json); json carries base64 PNGs and the summary."""
    info = summary(name, result)
    headers = _headers(info)
    if output in ("npy", "pfm"):
        return Rendered(_raw(result, f".{output}"), MEDIA_TYPES[output], headers)
    png, (vmin, vmax) = colored_png(result, cmap, colorbar)
    headers["X-LiteMatch-Range"] = f"{vmin:.3f},{vmax:.3f}"
    if output == "png":
        return Rendered(png, MEDIA_TYPES["png"], headers)
    valid = result.valid
    body: dict[str, Any] = {
        **info, "range": {"vmin": vmin, "vmax": vmax, "cmap": cmap, "unit": "px"},
        "valid_share": float(valid.mean()),
        "disparity_median": float(np.median(result.disparity[valid])) if valid.any() else None,
        "disparity_png": base64.b64encode(png).decode(),
    }
    if confidence:
        body["confidence_mean"] = float(result.confidence.mean())
        body["confidence_png"] = base64.b64encode(_png(result.confidence_image())).decode()
    return Rendered(json.dumps(body).encode(), MEDIA_TYPES["json"], headers)
