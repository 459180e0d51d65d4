"""Uploaded images: size from the header before anything is decoded, then decoding.

The header check is what makes a 16000x16000 PNG of a few kilobytes (a decompression bomb)
cost nothing: it is refused from its first bytes. Decoding uses OpenCV at the file's native
depth and channels (16-bit PNGs keep their range, grey stays grey) and hands the arrays to
`StereoMatcher.predict` with ``bgr=True``, so the SDK's own input rules apply to the pair.
"""
from __future__ import annotations

import io
import warnings

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

from .errors import ApiError


def image_size(name: str, data: bytes, max_pixels: int) -> tuple[int, int]:
    """(height, width) of the image in `data`, read from its header; refuses non-images and
    images over `max_pixels` (422)."""
    if not data:
        raise ApiError(422, "invalid_image", f"{name}: the uploaded file is empty")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data)) as img:
                width, height = img.size
    except Image.DecompressionBombError:
        raise ApiError(422, "too_many_pixels", f"{name}: the image is far over the limit of {max_pixels} pixels "
                       "(--max-image-pixels); shrink it before uploading") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        raise ApiError(422, "invalid_image", f"{name}: not an image this server reads; send PNG, JPEG, BMP, "
                       "TIFF, WebP or PPM") from None
    if width * height > max_pixels:
        raise ApiError(422, "too_many_pixels", f"{name}: {width}x{height} is {width * height} pixels, over the "
                       f"limit of {max_pixels} (--max-image-pixels); shrink it before uploading")
    return height, width


def decode_image(name: str, data: bytes) -> np.ndarray:
    """The image as OpenCV decodes it: HxW grey or HxWx3/4 BGR(A), uint8 or uint16 (422 if it cannot)."""
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ApiError(422, "invalid_image", f"{name}: the file is corrupt or truncated; OpenCV cannot decode it")
    return img
