"""Reading and writing disparity maps: float32 HxW in positive pixels with a boolean validity mask, as
PFM, NumPy (.npy, NaN invalid) or KITTI's 16-bit PNG (round(d * 256), 0 invalid). Writes are atomic."""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from .atomic import atomic_write, write_bytes
from .images import ImageError, PathLike, cv2_read, existing_file

DISPARITY_EXTENSIONS = (".pfm", ".png", ".npy")
#: KITTI stores disparity as uint16 PNG of round(d * 256); 0 marks an invalid pixel.
KITTI_SCALE = 256.0


_PFM_HEADER = re.compile(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s")


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file as float32 HxW ('Pf') or HxWx3 ('PF'), top row first."""
    p = existing_file(path)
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
    write_bytes(path, header + np.flipud(arr).astype("<f4").tobytes())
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
    raw = cv2_read(path)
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
    p = existing_file(path)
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
