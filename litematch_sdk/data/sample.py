"""The one record every data source yields."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class StereoSample:
    """A rectified pair with left-view ground truth.

    left, right: uint8 (H, W, 3) RGB; disp: float32 (H, W) positive pixels (x_r = x_l - d);
    valid: bool (H, W); noc: bool (H, W) non-occluded mask, or None where unknown; name: an id.
    """

    left: np.ndarray
    right: np.ndarray
    disp: np.ndarray
    valid: np.ndarray
    noc: np.ndarray | None
    name: str
