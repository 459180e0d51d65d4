"""`StereoMatcher.predict(..., rig=, lr_check=, min_confidence=, speckle_size=)`: raw frames in,
rectified and filtered disparity out.

The rig rectifies the raw pair (`litematch_sdk.camera`), the network runs on the rectified
views, and for the left-right check once more on the mirrored pair: with both views flipped
left-right and swapped, the right view becomes a left view, so the network's disparity of that
pair, flipped back, is the right view's disparity. The filters of `litematch_sdk.validity` then
set `valid`. The result carries the rectified left image and the rectified geometry, so
``result.to_depth()`` and ``result.to_points()`` need no arguments.
"""
from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from .stereo_input import load_pair
from .validity import ValidityOptions

if TYPE_CHECKING:
    from .camera import StereoRig
    from .matcher import StereoMatcher, StereoResult


def _uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _mirrored(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(img[:, ::-1])


def predict_trusted(matcher: "StereoMatcher", left: Any, right: Any, *, rig: "StereoRig | None",
                    options: ValidityOptions, bgr: bool = False, value_range: Any = None,
                    **predict_kw: Any) -> "StereoResult":
    """Rectify with `rig` (if given), predict, run the filters of `options`; `predict_kw` go to predict."""
    t0 = time.perf_counter()
    l_img, r_img = load_pair(left, right, bgr=bgr, value_range=value_range)
    geometry = None
    if rig is not None:
        if l_img.shape != r_img.shape:
            raise ValueError(f"left image is {l_img.shape[1]}x{l_img.shape[0]} (WxH) but right image is "
                             f"{r_img.shape[1]}x{r_img.shape[0]}; both cameras of {rig.source} must give one size")
        geometry = rig.rectification((l_img.shape[1], l_img.shape[0]))
        l_img, r_img = geometry.remap(l_img, r_img)
    l8, r8 = _uint8(l_img), _uint8(r_img)
    t_in = time.perf_counter()
    res = matcher.predict(l8, r8, **predict_kw)
    d_right = None
    if options.lr_check is not None:
        d_right = matcher.predict(_mirrored(r8), _mirrored(l8), **predict_kw).disparity[:, ::-1]
    t_net = time.perf_counter()
    valid, report = options.apply(res.disparity, res.confidence, d_right)
    valid &= res.valid
    latency = {**res.metadata.get("latency_ms", {}), "load_rectify": (t_in - t0) * 1e3,
               "filters": (time.perf_counter() - t_net) * 1e3, "total": (time.perf_counter() - t0) * 1e3}
    meta = {**res.metadata, "validity": report, "rig": None if rig is None else rig.describe(),
            "latency_ms": latency}
    return replace(res, valid=valid, image=l8, rectification=geometry, metadata=meta)
