"""Which disparities to trust: left-right consistency, a confidence threshold and a speckle filter.

Each filter turns pixels invalid; `StereoResult.valid` is what they leave, and depth maps and
point clouds keep only valid pixels. Occlusions are where a left pixel has no match in the right
view: the disparity the network guesses there is not measured, and the left-right check (the
network run on the mirrored pair gives the right view's disparity) exposes it.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

#: Sub-pixel scale of the fixed-point disparity `cv2.filterSpeckles` works on (as StereoSGBM's).
_SPECKLE_SCALE = 16
_PAINTED = -1


def _check_lr(threshold: float) -> None:
    if not threshold > 0:
        raise ValueError(f"the left-right check threshold must be > 0 pixels, got {threshold}")


def _check_speckle(max_size: Any, max_diff: float) -> None:
    if not (isinstance(max_size, (int, np.integer)) and max_size >= 1):
        raise ValueError(f"the speckle size must be a whole number of pixels >= 1, got {max_size!r}")
    if not max_diff > 0:
        raise ValueError(f"the speckle disparity step must be > 0 pixels, got {max_diff}")


def lr_consistent(disp_left: np.ndarray, disp_right: np.ndarray, threshold: float = 1.0) -> np.ndarray:
    """HxW bool: where |d_L(x) - d_R(x - d_L(x))| <= `threshold` px (nearest right pixel).

    `disp_right` is the right view's disparity (positive, x_left = x_right + d). Pixels whose
    match falls outside the right image, or whose disparity is not finite, are inconsistent.
    """
    dl, dr = np.asarray(disp_left, np.float32), np.asarray(disp_right, np.float32)
    if dl.shape != dr.shape or dl.ndim != 2:
        raise ValueError(f"left and right disparities must be HxW maps of one shape, got {dl.shape} and {dr.shape}")
    _check_lr(threshold)
    h, w = dl.shape
    finite = np.isfinite(dl)
    xr = np.rint(np.arange(w, dtype=np.float32)[None, :] - np.where(finite, dl, 0)).astype(np.int64)
    inside = finite & (xr >= 0) & (xr < w)
    match = np.take_along_axis(dr, np.clip(xr, 0, w - 1), axis=1)
    with np.errstate(invalid="ignore"):
        return inside & (np.abs(dl - match) <= threshold)


def speckle_free(disp: np.ndarray, valid: np.ndarray, max_size: int, max_diff: float = 1.0) -> np.ndarray:
    """HxW bool: `valid` minus the blobs of at most `max_size` pixels (`cv2.filterSpeckles`).

    A blob is a 4-connected region whose neighbouring disparities differ by <= `max_diff` px;
    small ones are the flying pixels and islands a point cloud should not keep.
    """
    _check_speckle(max_size, max_diff)
    d = np.asarray(disp, np.float64)
    keep = np.asarray(valid, bool) & np.isfinite(d)
    fixed = np.where(keep, np.rint(np.clip(np.where(keep, d, 0), 0, 2047) * _SPECKLE_SCALE), _PAINTED)
    out, _ = cv2.filterSpeckles(fixed.astype(np.int16), _PAINTED, int(max_size), max_diff * _SPECKLE_SCALE)
    return keep & (out != _PAINTED)


@dataclass(frozen=True)
class ValidityOptions:
    """The filters of one prediction; None turns a filter off.

    `lr_check`: the left-right threshold in pixels (runs the network a second time, on the
    mirrored pair). `min_confidence`: keep pixels whose confidence is >= this (0..1).
    `speckle_size`: drop blobs of at most this many pixels (`speckle_diff` px apart or less).
    """

    lr_check: float | None = None
    min_confidence: float | None = None
    speckle_size: int | None = None
    speckle_diff: float = 1.0

    def __post_init__(self) -> None:
        if self.lr_check is not None:
            _check_lr(self.lr_check)
        if self.min_confidence is not None and not 0 <= self.min_confidence <= 1:
            raise ValueError("min_confidence must be in [0, 1] (the confidence map's range), "
                             f"got {self.min_confidence}")
        if self.speckle_size is not None:
            _check_speckle(self.speckle_size, self.speckle_diff)

    @property
    def active(self) -> bool:
        return any(v is not None for v in (self.lr_check, self.min_confidence, self.speckle_size))

    def apply(self, disp: np.ndarray, confidence: np.ndarray,
              disp_right: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """(valid mask, report): finite d > 0, then confidence, left-right, speckle, in that order.

        The report holds the options and ``kept``: the share of pixels still valid after each step.
        """
        valid = np.isfinite(disp) & (disp > 0)
        kept = {"disparity>0": float(valid.mean())}
        if self.min_confidence is not None:
            valid &= confidence >= self.min_confidence
            kept["min_confidence"] = float(valid.mean())
        if self.lr_check is not None:
            if disp_right is None:
                raise ValueError("lr_check needs the right view's disparity (the network on the mirrored pair)")
            valid &= lr_consistent(disp, disp_right, self.lr_check)
            kept["lr_check"] = float(valid.mean())
        if self.speckle_size is not None:
            valid = speckle_free(disp, valid, self.speckle_size, self.speckle_diff)
            kept["speckle"] = float(valid.mean())
        return valid, {**asdict(self), "kept": kept}
