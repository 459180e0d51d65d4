"""Warnings that point at the caller's line: the first frame outside this package.

A hand-set ``stacklevel`` drifts as code moves (`ProviderFallbackWarning` was once reported at a
line of matcher.py, not the caller's). `warn` counts the package's own frames instead, so a
warning raised deep in a backend still names the user's ``StereoMatcher(...)`` or ``predict(...)``
line. Standard library only: every layer may import it.
"""
from __future__ import annotations

import os
import sys
import warnings

_PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep     # litematch_sdk/


def stacklevel() -> int:
    """The ``stacklevel`` that makes `warnings.warn`, called by the caller of this function's caller, point
    at the first frame outside the package."""
    frame = sys._getframe(2)         # the function that called `warn`
    level = 2
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(_PACKAGE):
        frame = frame.f_back
        level += 1
    return level


def warn(message: str, category: type[Warning] = UserWarning) -> None:
    """`warnings.warn` at the first frame outside litematch_sdk (the public edge's caller)."""
    warnings.warn(message, category, stacklevel=stacklevel())
