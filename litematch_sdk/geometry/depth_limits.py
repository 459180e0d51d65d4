"""The depth range a rig can measure, and the far limit that depth maps and point clouds keep by default.

Depth is f·B / (d + doffs): a disparity near 0 px, which is mostly matching noise, becomes a depth
of hundreds of metres (2,025 m on an indoor desk scene). So depth files, PLY clouds and
``/v1/depth`` drop disparities below a floor unless the caller gives its own ``max_depth``: the
disparity of `FAR_LIMIT_M` (50 m), but never a total disparity d + doffs below `MIN_DISPARITY_PX`
(0.5 px, where sub-pixel matching stops being a measurement): far = min(50 m, f·B / 0.5 px).
The near limit is the depth of the largest disparity the model reports (192 px at full
resolution for the shipped models).

    limits = depth_limits(focal=700, baseline=0.12, max_disparity_px=192)  # 0.4375 m .. 50 m, floor 1.68 px
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .pointcloud import METRES_PER_UNIT

if TYPE_CHECKING:
    from ..runtime.result import StereoResult

#: The far limit in metres that depth and point clouds keep by default.
FAR_LIMIT_M = 50.0
#: The smallest disparity kept by default, whatever the far limit's disparity is.
MIN_DISPARITY_PX = 0.5


@dataclass(frozen=True)
class DepthLimits:
    """What a rig measures: `near` (at the largest disparity; None when unknown) to `far` (at the
    disparity `floor_px`, as the network reports it: before doffs is added), in `unit`."""

    near: float | None
    far: float
    floor_px: float
    unit: str

    def as_dict(self) -> dict[str, Any]:
        return {"near": self.near, "far": self.far, "disparity_floor_px": self.floor_px, "unit": self.unit}


def depth_limits(focal: float, baseline: float, doffs: float = 0.0, unit: str = "m",
                 max_disparity_px: float | None = None, *, far_limit_m: float = FAR_LIMIT_M,
                 min_disparity_px: float = MIN_DISPARITY_PX) -> DepthLimits:
    """The limits of a rectified rig: focal length (px), baseline (in `unit`), doffs (px) and the
    largest disparity the model reports (px)."""
    if unit not in METRES_PER_UNIT:
        raise ValueError(f"unknown length unit {unit!r}; use one of {', '.join(METRES_PER_UNIT)}")
    fb = focal * baseline
    far = min(far_limit_m / METRES_PER_UNIT[unit], fb / min_disparity_px)
    near = None
    if max_disparity_px is not None and max_disparity_px + doffs > 0:
        near = fb / (max_disparity_px + doffs)
    return DepthLimits(near, far, fb / far - doffs, unit)


def result_limits(result: "StereoResult") -> DepthLimits | None:
    """The limits of a result predicted with a rig (its rectification, the model's disparity
    limit at the result's scale), or None without one."""
    g = result.rectification
    if g is None:
        return None
    limit = (result.metadata.get("disparity_range") or {}).get("limit_px")
    return depth_limits(g.focal, g.baseline, g.doffs, g.unit, limit)


def kept_range(result: "StereoResult", depth_range: tuple[float | None, float | None]
               ) -> tuple[float | None, float | None]:
    """`depth_range` (min, max in the rig's unit) with the rig's far limit when no max is given,
    recorded in ``result.metadata["depth_limits"]`` (with ``max_depth`` kept and where it came from)."""
    limits = result_limits(result)
    if limits is None:
        return depth_range
    lo, hi = depth_range
    kept = limits.far if hi is None else hi
    result.metadata["depth_limits"] = {**limits.as_dict(), "min_depth": lo, "max_depth": kept,
                                       "max_depth_from": "far limit" if hi is None else "max_depth"}
    return lo, kept


def depth_note(kept: dict[str, Any]) -> str:
    """One line for a user about ``metadata["depth_limits"]``: the range measured and the range kept."""
    near = "?" if kept["near"] is None else f"{kept['near']:.3g}"
    if kept["max_depth_from"] == "far limit":
        why = (f"the default far limit: disparities below {kept['disparity_floor_px']:.2f} px dropped; "
               "--max-depth sets another")
    else:
        why = "--max-depth"
    return (f"depth: this rig measures {near} to {kept['far']:.3g} {kept['unit']}; depth and points kept up to "
            f"{kept['max_depth']:.3g} {kept['unit']} ({why})")
