"""A classical baseline: OpenCV semi-global block matching with KITTI-devkit hole filling.

`sgbm_disparity` runs a tuned `cv2.StereoSGBM` (MODE_SGBM_3WAY by default: multi-threaded and
about 3x faster than MODE_HH, which is ~0.2 px EPE better on the synthetic held-out set). Both
views are padded on the left by `numDisparities` black columns so that the left image border
gets the full search range (OpenCV leaves the first `numDisparities` columns empty otherwise),
and every pixel SGBM rejects (uniqueness, left-right check, speckle filter) is filled by
`fill_holes_kitti`, so the result is dense like a network's.
"""
from __future__ import annotations

import cv2
import numpy as np

SGBM_MODES = {"3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "hh": cv2.STEREO_SGBM_MODE_HH}
BLOCK_SIZE = 5
#: OpenCV returns disparity in 1/16 pixel steps.
SGBM_SCALE = 16.0


def sgbm_matcher(max_disp: int = 192, mode: str = "3way", block_size: int = BLOCK_SIZE) -> cv2.StereoSGBM:
    """A StereoSGBM searching 0..max_disp (rounded up to a multiple of 16) with the usual tuning."""
    if mode not in SGBM_MODES:
        raise ValueError(f"unknown SGBM mode {mode!r}; choose one of {', '.join(SGBM_MODES)}")
    if max_disp < 1:
        raise ValueError(f"max_disp must be >= 1, got {max_disp}")
    channels = 3
    return cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=-(-max_disp // 16) * 16, blockSize=block_size,
        P1=8 * channels * block_size ** 2, P2=32 * channels * block_size ** 2,
        disp12MaxDiff=1, preFilterCap=63, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
        mode=SGBM_MODES[mode])


def _check_pair(left: np.ndarray, right: np.ndarray) -> None:
    for name, img in (("left", left), ("right", right)):
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"{name} must be a uint8 HxWx3 RGB image, got {img.dtype.name} of shape {img.shape}; "
                             "convert with np.clip(x, 0, 255).astype(np.uint8)")
    if left.shape != right.shape:
        raise ValueError(f"left {left.shape} and right {right.shape} must have the same shape")


def sgbm_disparity(left_rgb_uint8: np.ndarray, right_rgb_uint8: np.ndarray, max_disp: int = 192,
                   mode: str = "3way") -> np.ndarray:
    """Dense float32 HxW disparity (positive pixels) of a rectified uint8 RGB pair by StereoSGBM."""
    _check_pair(left_rgb_uint8, right_rgb_uint8)
    matcher = sgbm_matcher(max_disp, mode)
    pad = matcher.getNumDisparities()
    left, right = (cv2.copyMakeBorder(np.ascontiguousarray(img[:, :, ::-1]), 0, 0, pad, 0, cv2.BORDER_CONSTANT)
                   for img in (left_rgb_uint8, right_rgb_uint8))
    raw = matcher.compute(left, right)[:, pad:]
    disp = raw.astype(np.float32) / np.float32(SGBM_SCALE)
    return fill_holes_kitti(disp, raw >= 0)


def _fill_rows(disp: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: each invalid run between two valid pixels gets the smaller of the two; runs touching
    a border get the nearest valid value. Returns (filled, filled-mask); rows without any valid
    pixel stay unfilled."""
    h, w = disp.shape
    cols = np.arange(w)
    prev = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    nxt = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    before, after = disp[rows, np.clip(prev, 0, w - 1)], disp[rows, np.clip(nxt, 0, w - 1)]
    has_before, has_after = prev >= 0, nxt < w
    fill = np.where(has_before & has_after, np.minimum(before, after), np.where(has_before, before, after))
    return np.where(valid, disp, fill), valid | has_before | has_after


def fill_holes_kitti(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """KITTI-devkit background interpolation: a dense float32 copy of `disp` in which invalid pixels
    are filled along each row (see `_fill_rows`); rows with no valid pixel are then filled the same
    way along the columns (the devkit's top/bottom extrapolation). All-invalid input gives zeros."""
    disp, valid = np.asarray(disp, dtype=np.float32), np.asarray(valid, dtype=bool)
    if disp.ndim != 2 or valid.shape != disp.shape:
        raise ValueError(f"disp {disp.shape} and valid {valid.shape} must be the same HxW shape")
    out, ok = _fill_rows(disp, valid)
    if not ok.all():
        out, ok = (a.T for a in _fill_rows(out.T, ok.T))
    return np.where(ok, out, np.float32(0)).astype(np.float32)
