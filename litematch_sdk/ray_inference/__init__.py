"""Batch inference over a Ray cluster with Ray Data: resumable, fault-tolerant (``pip install 'litematch-sdk[ray]'``).

    from litematch_sdk.ray_inference import BatchSpec, MatcherSpec, infer_pairs
    summary = infer_pairs("pairs.csv", BatchSpec("out", raw=".pfm"), MatcherSpec("base"), workers=8)

Each Ray actor holds one loaded `StereoMatcher` and writes the files `litematch infer` writes,
atomically; the driver appends one line per pair to ``results.jsonl``. A rerun skips pairs whose
files are complete. Importing this package does not import Ray; running a job does.
"""
from __future__ import annotations

from ..runtime.options import PredictOptions
from .job import DistributedError, JobSummary, RayExposedWarning, infer_pairs, plan_pairs
from .ray_import import RAY_EXTRA, RayMissingError, import_ray
from .worker import BatchSpec, MatcherSpec, PairPredictor

__all__ = ["BatchSpec", "DistributedError", "JobSummary", "MatcherSpec", "PairPredictor", "PredictOptions",
           "RAY_EXTRA", "RayExposedWarning", "RayMissingError", "import_ray", "infer_pairs", "plan_pairs"]
