"""What one Ray actor does: hold one `StereoMatcher`, predict each pair and write its files.

`PairPredictor` is the callable class given to Ray Data's ``map_batches``: Ray builds it once
per actor (loading the model once) and calls it on batches of pair rows. A pair that fails on
bad input (a missing or corrupt image, mismatched sizes) becomes a ``failed`` result row; it
never raises, so one bad pair cannot stop the job. A worker that dies is Ray's to restart.
"""
from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry.depth_limits import kept_range
from ..runtime.matcher import MatcherSpec
from ..runtime.options import PredictOptions
from ..runtime.result_files import Targets, batch_targets, write_outputs

#: The columns of a result row, in the order of a results.jsonl line.
RESULT_COLUMNS = ("name", "left", "right", "status", "error", "latency_ms", "model_ms", "backend",
                  "weights_sha256", "worker", "outputs")


@dataclass(frozen=True)
class BatchSpec:
    """What each pair computes and writes: the output folder, the files and the predict options.

    As in ``litematch infer``, the pair `name` writes ``name.png`` (drawn as ``options.style`` says:
    colour map and range, colour bar, panel) and, for the extensions given, ``name_disp<raw>``,
    ``name_conf<confidence>``, ``name_depth<depth>`` and with `ply` ``name.ply``. `options` (a
    `PredictOptions`, pickled to every actor with its rig) is what ``litematch infer`` passes to
    predict on one machine: the rig that rectifies each raw pair and gives depth, the point cloud
    and the bar in metres, the filters and the depth bounds.
    """

    out_dir: Path
    raw: str | None = None
    confidence: str | None = None
    depth: str | None = None
    ply: bool = False
    options: PredictOptions = PredictOptions()

    def targets(self, name: str) -> Targets:
        return batch_targets(Path(self.out_dir), name, self.raw, self.confidence, self.depth, self.ply)


class PairPredictor:
    """Ray Data UDF: one loaded matcher per actor; every input row (name, left, right) gives one result row."""

    def __init__(self, matcher: MatcherSpec, batch: BatchSpec, threads: int):
        self.matcher = matcher.build(threads)
        self.batch = batch
        self.facts = {"backend": str(self.matcher.info.get("backend")),
                      "weights_sha256": str(self.matcher.info.get("weights_sha256") or "")}
        self.worker = f"{socket.gethostname()}:{os.getpid()}"

    def __call__(self, rows: dict[str, np.ndarray]) -> dict[str, list[Any]]:
        results = [self.run_pair(str(n), str(lt), str(rt))
                   for n, lt, rt in zip(rows["name"], rows["left"], rows["right"])]
        return {c: [r[c] for r in results] for c in RESULT_COLUMNS}

    def run_pair(self, name: str, left: str, right: str) -> dict[str, Any]:
        """Predict and write one pair; any error becomes a ``failed`` row naming its type and message."""
        t0 = time.perf_counter()
        status, error, model_ms, written = "ok", "", math.nan, []
        try:
            b = self.batch
            result = self.matcher.predict(left, right, b.options)
            model_ms = float(result.metadata["latency_ms"]["model"])
            written = write_outputs(result, Path(left), b.targets(name), b.options.style,
                                    kept_range(result, b.options.depth_range))
        except Exception as e:          # a bad pair (or a bug on one pair) is reported, never fatal to the job
            status, error = "failed", f"{type(e).__name__}: {e}"
        return {"name": name, "left": left, "right": right, "status": status, "error": error,
                "latency_ms": (time.perf_counter() - t0) * 1e3, "model_ms": model_ms, **self.facts,
                "worker": self.worker, "outputs": "\n".join(str(p) for p in written)}
