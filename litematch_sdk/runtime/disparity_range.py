"""Is the scene inside the network's disparity range? The share of valid pixels in the top bins.

LiteMatch's cost volume holds `max_disp` px of disparity at network resolution (192 px: 48 bins
of 4 px at 1/4 resolution, paper §3.2; `litematch_sdk.core.config.LiteMatchConfig`). A surface
farther left in the right view than that cannot be matched: its disparity piles up in the top
bins. When a noticeable share of valid pixels sits there — close objects, or an image too large
for the range — `StereoMatcher` warns once with the measured share and the fix (run the pair
smaller: ``max_disparity`` / ``--max-disparity N``, the largest disparity expected, picks the
scale that fits it (`fitting_scale`); ``scale`` / ``max_side`` divide every disparity the network
sees by their factor), and every result records the share in ``metadata["disparity_range"]``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..core.config import LiteMatchConfig

#: The top bins of the cost volume counted as "at the limit" (4 of 48: the top 16 of 192 px).
TOP_BINS = 4
#: Warn when at least this share of the valid pixels sits in the top bins.
WARN_SHARE = 0.01


class DisparityRangeWarning(UserWarning):
    """A prediction whose disparities reach the network's range limit."""


@dataclass(frozen=True)
class RangeCheck:
    """The measured share of valid pixels at the range limit, in input pixels."""

    top_bin_share: float          # of the valid pixels, those with disparity >= threshold_px
    threshold_px: float           # the lower edge of the top TOP_BINS bins, at input resolution
    limit_px: float               # the network's max_disp, at input resolution
    scale: float                  # network / input resize factor the prediction ran at

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    def warning(self) -> str | None:
        """The message to show when the share is noticeable (>= `WARN_SHARE`), else None."""
        if self.top_bin_share < WARN_SHARE:
            return None
        return (f"{self.top_bin_share:.1%} of the valid pixels have disparity >= {self.threshold_px:.0f} px, "
                f"the top {TOP_BINS} bins of the network's range (it matches up to {self.limit_px:.0f} px at "
                "this size): closer objects, or a larger image, exceed it and come out too far. Say the largest "
                "disparity you expect, in input px: --max-disparity N (predict(..., max_disparity=N)) picks the "
                f"scale that fits it; or run the pair smaller: --scale {self.scale / 2:g} or --max-side")


def disparity_limit(backend: Any) -> tuple[int, int]:
    """(max_disp, disp_bins) of the network behind `backend`: from a graph's metadata (which
    carries the exported config), a torch model's config, else `LiteMatchConfig`'s defaults."""
    meta = getattr(backend, "meta", None)
    if isinstance(meta, dict) and "max_disp" in meta and "disp_bins" in meta:
        return int(meta["max_disp"]), int(meta["disp_bins"])
    cfg = getattr(getattr(backend, "model", None), "cfg", None)
    if not isinstance(cfg, LiteMatchConfig):
        cfg = LiteMatchConfig()
    return cfg.max_disp, cfg.disp_bins


def fitting_scale(max_disparity: float, max_disp: int, disp_bins: int) -> float:
    """The resize factor (<= 1) at which a disparity of `max_disparity` input px lands below the top
    `TOP_BINS` bins of the network's range (176 of 192 px by default), where `check_range` flags it."""
    if not (np.isfinite(max_disparity) and max_disparity > 0):
        raise ValueError(f"max_disparity must be a positive number of pixels, got {max_disparity}")
    usable = max_disp - TOP_BINS * max_disp / disp_bins
    return min(1.0, usable / float(max_disparity))


def check_range(disparity: np.ndarray, valid: np.ndarray, *, max_disp: int, disp_bins: int,
                scale: float = 1.0) -> RangeCheck:
    """The share of `valid` pixels whose `disparity` (input pixels, predicted at resize factor
    `scale`) lies in the top `TOP_BINS` of `disp_bins` bins spanning `max_disp` network pixels."""
    limit = max_disp / scale
    threshold = (max_disp - TOP_BINS * max_disp / disp_bins) / scale
    d = np.asarray(disparity)[np.asarray(valid, dtype=bool)]
    share = float(np.count_nonzero(d >= threshold)) / d.size if d.size else 0.0
    return RangeCheck(top_bin_share=share, threshold_px=float(threshold), limit_px=float(limit), scale=float(scale))
