"""A result as ROS ``stereo_msgs/DisparityImage`` data, without ROS.

`disparity_image` returns the message's fields as a plain dict (no ``header``: the caller
stamps it) that a ROS 2 node copies into a real message with `fill_message`, or that any
other program writes as it likes::

    from stereo_msgs.msg import DisparityImage
    from litematch_sdk.geometry.ros import disparity_image, fill_message

    msg = fill_message(DisparityImage(), disparity_image(result, f=fx, T=0.12))
    msg.header.stamp, msg.header.frame_id = left_msg.header.stamp, left_msg.header.frame_id
    publisher.publish(msg)

The fields follow ``stereo_msgs/msg/DisparityImage.msg``:

- ``image``: a ``sensor_msgs/Image``-shaped dict, ``32FC1`` (float32, row-major, this machine's
  byte order in ``is_bigendian``), the disparity in pixels *pre-adjusted for the principal-point
  offset*, d = x_l - x_r - (cx_l - cx_r), which is LiteMatch's disparity + doffs (0 for a pair
  rectified to one principal point); invalid pixels hold ``min_disparity - 1`` (the message's
  rule: any disparity below ``min_disparity`` is invalid), or `invalid` if given (NaN works too).
- ``f`` (px) and ``T`` (m, positive): depth is Z = f T / d, as `StereoResult.to_depth` computes it.
- ``min_disparity`` / ``max_disparity``: the range the network searched, at input resolution
  (``metadata["disparity_range"]["limit_px"]``: 192 px at full scale, more when run smaller),
  shifted by doffs like the image.
- ``delta_d``: the smallest disparity increment. LiteMatch regresses continuous float32
  disparities, so there is no quantisation step; the default 1/16 px is stereo_image_proc's
  (OpenCV SGBM's sub-pixel step), a nominal resolution for consumers' depth-error estimates.
- ``valid_window``: a ``sensor_msgs/RegionOfInterest``-shaped dict, the bounding box of the
  valid pixels (all zeros when none is valid).
"""
from __future__ import annotations

import array
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from .pointcloud import METRES_PER_UNIT

#: The default ``delta_d``: stereo_image_proc's sub-pixel step (1/16 px).
DELTA_D = 1.0 / 16
ENCODING = "32FC1"


def _geometry(result: Any, f: float | None, T: float | None, doffs: float | None) -> tuple[float, float, float]:
    """(f px, T m, doffs px): as given, else from the result's rectification (its unit converted)."""
    if (f is None) != (T is None):
        raise ValueError("give f (focal length, px) and T (baseline, m) together, or neither after predict(..., rig=)")
    if f is None:
        g = getattr(result, "rectification", None)
        if g is None:
            raise ValueError("a DisparityImage needs f (focal length, px) and T (baseline, m): pass f= and T=, "
                             "or predict with rig=")
        return float(g.focal), float(g.baseline) * METRES_PER_UNIT[g.unit], float(g.doffs if doffs is None else doffs)
    for name, v in (("f", f), ("T", T)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number, got {v}")
    return float(f), float(T), float(0.0 if doffs is None else doffs)


def _window(valid: np.ndarray) -> dict[str, Any]:
    rows, cols = np.flatnonzero(valid.any(axis=1)), np.flatnonzero(valid.any(axis=0))
    if rows.size == 0:
        return {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}
    return {"x_offset": int(cols[0]), "y_offset": int(rows[0]), "height": int(rows[-1] - rows[0] + 1),
            "width": int(cols[-1] - cols[0] + 1), "do_rectify": False}


def disparity_image(result: Any, *, f: float | None = None, T: float | None = None, doffs: float | None = None,
                    delta_d: float = DELTA_D, min_disparity: float | None = None,
                    max_disparity: float | None = None, invalid: float | None = None) -> dict[str, Any]:
    """The ``stereo_msgs/DisparityImage`` fields of a `StereoResult` (all but ``header``; see the
    module docstring for each). `f` (px) and `T` (m) are required unless the result was predicted
    with a rig, which gives f, T (converted to metres) and doffs; `doffs` (cx_right - cx_left, px)
    is 0 by default with `f` and `T`. `min_disparity` / `max_disparity` override the searched range
    (before the doffs shift), needed only for a result that does not record it."""
    focal, baseline, off = _geometry(result, f, T, doffs)
    d = np.asarray(result.disparity, np.float32)
    valid = np.asarray(result.valid, bool) & np.isfinite(d)
    if min_disparity is None:
        min_disparity = 0.0
    if max_disparity is None:
        limit = (getattr(result, "metadata", None) or {}).get("disparity_range", {}).get("limit_px")
        if limit is None:
            raise ValueError("this result does not record the network's disparity range "
                             "(metadata['disparity_range']): pass max_disparity=")
        max_disparity = float(limit)
    if not max_disparity > min_disparity:
        raise ValueError(f"max_disparity {max_disparity:g} must be above min_disparity {min_disparity:g}")
    if not delta_d > 0:
        raise ValueError(f"delta_d must be > 0 px, got {delta_d}")
    lo, hi = float(min_disparity) + off, float(max_disparity) + off
    fill = lo - 1.0 if invalid is None else float(invalid)
    values = np.where(valid, d + np.float32(off), np.float32(fill)).astype(np.float32)
    h, w = values.shape
    image = {"height": h, "width": w, "encoding": ENCODING, "is_bigendian": int(sys.byteorder == "big"),
             "step": w * 4, "data": values.tobytes()}
    return {"image": image, "f": focal, "T": baseline, "valid_window": _window(valid), "min_disparity": lo,
            "max_disparity": hi, "delta_d": float(delta_d)}


def image_array(image: Mapping[str, Any]) -> np.ndarray:
    """The HxW float32 array of a ``32FC1`` image dict (or message) of `disparity_image`."""
    get = image.get if isinstance(image, Mapping) else lambda k: getattr(image, k)
    if get("encoding") != ENCODING:
        raise ValueError(f"not a {ENCODING} image: {get('encoding')!r}")
    dtype = np.dtype(np.float32).newbyteorder(">" if get("is_bigendian") else "<")
    rows = np.frombuffer(bytes(get("data")), dtype).reshape(get("height"), get("step") // 4)
    return rows[:, :get("width")].astype(np.float32)


def fill_message(msg: Any, fields: Mapping[str, Any]) -> Any:
    """Copy `fields` (a `disparity_image` dict) into a ROS message object, nested messages
    included, and return it: ``fill_message(stereo_msgs.msg.DisparityImage(), fields)``. Byte
    data goes into a ROS 2 ``array('B')`` field by ``frombytes`` (fast), else as bytes (ROS 1)."""
    for key, value in fields.items():
        if isinstance(value, Mapping):
            fill_message(getattr(msg, key), value)
        elif isinstance(value, (bytes, bytearray)) and isinstance(getattr(msg, key, None), array.array):
            target = array.array("B")
            target.frombytes(value)
            setattr(msg, key, target)
        else:
            setattr(msg, key, value)
    return msg
