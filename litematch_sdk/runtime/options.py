"""`PredictOptions`: how a front end asks `StereoMatcher.predict` for one pair, frozen, in one object.

The CLI, video, Ray, serve and eval build one `PredictOptions` and pass it as it is
(``matcher.predict(left, right, options)``), as rembg's ``remove(data, session=...)`` serves its
CLI and server alike; the matcher itself comes from `litematch_sdk.runtime.matcher.MatcherSpec.build`. A new
predict option is one field here (and its use in `StereoMatcher.predict`).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from .viz import Style

if TYPE_CHECKING:
    from ..camera import StereoRig

#: The fields that are `StereoMatcher.predict`'s keyword arguments (the rest describe the outputs).
PREDICT_FIELDS = ("scale", "max_side", "bgr", "rig", "lr_check", "min_confidence", "speckle_size", "value_range",
                  "max_disparity", "swap", "local_search")


@dataclass(frozen=True)
class PredictOptions:
    """The network size (`scale` or `max_side`, and `max_disparity`: the largest disparity expected,
    in input px, which picks a scale that fits it), `swap` (the pair was given right view first:
    exchange them), `local_search` (snap the disparity to a distinct census-cost minimum within
    +-4 px at the input's resolution, `runtime.local_search`; for models without a learned
    full-resolution stage), the input convention (`bgr`, `value_range`), a raw pair's `rig`, the
    validity filters (`lr_check` px, `min_confidence` 0..1, `speckle_size` px) and the output
    pictures: `style` and the depth / point-cloud bounds `min_depth`, `max_depth` (the rig's unit).
    See `StereoMatcher.predict` for each."""

    scale: float | None = None
    max_side: int | None = None
    bgr: bool = False
    rig: "StereoRig | None" = None
    lr_check: float | None = None
    min_confidence: float | None = None
    speckle_size: int | None = None
    value_range: tuple[float, float] | None = None
    style: Style = field(default_factory=Style)
    min_depth: float | None = None
    max_depth: float | None = None
    max_disparity: float | None = None
    swap: bool = False
    local_search: bool = False

    @property
    def depth_range(self) -> tuple[float | None, float | None]:
        return self.min_depth, self.max_depth

    @property
    def batchable(self) -> bool:
        """Whether pairs may share a forward pass: no rig, no filter and no local search (those run per pair)."""
        return (self.rig is None and self.lr_check is None and self.min_confidence is None and self.speckle_size is None
                and not self.local_search)

    def but(self, **changes: Any) -> PredictOptions:
        """A copy with `changes`."""
        return replace(self, **changes)
