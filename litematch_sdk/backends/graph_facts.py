"""What the onnxruntime and OpenVINO backends share: a graph's checked metadata and run errors.

Both read the same exported graph and take every pre-processing fact from its metadata (one
source of truth: `litematch_sdk.core.config` via `litematch export`). Imports neither runtime.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import BackendError

REEXPORT = "re-export the checkpoint with this SDK's `litematch export`"


@dataclass(frozen=True)
class GraphFacts:
    """The facts a backend needs from a LiteMatch graph's metadata, checked."""

    meta: dict[str, Any]
    input_names: tuple[str, str]
    output_names: tuple[str, str]
    pad_multiple: int
    min_side: int
    fixed_size: tuple[int, int] | None
    batch: int | None


def graph_facts(meta: dict[str, Any], path: Path, inputs: Sequence[str], outputs: Sequence[str]) -> GraphFacts:
    """Check `meta` (a graph's decoded metadata) against this SDK and the graph's own `inputs` and
    `outputs`; raise a BackendError naming every problem and the fix."""
    from ..core import config
    from ..core.onnx_meta import metadata_errors, missing_keys

    missing = missing_keys(meta)
    if missing:
        raise BackendError(f"{path} is not a LiteMatch graph written by `litematch export`: its metadata lacks "
                           f"{', '.join(missing)}; {REEXPORT}")
    errors = metadata_errors(meta)
    if errors:
        raise BackendError(f"{path} has invalid LiteMatch metadata: {'; '.join(errors)}. The file was altered or "
                           f"written by another tool; {REEXPORT}")
    feeds = {"input_range": list(config.INPUT_RANGE), "color_order": config.INPUT_COLOR_ORDER}
    wrong = [f"{k}={meta[k]!r} (this SDK feeds {v!r})" for k, v in feeds.items() if meta[k] != v]
    names = (list(meta["input_names"]), list(meta["output_names"]))
    if len(names[0]) != 2 or len(names[1]) != 2:
        wrong.append(f"inputs {names[0]} and outputs {names[1]} (expected two of each)")
    elif sorted(names[0]) != sorted(inputs) or sorted(names[1]) != sorted(outputs):
        wrong.append(f"inputs {names[0]} and outputs {names[1]} by its metadata, but the graph has inputs "
                     f"{list(inputs)} and outputs {list(outputs)}")
    if wrong:
        raise BackendError(f"{path} expects {'; '.join(wrong)}; {REEXPORT}")
    fixed = None if meta["dynamic"] else (int(meta["height"]), int(meta["width"]))
    return GraphFacts(meta=meta, input_names=tuple(names[0]), output_names=tuple(names[1]),
                      pad_multiple=int(meta["pad_multiple"]), min_side=int(meta["min_side"]), fixed_size=fixed,
                      batch=meta["batch"])


def first_line(error: Exception) -> str:
    """The first line of a runtime's (often many-line) error message, or its type name."""
    text = str(error).strip()
    return text.splitlines()[0][:300] if text else type(error).__name__


def run_error(error: Exception, runtime: str, path: Path, left: np.ndarray) -> BackendError:
    """A runtime's failure on one input as a BackendError that names the graph, the input and a fix."""
    return BackendError(f"{runtime} failed to run {path} on a {tuple(left.shape)} {left.dtype} input "
                        f"({first_line(error)}); "
                        f"the graph may be damaged or its metadata may not describe it: {REEXPORT}, "
                        "or use backend='torch' with the checkpoint")
