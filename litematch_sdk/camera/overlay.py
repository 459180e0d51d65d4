"""A picture to judge a rectification by eye: both views side by side, crossed by horizontal lines."""
from __future__ import annotations

import numpy as np

#: Line colours (RGB), cycled so neighbouring lines are told apart.
LINE_COLORS = np.array([[255, 0, 0], [0, 255, 0], [0, 128, 255], [255, 255, 0]], np.uint8)


def epipolar_overlay(left: np.ndarray, right: np.ndarray, step: int = 32) -> np.ndarray:
    """uint8 RGB [left | right] with a line every `step` rows: on a rectified pair a scene point
    lies on the same row in both halves."""
    if left.shape != right.shape or left.ndim != 3 or left.shape[2] != 3:
        raise ValueError(f"need two HxWx3 images of one shape, got {left.shape} and {right.shape}")
    if step < 2:
        raise ValueError(f"the line spacing must be at least 2 rows, got {step}")
    out = np.concatenate([left, right], axis=1).astype(np.uint8, copy=True)
    for i, row in enumerate(range(step // 2, out.shape[0], step)):
        out[row] = LINE_COLORS[i % len(LINE_COLORS)]
    return out
