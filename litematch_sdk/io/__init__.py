"""Image and disparity file I/O; every write is atomic.

Images come back as float32 HxWx3 RGB in 0..255, the model's input convention
(`litematch_sdk.core.config.INPUT_RANGE`). Disparity maps are float32 HxW in positive
pixels, with a separate boolean validity mask.
"""
from __future__ import annotations

import contextlib
import os
import re
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image
from PIL.PngImagePlugin import PngInfo

PathLike = str | os.PathLike

IMAGE_DTYPES = ("uint8", "uint16", "float32", "float64")
ValueRange = tuple[float, float]
#: The value range of each integer image dtype; float images are 0..1 or 0..255 (`guess_range`).
DTYPE_RANGES: dict[str, ValueRange] = {"uint8": (0.0, 255.0), "uint16": (0.0, 65535.0)}
#: Values may overshoot a declared range by this fraction of its span (resampling ringing) and are clipped.
RANGE_TOLERANCE = 0.01
DISPARITY_EXTENSIONS = (".pfm", ".png", ".npy")
SAVE_FORMATS = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".bmp": "BMP", ".tif": "TIFF", ".tiff": "TIFF"}
#: KITTI stores disparity as uint16 PNG of round(d * 256); 0 marks an invalid pixel.
KITTI_SCALE = 256.0


class ImageError(ValueError):
    """An image or disparity file or array that cannot be read, decoded or written."""


# --------------------------------------------------------------------------- atomic writes

def temp_path(dest: Path) -> Path:
    """A fresh hidden temporary name next to `dest`, with the same suffix (so writers pick the format)."""
    return dest.with_name(f".{dest.stem}.{secrets.token_hex(4)}.tmp{dest.suffix}")


