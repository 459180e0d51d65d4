"""Left and right swapped? A cheap check of both orders at a small size when confidence is low.

A pair given right-first still runs: the network finds some match and exits without complaint,
but its confidence falls (the bundled sample: mean 0.83 -> 0.45). When a prediction's mean
confidence is below `CHECK_BELOW`, `StereoMatcher` runs the network on the pair in both orders at
a longest side of `CHECK_SIDE` px; if the swapped order is clearly more confident (by `MARGIN`),
it warns with the fix (``--swap``, ``predict(..., swap=True)``) and records both means in
``metadata["swap_check"]``. The sample swapped: 0.42 as given, 0.82 swapped, at 256 px (about
0.8 s for the base graph on one core); a correct pair above the threshold costs nothing. Only a
trained model is checked (one with a weights hash, not ``random_init``): an untrained one's
confidence says nothing about the order.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: Mean confidence under which the swapped order is checked.
CHECK_BELOW = 0.6
#: The longest side (px) both orders are run at for the check.
CHECK_SIDE = 256
#: How much more confident the swapped order must be to warn.
MARGIN = 0.15


class SwappedViewsWarning(UserWarning):
    """The pair looks given right view first."""


def swap_check(confidence_of: Callable[[np.ndarray, np.ndarray], float], left: np.ndarray,
               right: np.ndarray) -> dict[str, float | bool]:
    """Mean confidence of the pair as given and swapped (`confidence_of(left, right)` runs the network
    at the small size), and whether the swapped order wins by `MARGIN`."""
    given, swapped = confidence_of(left, right), confidence_of(right, left)
    return {"confidence": given, "swapped_confidence": swapped, "swapped": swapped > given + MARGIN}


def swap_warning(check: dict[str, float | bool]) -> str:
    return (f"the left and right views look swapped: mean confidence {check['confidence']:.2f} as given, "
            f"{check['swapped_confidence']:.2f} with the views exchanged. Pass them in the other order, or "
            "add --swap (predict(..., swap=True)); a left view sees the scene shifted right of the right view's")
