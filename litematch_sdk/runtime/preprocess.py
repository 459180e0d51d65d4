"""Geometry between the caller's images and the network input: scaling, padding, cropping.

Pure numpy/OpenCV (no torch), shared by every backend. A `Plan` records the three sizes of
one prediction: the input size, the network size (after the optional ``scale`` /
``max_side`` resize) and the padded size the backend runs at. Images are padded on the right
and bottom by edge replication; outputs are cropped back exactly and resized to the input
size, and disparity values are multiplied by input width / network width so they are in
input pixels.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..core.config import Size

#: The longest network side a resize may ask for: far above any memory limit, below float overflow
#: (scale=1e308 made the sides infinite and `round` raise OverflowError).
MAX_NET_SIDE = 1 << 20


@dataclass(frozen=True)
class Plan:
    """Sizes (height, width) of one prediction."""

    input_size: Size
    net_size: Size
    padded_size: Size

    @property
    def scale(self) -> float:
        """Horizontal resize factor network / input (1.0 when not resized)."""
        return self.net_size[1] / self.input_size[1]


def _fmt(size: Size) -> str:
    return f"{size[1]}x{size[0]} (WxH)"


def resize_factor(size: Size, *, scale: float | None = None, max_side: int | None = None) -> float:
    """The resize factor asked for: `scale`, or the factor bringing the longest side to `max_side`.

    ``max_side`` only ever shrinks (factor <= 1); ``scale`` may also enlarge. Passing both is an error.
    """
    if scale is not None and max_side is not None:
        raise ValueError("pass either scale or max_side, not both")
    if scale is not None:
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive number such as 0.5, got {scale}")
        return float(scale)
    if max_side is not None:
        if max_side < 1:
            raise ValueError(f"max_side must be a positive pixel count, got {max_side}")
        return min(1.0, max_side / max(size))
    return 1.0


def padded_size(size: Size, multiple: int, min_side: int) -> Size:
    """`size` rounded up to a multiple of `multiple`, each side at least `min_side`."""
    return tuple(max(math.ceil(s / multiple) * multiple, math.ceil(min_side / multiple) * multiple)
                 for s in size)  # type: ignore[return-value]


def make_plan(size: Size, *, multiple: int, min_side: int, fixed: Size | None = None,
              scale: float | None = None, max_side: int | None = None) -> Plan:
    """The plan for an input of `size`; every side must be >= `min_side` before and after resizing.

    Smaller images are refused rather than padded: replicating a few pixels up to the
    network's minimum gives meaningless disparity. With `fixed` (a static graph's size) the
    pair is padded up to it, and a pair larger than it is refused.
    """
    if min(size) < min_side:
        raise ValueError(f"image is {_fmt(size)} but each side must be at least {min_side} px; "
                         "use larger images")
    factor = resize_factor(size, scale=scale, max_side=max_side)
    if max(size) * factor > MAX_NET_SIDE:
        raise ValueError(f"resizing {_fmt(size)} by {factor:g} gives sides over {MAX_NET_SIDE} px; use a smaller scale")
    net = tuple(max(1, round(s * factor)) for s in size) if factor != 1.0 else size
    if min(net) < min_side:
        raise ValueError(f"resizing {_fmt(size)} by {factor:.3g} gives {_fmt(net)}, below the minimum side of "
                         f"{min_side} px; use a larger scale or max_side")
    if fixed is None:
        return Plan(input_size=size, net_size=net, padded_size=padded_size(net, multiple, min_side))
    if net[0] > fixed[0] or net[1] > fixed[1]:
        raise ValueError(f"this ONNX graph was exported for a fixed size of {_fmt(fixed)} and cannot run "
                         f"{_fmt(net)}; pass scale or max_side to shrink the input, or re-export the graph "
                         "with dynamic sizes (`litematch export --dynamic`)")
    return Plan(input_size=size, net_size=net, padded_size=fixed)


def resize(arr: np.ndarray, size: Size) -> np.ndarray:
    """Resize an HxW or HxWxC float array: INTER_AREA when shrinking, bilinear when enlarging."""
    if arr.shape[:2] == size:
        return arr
    shrink = size[0] * size[1] < arr.shape[0] * arr.shape[1]
    return cv2.resize(arr, (size[1], size[0]), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def pad_edge(arr: np.ndarray, size: Size) -> np.ndarray:
    """Pad an HxW or HxWxC array on the right and bottom to `size` by replicating its edge."""
    ph, pw = size[0] - arr.shape[0], size[1] - arr.shape[1]
    if ph < 0 or pw < 0:
        raise ValueError(f"cannot pad {_fmt(arr.shape[:2])} to the smaller {_fmt(size)}")
    return np.pad(arr, ((0, ph), (0, pw)) + ((0, 0),) * (arr.ndim - 2), mode="edge")


def to_network(img: np.ndarray, plan: Plan) -> np.ndarray:
    """An HxWx3 float32 image as the (1,3,H,W) float32 network input of `plan`."""
    x = pad_edge(resize(img, plan.net_size), plan.padded_size)
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=np.float32)


def from_network(out: np.ndarray, plan: Plan, *, disparity: bool) -> np.ndarray:
    """A (1,1,Hp,Wp) network output as float32 HxW at the input size.

    The padding is cropped off exactly; with `disparity` the values are rescaled from
    network pixels to input pixels (x input width / network width).
    """
    out = np.asarray(out, dtype=np.float32)
    if out.shape != (1, 1, *plan.padded_size):
        raise ValueError(f"backend returned shape {out.shape}, expected (1, 1, {plan.padded_size[0]}, "
                         f"{plan.padded_size[1]})")
    crop = out[0, 0, :plan.net_size[0], :plan.net_size[1]]
    full = resize(np.ascontiguousarray(crop), plan.input_size)
    if disparity and plan.net_size != plan.input_size:
        full = full * np.float32(1.0 / plan.scale)
    return np.ascontiguousarray(full, dtype=np.float32)
