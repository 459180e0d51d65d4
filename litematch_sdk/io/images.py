"""Reading and writing images: any path, array or PIL image in, float32 HxWx3 RGB in 0..255 out (the
model's input convention, `litematch_sdk.core.config.INPUT_RANGE`); the value range of an array is
its dtype's, declared, or guessed once (`guess_range`). Every write is atomic (`atomic`)."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image
from PIL.PngImagePlugin import PngInfo

from .atomic import PathLike, atomic_write

IMAGE_DTYPES = ("uint8", "uint16", "float32", "float64")
ValueRange = tuple[float, float]
#: The value range of each integer image dtype; float images are 0..1 or 0..255 (`guess_range`).
DTYPE_RANGES: dict[str, ValueRange] = {"uint8": (0.0, 255.0), "uint16": (0.0, 65535.0)}
#: Values may overshoot a declared range by this fraction of its span (resampling ringing) and are clipped.
RANGE_TOLERANCE = 0.01
SAVE_FORMATS = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".bmp": "BMP", ".tif": "TIFF", ".tiff": "TIFF"}


class ImageError(ValueError):
    """An image or disparity file or array that cannot be read, decoded or written."""


def existing_file(path: PathLike) -> Path:
    p = Path(path)
    if not p.is_file():
        raise ImageError(f"file not found: {p}; check the path")
    return p


def cv2_read(path: PathLike) -> np.ndarray:
    """Decode a file with OpenCV at its native depth and channel count (BGR order)."""
    p = existing_file(path)
    buf = np.fromfile(p, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise ImageError(f"cannot decode {p}: the file is corrupt or not an image format OpenCV reads")
    return img


def _pil_to_array(img: Image.Image) -> np.ndarray:
    """A PIL image as an array at its native depth. Modes ``I`` (32-bit integers, what
    ``convert('I')`` of a 16-bit PNG gives) and ``I;16*`` are 16-bit data: uint16."""
    if img.mode == "I" or img.mode.startswith("I;16"):
        arr = np.asarray(img)
        if arr.size and (arr.min() < 0 or arr.max() > 65535):
            raise ImageError(f"PIL mode {img.mode!r} image holds values {arr.min()}..{arr.max()}, outside the "
                             "16-bit range 0..65535; pass it as a float array with value_range=(low, high)")
        return arr.astype(np.uint16)
    if img.mode not in ("L", "RGB", "RGBA", "F"):
        img = img.convert("RGBA" if "A" in img.getbands() else "RGB")
    return np.asarray(img)


def read_array(src: PathLike | np.ndarray | Image.Image, *, bgr: bool = False) -> np.ndarray:
    """An image at its native dtype as HxWx1 (grey) or HxWx3 (RGB order); alpha is dropped.

    Files and PIL images are always decoded in the right colour order; ``bgr=True`` declares
    an array input to be in OpenCV's BGR order.
    """
    if isinstance(src, np.ndarray):
        arr = src
    elif isinstance(src, Image.Image):
        arr, bgr = _pil_to_array(src), False
    elif isinstance(src, (str, os.PathLike)):
        arr, bgr = cv2_read(src), True
    else:
        raise ImageError(f"cannot load an image from {type(src).__name__}; pass a path, a numpy array or a PIL image")
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3:
        raise ImageError(f"expected an HxW, HxWx3 or HxWx4 image array, got shape {arr.shape}")
    if arr.shape[2] not in (1, 3, 4):
        raise ImageError(f"unsupported channel count {arr.shape[2]} (shape {arr.shape}); "
                         "use 1 (grey), 3 (RGB) or 4 (RGBA) channels")
    if arr.size == 0:
        raise ImageError(f"empty image array of shape {arr.shape}")
    if arr.dtype.name not in IMAGE_DTYPES:
        raise ImageError(f"unsupported image dtype {arr.dtype.name}; use one of {', '.join(IMAGE_DTYPES)}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise ImageError("float image contains NaN or inf values; replace them (e.g. np.nan_to_num) first")
    rgb = arr[:, :, :3]
    return rgb[:, :, ::-1] if bgr and rgb.shape[2] == 3 else rgb


def guess_range(arr: np.ndarray) -> ValueRange:
    """The value range of an image array: by dtype for integers; for floats 0..1 when the
    maximum is <= 1 (+ `RANGE_TOLERANCE`), else 0..255. Negative floats and floats above 255
    are refused."""
    if arr.dtype.kind != "f":
        return DTYPE_RANGES[arr.dtype.name]
    lo, hi = float(arr.min()), float(arr.max())
    if lo < 0:
        raise ImageError(f"float image has negative values (min {lo:.4g}); LiteMatch takes 0..1 or 0..255 "
                         "images: if its range is e.g. -1..1, say so with value_range=(-1, 1)")
    if hi > 255:
        raise ImageError(f"float image has values up to {hi:.4g}, above 255; say its range with "
                         "value_range=(0, high), e.g. (0, 4095) for 12-bit or (0, 65535) for 16-bit data")
    return (0.0, 1.0) if hi <= 1.0 + RANGE_TOLERANCE else (0.0, 255.0)


def check_range(value_range: Any) -> ValueRange:
    """`value_range` as a (low, high) float pair with low < high, or a clear error."""
    try:
        lo, hi = (float(v) for v in value_range)
    except (TypeError, ValueError):
        raise ImageError(f"value_range must be a (low, high) pair such as (0, 1) or (0, 255), got "
                         f"{value_range!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ImageError(f"value_range must be two finite numbers with low < high, got ({lo}, {hi})")
    return lo, hi


def to_rgb255(arr: np.ndarray, value_range: ValueRange) -> np.ndarray:
    """An HxWx1 or HxWx3 array with values in `value_range` as float32 HxWx3 RGB 0..255.

    Values outside the range by up to `RANGE_TOLERANCE` of its span (resampling overshoot)
    are clipped; further out, the range is wrong and the image is refused.
    """
    lo, hi = value_range
    span = hi - lo
    vmin, vmax = float(arr.min()), float(arr.max())
    if vmin < lo - RANGE_TOLERANCE * span or vmax > hi + RANGE_TOLERANCE * span:
        raise ImageError(f"image values {vmin:.4g}..{vmax:.4g} lie outside value_range ({lo:g}, {hi:g}); "
                         "pass the range the image really has")
    x = arr.astype(np.float32)
    if (lo, hi) != (0.0, 255.0):
        x = (x - np.float32(lo)) * np.float32(255.0 / span)
    x = np.clip(x, 0.0, 255.0)
    return np.ascontiguousarray(np.broadcast_to(x, (*x.shape[:2], 3)), dtype=np.float32)


def load_image(src: PathLike | np.ndarray | Image.Image, *, bgr: bool = False,
               value_range: tuple[float, float] | None = None) -> np.ndarray:
    """Load an image as float32 HxWx3 RGB in 0..255.

    `src` is a file path, a PIL image or an array (HxW grey, HxWx3, HxWx4; uint8, uint16 or
    float). `value_range` (low, high) says what the values span; without it uint8 is 0..255,
    uint16 (and PIL modes ``I`` / ``I;16``) 0..65535, and a float array 0..1 when its maximum is
    <= 1, else 0..255 (see `guess_range`). Grey is replicated to three channels and alpha is
    dropped. ``bgr=True`` declares an array input to be in OpenCV's BGR order; files and PIL
    images are always decoded correctly. For a stereo pair use
    `litematch_sdk.io.stereo_input.load_pair`, which decides range and channels once for both views.
    """
    arr = read_array(src, bgr=bgr)
    return to_rgb255(arr, guess_range(arr) if value_range is None else check_range(value_range))


def save_image(path: PathLike, rgb: np.ndarray, *, text: dict[str, str] | None = None) -> Path:
    """Atomically save a uint8 HxWx3 RGB (or HxW grey) image; the format follows the extension.

    `text` (keyword -> value) goes into PNG text chunks (``Image.open(path).text``); other
    formats have no such chunk and do not carry it.
    """
    fmt = SAVE_FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise ImageError(f"cannot save {path}: unknown image extension; use one of {', '.join(SAVE_FORMATS)}")
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or not (rgb.ndim == 2 or (rgb.ndim == 3 and rgb.shape[2] == 3)):
        raise ImageError(f"save_image needs a uint8 HxWx3 RGB or HxW grey array, got {rgb.dtype.name} "
                         f"of shape {rgb.shape}; convert with np.clip(x, 0, 255).astype(np.uint8)")
    options: dict[str, Any] = {"quality": 95} if fmt == "JPEG" else {}
    if text and fmt == "PNG":
        options["pnginfo"] = PngInfo()
        for key, value in text.items():
            options["pnginfo"].add_text(key, value)
    return atomic_write(path, lambda tmp: Image.fromarray(rgb).save(tmp, format=fmt, **options))
