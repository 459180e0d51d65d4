"""Screening the network's outputs before anyone uses them.

A disparity that is NaN or inf (broken weights, an fp16 overflow) or that is not in [0, width)
(no match can lie outside the right image; an unbounded IR run reached 457 px on a 128-px-wide
image) is marked invalid and counted in the result's metadata. Non-finite values also warn, and a
map with no finite value at all is an error rather than an all-black picture.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..core.caller import warn


class NonFiniteOutputError(ValueError):
    """The network produced no finite disparity at all: its weights or graph are broken."""


def screen_outputs(disp: np.ndarray, conf: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """(disparity, confidence, valid, flags) of an HxW prediction at input resolution.

    `valid` is where the disparity is finite and in (0, width); `flags` counts the pixels that
    were non-finite (disparity or confidence) and those out of range. Non-finite confidences
    become 0.
    """
    finite = np.isfinite(disp)
    nonfinite = int(disp.size - np.count_nonzero(finite))
    if nonfinite == disp.size:
        raise NonFiniteOutputError(f"the network returned NaN or inf for every one of the {disp.size} disparity "
                                   "pixels; its weights or graph are broken: load a verified checkpoint "
                                   "(`litematch weights list`) or re-export the graph")
    with np.errstate(invalid="ignore"):
        out_of_range = finite & (disp >= disp.shape[1])
        valid = finite & (disp > 0) & ~out_of_range
    conf_finite = np.isfinite(conf)
    conf_nonfinite = int(conf.size - np.count_nonzero(conf_finite))
    if nonfinite or conf_nonfinite:
        warn(f"the network returned NaN or inf for {nonfinite} of {disp.size} disparity and "
             f"{conf_nonfinite} confidence pixels; they are marked invalid (its weights or graph may be "
             "damaged)", UserWarning)
    conf = np.where(conf_finite, np.clip(conf, 0.0, 1.0), np.float32(0)).astype(np.float32)
    flags = {"nonfinite_pixels": nonfinite + conf_nonfinite, "out_of_range_pixels": int(np.count_nonzero(out_of_range))}
    return disp, conf, valid, flags
