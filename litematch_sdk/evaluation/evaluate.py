"""Evaluating a matcher (or any ``fn(left, right) -> disparity``) over a set of stereo samples.

    from litematch_sdk.evaluation.evaluate import evaluate
    report = evaluate(StereoMatcher("base"), heldout_set())
    report.metrics()                        # per-image mean over all valid pixels, the paper's convention
    report.metrics("noc", how="pixel")      # non-occluded pixels, pooled over images

Timing is the wall-clock time of each predict call (pre- and post-processing included), so a
network and a classical baseline are timed alike; `EvalReport.ms_per_pair` is its median.
"""
from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import click
import numpy as np

from ..data.sample import StereoSample
from .metrics import AGGREGATES, DEFAULT_AGGREGATE, REGIONS, ErrorCounts, aggregate, region_counts

#: A matcher object with ``predict(left, right)`` or a plain callable; either may return a
#: disparity array or a result with a ``.disparity`` attribute.
Predictor = Any


def _json_number(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _json_metrics(m: dict[str, float]) -> dict[str, float | None]:
    return {k: _json_number(v) for k, v in m.items()}


@dataclass(frozen=True)
class ImageResult:
    """One sample's error counts per region and its predict time."""

    name: str
    counts: dict[str, ErrorCounts]
    ms: float

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "ms": self.ms, "pixels": {r: c.pixels for r, c in self.counts.items()},
                **{r: _json_metrics(c.metrics()) for r, c in self.counts.items()}}


@dataclass(frozen=True)
class EvalReport:
    """Per-image results of one predictor; aggregates are computed on demand."""

    images: list[ImageResult]

    @property
    def regions(self) -> tuple[str, ...]:
        """``("all",)``, plus ``"noc"`` when at least one sample had a non-occlusion mask."""
        return tuple(r for r in REGIONS if any(r in im.counts for im in self.images))

    @property
    def ms_per_pair(self) -> float:
        """Median predict time per pair in ms (NaN for an empty report)."""
        return float(np.median([im.ms for im in self.images])) if self.images else math.nan

    def metrics(self, region: str = "all", how: str = DEFAULT_AGGREGATE) -> dict[str, float]:
        """Aggregate EPE/D1/Bad-X over `region` ("all" or "noc") of the images that have it."""
        if region not in REGIONS:
            raise ValueError(f"unknown region {region!r}; choose one of {', '.join(REGIONS)}")
        return aggregate([im.counts[region] for im in self.images if region in im.counts], how)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: pairs, timing, both aggregates per region, and per-image metrics (NaN -> null)."""
        return {"pairs": len(self.images), "ms_per_pair": _json_number(self.ms_per_pair),
                "default_aggregate": DEFAULT_AGGREGATE,
                "aggregate": {how: {r: _json_metrics(self.metrics(r, how)) for r in self.regions}
                              for how in AGGREGATES},
                "images": [im.to_dict() for im in self.images]}


def _predict_fn(matcher_or_fn: Predictor) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    predict = getattr(matcher_or_fn, "predict", matcher_or_fn)
    if not callable(predict):
        raise TypeError(f"cannot evaluate a {type(matcher_or_fn).__name__}: pass an object with "
                        "predict(left, right) or a function (left, right) -> disparity")

    def run(left: np.ndarray, right: np.ndarray) -> np.ndarray:
        out = predict(left, right)
        return np.asarray(getattr(out, "disparity", out), dtype=np.float32)
    return run


def evaluate_sample(predict: Callable[[np.ndarray, np.ndarray], np.ndarray], sample: StereoSample) -> ImageResult:
    """Predict one sample (timed) and count its errors."""
    t0 = time.perf_counter()
    disp = predict(sample.left, sample.right)
    ms = (time.perf_counter() - t0) * 1000.0
    try:
        counts = region_counts(disp, sample.disp, sample.valid, sample.noc)
    except ValueError as e:
        raise ValueError(f"sample {sample.name}: {e}") from None
    return ImageResult(sample.name, counts, ms)


def evaluate(matcher_or_fn: Predictor, samples: Sequence[StereoSample], *, progress: bool = False,
             limit: int | None = None, label: str = "evaluating") -> EvalReport:
    """Run `matcher_or_fn` on the first `limit` (default all) of `samples` and collect the metrics.

    `samples` is a list or a dataset (``len`` and ``[i]``; samples are read one at a time).
    ``progress=True`` draws a progress bar on stderr, titled `label`.
    """
    if limit is not None and limit < 1:
        raise ValueError(f"limit must be >= 1, got {limit}")
    predict = _predict_fn(matcher_or_fn)
    n = len(samples) if limit is None else min(limit, len(samples))
    images: list[ImageResult] = []
    bar = click.progressbar(range(n), label=label, file=sys.stderr) if progress else contextlib.nullcontext(range(n))
    with bar as indices:
        for i in indices:
            images.append(evaluate_sample(predict, samples[i]))
    return EvalReport(images)
