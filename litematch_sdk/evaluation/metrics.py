"""Stereo accuracy metrics: EPE, D1 and Bad-X over a validity mask, per image and aggregated.

Definitions (``err = |pred - gt|`` in pixels, over the pixels of a mask):

- ``epe``: mean ``err`` (px);
- ``d1``: % of pixels with ``err > 3`` px AND ``err > 5 %`` of the true disparity (KITTI D1);
- ``bad0.5`` .. ``bad4``: % of pixels with ``err > X`` px (strictly greater, as Middlebury/ETH3D).

Each image is reduced to `ErrorCounts` (pixel count and error sums), so both aggregates are exact:
``"image"`` (the default, the paper's convention) is the mean over images of the per-image values,
``"pixel"`` pools every pixel of every image (sum of counts / sum of pixels). Regions are ``"all"``
(every valid pixel) and ``"noc"`` (the non-occluded subset, where the dataset gives a mask).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

BAD_THRESHOLDS = (0.5, 1.0, 2.0, 3.0, 4.0)
BAD_KEYS = tuple(f"bad{t:g}" for t in BAD_THRESHOLDS)
METRIC_KEYS = ("epe", "d1", *BAD_KEYS)
#: KITTI's D1 outlier rule: error above both the absolute and the relative threshold.
D1_ABS_PX = 3.0
D1_REL = 0.05
AGGREGATES = ("image", "pixel")
DEFAULT_AGGREGATE = "image"
REGIONS = ("all", "noc")


@dataclass(frozen=True)
class ErrorCounts:
    """Sums over one mask: pixels, total absolute error, D1 outliers, Bad-X outliers per threshold."""

    pixels: int
    abs_err: float
    d1: int
    bad: tuple[int, ...]

    def metrics(self) -> dict[str, float]:
        """EPE (px), D1 and Bad-X (%); NaN for all of them when the mask is empty."""
        if self.pixels == 0:
            return {k: math.nan for k in METRIC_KEYS}
        pct = 100.0 / self.pixels
        return {"epe": self.abs_err / self.pixels, "d1": self.d1 * pct,
                **{k: n * pct for k, n in zip(BAD_KEYS, self.bad)}}

    def __add__(self, other: ErrorCounts) -> ErrorCounts:
        return ErrorCounts(self.pixels + other.pixels, self.abs_err + other.abs_err, self.d1 + other.d1,
                           tuple(a + b for a, b in zip(self.bad, other.bad)))


ZERO_COUNTS = ErrorCounts(0, 0.0, 0, (0,) * len(BAD_THRESHOLDS))


def _check(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> None:
    if pred.ndim != 2 or pred.shape != gt.shape or mask.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape}, ground truth {gt.shape} and mask {mask.shape} must be the "
                         "same HxW shape; squeeze batch/channel axes and predict at the ground truth's size")
    bad = int((~np.isfinite(pred[mask])).sum())
    if bad:
        raise ValueError(f"the prediction has {bad} NaN/inf values at valid pixels; every valid pixel needs a "
                         "finite disparity (fill holes first, e.g. "
                         "litematch_sdk.evaluation.baselines.fill_holes_kitti)")


def error_counts(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> ErrorCounts:
    """The `ErrorCounts` of HxW disparity `pred` against `gt` over the boolean HxW `mask`."""
    pred, gt, mask = np.asarray(pred), np.asarray(gt), np.asarray(mask, dtype=bool)
    _check(pred, gt, mask)
    d = gt[mask].astype(np.float64)
    err = np.abs(pred[mask].astype(np.float64) - d)
    d1 = (err > D1_ABS_PX) & (err > D1_REL * d)
    return ErrorCounts(int(mask.sum()), float(err.sum()), int(d1.sum()),
                       tuple(int((err > t).sum()) for t in BAD_THRESHOLDS))


def region_counts(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray,
                  noc: np.ndarray | None = None) -> dict[str, ErrorCounts]:
    """Counts over ``"all"`` valid pixels and, when `noc` is given, ``"noc"`` = valid & noc."""
    valid = np.asarray(valid, dtype=bool)
    out = {"all": error_counts(pred, gt, valid)}
    if noc is not None:
        out["noc"] = error_counts(pred, gt, valid & np.asarray(noc, dtype=bool))
    return out


def aggregate(counts: Sequence[ErrorCounts], how: str = DEFAULT_AGGREGATE) -> dict[str, float]:
    """Combine per-image counts: ``"image"`` = mean of per-image metrics (images without valid
    pixels skipped), ``"pixel"`` = metrics of the pooled pixels. NaN when nothing is valid."""
    if how == "pixel":
        return sum(counts, ZERO_COUNTS).metrics()
    if how != "image":
        raise ValueError(f"unknown aggregate {how!r}; choose one of {', '.join(AGGREGATES)}")
    per_image = [c.metrics() for c in counts if c.pixels]
    if not per_image:
        return ZERO_COUNTS.metrics()
    return {k: float(np.mean([m[k] for m in per_image])) for k in METRIC_KEYS}
