"""`litematch bench`'s derived numbers and plot: latency ~ pixels^k, speed against the reference
backends (the backend table's `bench_reference` rows) and the log-log latency plot."""
from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..backends import registry

#: The row name of OpenCV's StereoSGBM baseline.
SGBM = "opencv-sgbm"


def latency_exponent(pixels: Sequence[float], ms: Sequence[float]) -> float:
    """k of latency ~ pixels^k: the least-squares slope of log(ms) against log(pixels)."""
    if len(set(pixels)) < 2:
        raise ValueError("the latency exponent needs at least two different sizes")
    return float(np.polyfit(np.log(pixels), np.log(ms), 1)[0])


def add_latency_exponents(rows: list[dict[str, Any]]) -> None:
    """Set ``latency_exponent`` on every row of a (backend, precision) measured at two or more sizes."""
    for key in {(r["backend"], r["precision"]) for r in rows}:
        mine = [r for r in rows if (r["backend"], r["precision"]) == key]
        if len({r["pixels"] for r in mine}) >= 2:
            k = latency_exponent([r["pixels"] for r in mine], [r["median_ms"] for r in mine])
            for r in mine:
                r["latency_exponent"] = k


def add_speed_ratios(rows: list[dict[str, Any]]) -> None:
    """Set ``speed_vs_torch`` and ``speed_vs_onnxruntime`` (the f32 twin's median / this median, same
    size, same run) on every other network row."""
    for ref in registry.bench_references():
        ref_ms = {r["size"]: r["median_ms"] for r in rows if (r["backend"], r["precision"]) == (ref, "f32")}
        for r in rows:
            if r["backend"] not in (ref, SGBM) and r["size"] in ref_ms:
                r[f"speed_vs_{ref}"] = ref_ms[r["size"]] / r["median_ms"]


def plot_latency(rows: list[dict[str, Any]], path: str | os.PathLike) -> Path:
    """Atomically save a log-log plot of median latency against pixel count, one line per backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io import atomic_write

    fig, ax = plt.subplots(figsize=(6, 4))
    for backend, precision in sorted({(r["backend"], r["precision"]) for r in rows}):
        mine = sorted((r for r in rows if (r["backend"], r["precision"]) == (backend, precision)),
                      key=lambda r: r["pixels"])
        k = mine[0].get("latency_exponent")
        name = f"{backend} {precision}"
        label = name if k is None else f"{name} (ms ~ pixels^{k:.2f})"
        ax.loglog([r["pixels"] for r in mine], [r["median_ms"] for r in mine], "o-", label=label)
    ax.set_xlabel("pixels per image")
    ax.set_ylabel("median latency (ms)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120))
    finally:
        plt.close(fig)