@contextlib.contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path next to `path` (same suffix); on success it replaces `path`.

    The parent directory is created if needed. If the block raises, the temporary
    file is removed and `path` is left untouched.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(dest)
    try:
        yield tmp
        os.replace(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(path: PathLike, writer: Callable[[Path], None]) -> Path:
    """Call ``writer(tmp)`` to write a temporary file, then rename it over `path`."""
    with atomic_path(path) as tmp:
        writer(tmp)
    return Path(path)


def _write_bytes(path: PathLike, data: bytes) -> None:
    atomic_write(path, lambda tmp: tmp.write_bytes(data))


# --------------------------------------------------------------------------- images

def _existing_file(path: PathLike) -> Path:
    p = Path(path)
    if not p.is_file():
        raise ImageError(f"file not found: {p}; check the path")
    return p


def _cv2_read(path: PathLike) -> np.ndarray:
    """Decode a file with OpenCV at its native depth and channel count (BGR order)."""
    p = _existing_file(path)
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
        arr, bgr = _cv2_read(src), True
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


# --------------------------------------------------------------------------- disparity

_PFM_HEADER = re.compile(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s")


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file as float32 HxW ('Pf') or HxWx3 ('PF'), top row first."""
    p = _existing_file(path)
    data = p.read_bytes()
    m = _PFM_HEADER.match(data)
    if m is None:
        raise ImageError(f"{p} is not a PFM file: expected a 'PF' or 'Pf' header, width, height and scale")
    channels = 3 if m[1] == b"PF" else 1
    w, h, scale = int(m[2]), int(m[3]), float(m[4])
    dtype = np.dtype("<f4" if scale < 0 else ">f4")
    count = w * h * channels
    if len(data) - m.end() < count * dtype.itemsize:
        raise ImageError(f"{p} is truncated: the header promises {w}x{h}x{channels} floats")
    arr = np.frombuffer(data, dtype=dtype, count=count, offset=m.end()).reshape(h, w, channels)
    arr = np.flipud(arr).astype(np.float32)        # PFM stores rows bottom-to-top
    return arr[:, :, 0] if channels == 1 else arr


def write_pfm(path: PathLike, data: np.ndarray) -> Path:
    """Atomically write float HxW or HxWx3 data as little-endian PFM."""
    arr = np.asarray(data, dtype=np.float32)
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
        raise ImageError(f"PFM holds HxW or HxWx3 data, got shape {arr.shape}")
    header = f"{'PF' if arr.ndim == 3 else 'Pf'}\n{arr.shape[1]} {arr.shape[0]}\n-1.0\n".encode()
    _write_bytes(path, header + np.flipud(arr).astype("<f4").tobytes())
    return Path(path)


def _as_disparity(disp: np.ndarray, valid: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Validate an HxW disparity and return it with its validity (finite, > 0 and `valid`)."""
    d = np.asarray(disp, dtype=np.float32)
    if d.ndim != 2:
        raise ImageError(f"expected an HxW disparity map, got shape {d.shape}; squeeze batch/channel axes first")
    ok = np.isfinite(d) & (d > 0)
    if valid is not None:
        if np.shape(valid) != d.shape:
            raise ImageError(f"valid mask shape {np.shape(valid)} does not match disparity shape {d.shape}")
        ok &= np.asarray(valid, dtype=bool)
    return d, ok


def read_kitti_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI 16-bit disparity PNG: (value / 256 as float32, value > 0)."""
    raw = _cv2_read(path)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise ImageError(f"{path} is not a KITTI disparity map: expected a 16-bit single-channel PNG, "
                         f"got {raw.dtype.name} with shape {raw.shape}")
    return raw.astype(np.float32) / np.float32(KITTI_SCALE), raw > 0


def write_kitti_disparity(path: PathLike, disp: np.ndarray, valid: np.ndarray | None = None) -> Path:
    """Atomically write a KITTI 16-bit PNG: round(d * 256) clipped to uint16; invalid, NaN or <= 0 -> 0."""
    d, ok = _as_disparity(disp, valid)
    raw = np.zeros(d.shape, dtype=np.uint16)
    raw[ok] = np.clip(np.rint(d[ok] * KITTI_SCALE), 0, 65535)
    return _cv2_write(path, raw)


def _cv2_write(path: PathLike, img: np.ndarray) -> Path:
    def write(tmp: Path) -> None:
        if not cv2.imwrite(str(tmp), img):
            raise ImageError(f"OpenCV could not write {path}")
    return atomic_write(path, write)


def _disparity_ext(path: PathLike) -> str:
    ext = Path(path).suffix.lower()
    if ext not in DISPARITY_EXTENSIONS:
        raise ImageError(f"unknown disparity file extension {ext!r} in {path}; "
                         f"use one of {', '.join(DISPARITY_EXTENSIONS)} (.png is KITTI 16-bit)")
    return ext


def read_npy(path: PathLike) -> np.ndarray:
    """The array of a .npy file (no pickles); any damage to it is an ImageError."""
    p = _existing_file(path)
    try:
        return np.load(p, allow_pickle=False)
    # numpy's header parser raises what its tokenizer and literal_eval raise (EOFError, SyntaxError,
    # tokenize.TokenError, ValueError, ...) on a damaged file: every one is a file that cannot be read
    except Exception as e:          # noqa: BLE001
        raise ImageError(f"cannot read {p} as a numpy array ({type(e).__name__}: {str(e)[:120]})") from None


def read_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a .pfm, .png (KITTI 16-bit) or .npy disparity map as (disp, valid).

    A pixel is valid where the stored value is finite and > 0 (PFM/NPY mark invalid
    pixels with inf, KITTI with 0); invalid pixels of `disp` are set to 0.
    """
    ext = _disparity_ext(path)
    if ext == ".png":
        return read_kitti_disparity(path)
    raw = read_pfm(path) if ext == ".pfm" else read_npy(path)
    if raw.ndim != 2:
        raise ImageError(f"{path} holds an array of shape {raw.shape}; a disparity map must be HxW")
    d, ok = _as_disparity(raw, None)
    return np.where(ok, d, np.float32(0)), ok


def write_disparity(path: PathLike, disp: np.ndarray, valid: np.ndarray | None = None) -> Path:
    """Atomically write a disparity map by extension (.pfm, .png = KITTI 16-bit, .npy).

    Pixels that are invalid (NaN, inf, <= 0 or False in `valid`) are stored as inf in
    .pfm/.npy and as 0 in .png, so `read_disparity` recovers the same mask.
    """
    ext = _disparity_ext(path)
    if ext == ".png":
        return write_kitti_disparity(path, disp, valid)
    d, ok = _as_disparity(disp, valid)
    d = np.where(ok, d, np.float32(np.inf))
    if ext == ".pfm":
        return write_pfm(path, d)
    return atomic_write(path, lambda tmp: np.save(tmp, d))
