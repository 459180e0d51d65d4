"""Training augmentation of `StereoSample`s: crops, photometric jitter, right-view occluders.

Every random number is drawn from the `numpy.random.Generator` passed in, so the same
generator state (or `Augmenter` seed) gives the same result. Nothing here moves pixels
horizontally relative to the other view, so disparity values never change.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .sample import StereoSample

#: ITU-R BT.601 luma weights for RGB, used for contrast and saturation.
LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


def random_crop(sample: StereoSample, h: int, w: int, rng: np.random.Generator) -> StereoSample:
    """The same random h x w window of both views, the disparity and the masks."""
    H, W = sample.disp.shape
    if not (0 < h <= H and 0 < w <= W):
        raise ValueError(f"crop {h}x{w} does not fit sample {sample.name!r} of size {H}x{W}; "
                         "use a crop no larger than the smallest training image")
    y, x = int(rng.integers(0, H - h + 1)), int(rng.integers(0, W - w + 1))

    def cut(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else a[y:y + h, x:x + w].copy()

    return dataclasses.replace(sample, left=cut(sample.left), right=cut(sample.right), disp=cut(sample.disp),
                               valid=cut(sample.valid), noc=cut(sample.noc))


def _check_rgb8(img: np.ndarray) -> None:
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected a uint8 HxWx3 RGB image, got {img.dtype.name} of shape {img.shape}")


def color_jitter(
    img: np.ndarray,
    rng: np.random.Generator,
    *,
    brightness: float = 0.4,
    contrast: float = 0.4,
    saturation: float = 0.4,
    gamma: tuple[float, float] = (0.8, 1.2),
) -> np.ndarray:
    """Random brightness, contrast, saturation and gamma of a uint8 RGB image, in that order.

    brightness/contrast/saturation factors are drawn uniformly from [1 - x, 1 + x]
    (x in [0, 1)), the gamma exponent from `gamma`; the result is uint8 again.
    """
    _check_rgb8(img)
    for what, v in (("brightness", brightness), ("contrast", contrast), ("saturation", saturation)):
        if not 0.0 <= v < 1.0:
            raise ValueError(f"{what} jitter must be in [0, 1), got {v}")
    if not 0.0 < gamma[0] <= gamma[1]:
        raise ValueError(f"gamma range must satisfy 0 < low <= high, got {gamma}")
    b, c, s = (rng.uniform(1.0 - v, 1.0 + v) for v in (brightness, contrast, saturation))
    g = rng.uniform(*gamma)
    x = np.clip(img.astype(np.float32) / 255.0 * b, 0.0, 1.0)
    mean = float((x @ LUMA).mean())
    x = np.clip((x - mean) * c + mean, 0.0, 1.0)
    grey = (x @ LUMA)[:, :, None]
    x = np.clip(grey + (x - grey) * s, 0.0, 1.0) ** g
    return np.rint(x * 255.0).astype(np.uint8)


def symmetric_jitter(left: np.ndarray, right: np.ndarray, rng: np.random.Generator,
                     **ranges: Any) -> tuple[np.ndarray, np.ndarray]:
    """One `color_jitter` draw applied to both views (stacked, so they share the contrast mean)."""
    both = color_jitter(np.concatenate([left, right], axis=0), rng, **ranges)
    return both[:left.shape[0]], both[left.shape[0]:]


def asymmetric_jitter(left: np.ndarray, right: np.ndarray, rng: np.random.Generator,
                      **ranges: Any) -> tuple[np.ndarray, np.ndarray]:
    """Independent `color_jitter` draws for each view (simulates unmatched cameras)."""
    return color_jitter(left, rng, **ranges), color_jitter(right, rng, **ranges)


def occlusion_patch(right: np.ndarray, rng: np.random.Generator, *, max_patches: int = 2,
                    size: tuple[int, int] = (50, 100)) -> np.ndarray:
    """Paint 1..max_patches rectangles of the image's mean colour (RAFT-Stereo's eraser).

    Each side is drawn from `size` (pixels, inclusive) and clipped to the image; the
    rectangle lies fully inside it. Returns a new image.
    """
    _check_rgb8(right)
    h, w = right.shape[:2]
    out = right.copy()
    mean = np.rint(right.reshape(-1, 3).mean(axis=0)).astype(np.uint8)
    for _ in range(int(rng.integers(1, max_patches + 1))):
        ph, pw = (min(n, int(rng.integers(size[0], size[1] + 1))) for n in (h, w))
        y, x = int(rng.integers(0, h - ph + 1)), int(rng.integers(0, w - pw + 1))
        out[y:y + ph, x:x + pw] = mean
    return out


class Augmenter:
    """Crop, then jitter (asymmetric with `asymmetric_prob`, else symmetric), then maybe an occluder.

    `seed` is an int or a `numpy.random.Generator`; `ranges` are `color_jitter`'s keywords
    (set them to 0 and gamma=(1, 1) to switch jitter off). `crop=None` keeps the full size.
    """

    def __init__(self, crop: tuple[int, int] | None, seed: int | np.random.Generator | None = None, *,
                 asymmetric_prob: float = 0.2, occlusion_prob: float = 0.5, **ranges: Any) -> None:
        self.crop = crop
        self.rng = np.random.default_rng(seed)
        self.asymmetric_prob = asymmetric_prob
        self.occlusion_prob = occlusion_prob
        self.ranges = ranges

    def __call__(self, sample: StereoSample) -> StereoSample:
        if self.crop is not None:
            sample = random_crop(sample, *self.crop, self.rng)
        jitter = asymmetric_jitter if self.rng.random() < self.asymmetric_prob else symmetric_jitter
        left, right = jitter(sample.left, sample.right, self.rng, **self.ranges)
        if self.rng.random() < self.occlusion_prob:
            right = occlusion_patch(right, self.rng)
        return dataclasses.replace(sample, left=left, right=right)
