"""Run an exported LiteMatch graph with onnxruntime only: no torch, no litematch_sdk needed.

    litematch export --variant base                       # once, on a machine with torch
    python examples/onnx_only.py export/litematch-base.onnx examples/data/left.png \
        examples/data/right.png -o disp.png [--raw disp.npy]

Needs numpy, opencv-python(-headless) and onnxruntime. Everything the pre-processing needs
(input names, pad multiple, colour order, static size) is read from the graph's metadata,
whose values are JSON strings (see export/README.md).
"""
from __future__ import annotations

import argparse
import io
import json
import os
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort


def graph_metadata(session: ort.InferenceSession) -> dict:
    """The graph's metadata with its JSON values decoded."""
    return {k: json.loads(v) for k, v in session.get_modelmeta().custom_metadata_map.items()}


def read_rgb(path: str, color_order: str) -> np.ndarray:
    """An image file as float32 HxWx3 in 0..255, channels in the graph's order."""
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"cannot read image {path}: missing file or not an image")
    img = bgr if color_order == "BGR" else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return img.astype(np.float32)


def padded_size(h: int, w: int, meta: dict) -> tuple[int, int]:
    """The network size for an HxW image: the static size, or H, W rounded up to the pad multiple."""
    if not meta["dynamic"]:
        if h > meta["height"] or w > meta["width"]:
            raise SystemExit(f"this graph is static {meta['height']}x{meta['width']} and the images are {h}x{w}; "
                             "resize them or export a dynamic graph")
        return meta["height"], meta["width"]
    m, lo = meta["pad_multiple"], meta["min_side"]
    return max(lo, -(-h // m) * m), max(lo, -(-w // m) * m)


def to_input(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """HxWx3 -> (1,3,H',W') with edge replication at the bottom and right."""
    h, w = img.shape[:2]
    padded = np.pad(img, ((0, size[0] - h), (0, size[1] - w), (0, 0)), mode="edge")
    return np.ascontiguousarray(padded.transpose(2, 0, 1)[None])


def infer(session: ort.InferenceSession, meta: dict, left: np.ndarray, right: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """Disparity (positive pixels) and confidence, both HxW, for an HxWx3 pair."""
    if left.shape != right.shape:
        raise SystemExit(f"left {left.shape} and right {right.shape} images must have the same size")
    h, w = left.shape[:2]
    size = padded_size(h, w, meta)
    feeds = {name: to_input(img, size) for name, img in zip(meta["input_names"], (left, right), strict=True)}
    disp, conf = session.run(meta["output_names"], feeds)
    return disp[0, 0, :h, :w], conf[0, 0, :h, :w]


def colorize(disp: np.ndarray) -> np.ndarray:
    """BGR image of the disparity, turbo colour map over its 1st..99th percentile."""
    lo, hi = np.percentile(disp, (1, 99))
    scaled = np.clip((disp - lo) / max(hi - lo, 1e-6), 0, 1)
    return cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)


def write_atomic(path: str, data: bytes) -> None:
    """Write via a temporary file in the same directory, then rename over `path`."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, target)


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array.astype(np.float32))
    return buf.getvalue()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="exported .onnx graph")
    parser.add_argument("left")
    parser.add_argument("right")
    parser.add_argument("-o", "--output", required=True, help="coloured disparity .png")
    parser.add_argument("--raw", help="also save the float32 disparity as .npy")
    args = parser.parse_args()

    session = ort.InferenceSession(args.model, providers=["CPUExecutionProvider"])
    meta = graph_metadata(session)
    if meta.get("random_init"):
        print("warning: this graph was exported from a RANDOMLY INITIALISED model; its output is meaningless")
    left, right = (read_rgb(p, meta["color_order"]) for p in (args.left, args.right))
    disp, conf = infer(session, meta, left, right)
    ok, png = cv2.imencode(".png", colorize(disp))
    if not ok:
        raise SystemExit("OpenCV could not encode the PNG")
    write_atomic(args.output, png.tobytes())
    if args.raw:
        write_atomic(args.raw, npy_bytes(disp))
    print(f"wrote {args.output}: disparity {disp.min():.2f}..{disp.max():.2f} px, mean confidence {conf.mean():.3f}")


if __name__ == "__main__":
    main()
