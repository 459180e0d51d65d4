"""Full-resolution local search: the network's disparity snapped to a census-cost minimum near it.

An inference option after the graph (numpy and OpenCV, no training): the network matches at 1/4
resolution and is precise only to that grid, while plain full-resolution matching sees 1-3 px
misplacements. Around the network's disparity D, a 7x7 census transform of both views is compared
(Hamming distance) at the integer disparities round(D) + k, k = -R..R, and box-aggregated over 7x7
per offset k (each pixel of the window at its own round(D) + k: one pass per k instead of a volume
over every disparity, and at a depth edge each side is scored at its own disparity);
where the cost curve has a distinct interior minimum (best <= `distinct` x the third best), that
minimum refined by a parabola replaces D. Elsewhere (flat regions, occlusions, image borders) D
stays: the gate abstains where census has nothing to lock on.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Census window side, box-aggregation side, search radius (px) and distinctness ratio.
CENSUS_WINDOW = 7
AGGREGATION = 7
RADIUS = 4
DISTINCT = 0.8


@dataclass(frozen=True)
class SearchReport:
    """What the search did: the share of pixels it moved and its settings (the result's metadata)."""

    replaced: float
    radius: int
    distinct: float

    def as_dict(self) -> dict[str, float]:
        return {"replaced": round(self.replaced, 4), "radius": self.radius, "distinct": self.distinct,
                "census_window": CENSUS_WINDOW, "aggregation": AGGREGATION}


def _grey(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image, dtype=np.float32)
    return image if image.ndim == 2 else image[..., :3] @ np.array([0.299, 0.587, 0.114], np.float32)


def census(grey: np.ndarray, window: int = CENSUS_WINDOW) -> np.ndarray:
    """(H, W) uint64 census codes: one bit per neighbour in the window, set where it is brighter."""
    r = window // 2
    padded = cv2.copyMakeBorder(grey, r, r, r, r, cv2.BORDER_REPLICATE)
    h, w = grey.shape
    code = np.zeros((h, w), np.uint64)
    bit = np.uint64(1)
    for dy in range(window):
        for dx in range(window):
            if dy == r and dx == r:
                continue
            code |= (padded[dy:dy + h, dx:dx + w] > grey).astype(np.uint64) * bit
            bit <<= np.uint64(1)
    return code


def cost_curve(code_l: np.ndarray, code_r: np.ndarray, base: np.ndarray, radius: int) -> np.ndarray:
    """(2R+1, H, W) float32 aggregated Hamming costs at disparities base + k; out of the image: the max."""
    h, w = code_l.shape
    bits = float(CENSUS_WINDOW * CENSUS_WINDOW - 1)
    cols = np.arange(w)[None, :]
    costs = np.empty((2 * radius + 1, h, w), np.float32)
    for i, k in enumerate(range(-radius, radius + 1)):
        src = cols - (base + k)
        inside = (src >= 0) & (src < w)
        ham = np.bitwise_count(code_l ^ np.take_along_axis(code_r, np.clip(src, 0, w - 1), axis=1))
        raw = np.where(inside, ham.astype(np.float32), bits)
        costs[i] = cv2.boxFilter(raw, -1, (AGGREGATION, AGGREGATION), borderType=cv2.BORDER_REPLICATE)
    return costs


def local_search(left: np.ndarray, right: np.ndarray, disp: np.ndarray, radius: int = RADIUS,
                 distinct: float = DISTINCT) -> tuple[np.ndarray, SearchReport]:
    """`disp` (H, W) px refined at full resolution against the pair `left`/`right` ((H, W[, 3]), any range).

    Returns the refined float32 disparity and a `SearchReport`. Non-finite input pixels stay as they are."""
    if radius < 1:
        raise ValueError(f"local search radius must be at least 1 px, got {radius}")
    if not 0 < distinct <= 1:
        raise ValueError(f"distinctness ratio must be in (0, 1], got {distinct}")
    disp = np.asarray(disp, np.float32)
    gl, gr = _grey(left), _grey(right)
    if gl.shape != disp.shape or gr.shape != disp.shape:
        raise ValueError(f"views {gl.shape} / {gr.shape} and disparity {disp.shape} must have the same size")
    finite = np.isfinite(disp)
    base = np.rint(np.where(finite, disp, 0)).astype(np.int64)
    costs = cost_curve(census(gl), census(gr), base, radius)
    best = costs.argmin(0)
    c = np.take_along_axis(costs, best[None], 0)[0]
    third = np.partition(costs, 2, axis=0)[2]
    interior = (best > 0) & (best < 2 * radius)
    lo = np.take_along_axis(costs, np.clip(best - 1, 0, 2 * radius)[None], 0)[0]
    hi = np.take_along_axis(costs, np.clip(best + 1, 0, 2 * radius)[None], 0)[0]
    curvature = lo - 2 * c + hi
    offset = np.clip(0.5 * (lo - hi) / np.where(curvature > 0, curvature, 1), -0.5, 0.5)
    moved = base + (best - radius) + offset
    inside = (moved >= 0) & (moved <= np.arange(disp.shape[1])[None, :])    # the match stays in the right view
    take = finite & interior & (c <= distinct * third) & (curvature > 0) & inside
    refined = np.where(take, moved, disp).astype(np.float32)
    return refined, SearchReport(float(take.mean()), radius, distinct)
