"""One stereo pair to the network's input convention: one value range and one channel layout.

Each view of a pair is read at its native depth (`litematch_sdk.io.read_array`). The value range
is then decided once for the pair: the caller's `value_range`, else each view's dtype range, and
for float views a guess (`io.guess_range`) that must come out the same for both, since a float
pair in two different ranges is almost always a mistake. When either view is grey (one channel,
or three equal channels) both become grey (ITU-R BT.601 luma) replicated to three channels: a
grey view matched against a colour one gives garbage (measured: EPE 38.6 px vs 4.7 px
grey/grey).
"""
from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image

from .images import ImageError, ValueRange, check_range, guess_range, read_array, to_rgb255

ImagePair = tuple[np.ndarray, np.ndarray]
Size = tuple[int, int]          # (height, width)


def is_grey(arr: np.ndarray) -> bool:
    """True for an HxWx1 array, or an HxWx3 one whose three channels are equal."""
    return arr.shape[2] == 1 or bool((arr[:, :, 0] == arr[:, :, 1]).all() and (arr[:, :, 0] == arr[:, :, 2]).all())


def pair_ranges(left: np.ndarray, right: np.ndarray, value_range: Any = None) -> tuple[ValueRange, ValueRange]:
    """The value range of each view: `value_range` for both, else guessed, consistently for a float pair."""
    if value_range is not None:
        rng = check_range(value_range)
        return rng, rng
    ranges = guess_range(left), guess_range(right)
    if left.dtype.kind == "f" and right.dtype.kind == "f" and ranges[0] != ranges[1]:
        (l_lo, l_hi), (r_lo, r_hi) = ranges
        raise ImageError(f"the left view looks like {l_lo:g}..{l_hi:g} (max {float(left.max()):.4g}) but the right "
                         f"view like {r_lo:g}..{r_hi:g} (max {float(right.max()):.4g}); a pair has one value range: "
                         "say which with value_range=(0, 1) or value_range=(0, 255)")
    return ranges


def _grey3(img: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(np.repeat(grey[:, :, None], 3, axis=2))


def load_pair(left: Any, right: Any, *, bgr: bool = False, value_range: Any = None) -> ImagePair:
    """Both views as float32 HxWx3 RGB 0..255, in one value range and one channel layout.

    `left` / `right` are paths, arrays or PIL images (see `io.load_image`); `value_range`
    (low, high) declares the range of both, else it is decided as the module describes.
    """
    l_arr, r_arr = read_array(left, bgr=bgr), read_array(right, bgr=bgr)
    l_rng, r_rng = pair_ranges(l_arr, r_arr, value_range)
    l_grey, r_grey = is_grey(l_arr), is_grey(r_arr)
    l_img, r_img = to_rgb255(l_arr, l_rng), to_rgb255(r_arr, r_rng)
    if l_grey and not r_grey:
        r_img = _grey3(r_img)
    elif r_grey and not l_grey:
        l_img = _grey3(l_img)
    return l_img, r_img


def _png_size(path: Path) -> Size | None:
    """(height, width) from a PNG's IHDR chunk, read without decoding."""
    with open(path, "rb") as f:
        head = f.read(24)
    if len(head) == 24 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        width, height = struct.unpack(">II", head[16:24])
        return height, width
    return None


def peek_size(src: Any) -> Size | None:
    """(height, width) of an image without decoding its pixels; None when it cannot be told."""
    if isinstance(src, np.ndarray):
        return tuple(src.shape[:2]) if src.ndim >= 2 else None  # type: ignore[return-value]
    if isinstance(src, Image.Image):
        return src.height, src.width
    if not isinstance(src, (str, os.PathLike)) or not Path(src).is_file():
        return None
    try:
        size = _png_size(Path(src))
        if size is None:
            with Image.open(src) as img:            # lazy: reads the header only
                size = img.height, img.width
    except Exception:                               # unknown to PIL, a decompression bomb, ...: decode tells
        return None
    return size
