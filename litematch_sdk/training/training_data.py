"""What a run trains and validates on: a ``NAME:PATH`` dataset, its held-out split, the validation
pairs (never the procedural set in place of a user's data without saying so) and the progress line."""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..data.datasets import StereoDataset
from ..data.sample import StereoSample
from ..data.synthetic import heldout_set

#: The share of a dataset's pairs held out for validation when no --val-data is given (at least one).
VAL_SHARE = 0.1


def open_training_data(spec: str) -> StereoDataset:
    """The dataset of a ``NAME:PATH`` --data / --val-data value (`data.datasets.open_dataset`)."""
    from ..data.datasets import DATASETS, open_dataset

    name, sep, root = spec.partition(":")
    if not sep or not root:
        raise ValueError(f"--data {spec!r}: give 'synthetic' or NAME:PATH with NAME one of {', '.join(DATASETS)} "
                         "(your own pairs: folder:PATH, see docs/training.md)")
    return open_dataset(name, root)


def held_out(n: int, val_data: str | None, val_pairs: int) -> tuple[list[int], list[int]]:
    """(training, validation) indices of a dataset of `n` pairs: with a `val_data` set all of them
    train; else the last VAL_SHARE (at least one, at most `val_pairs`) validate and the rest train;
    a single pair does both."""
    if val_data is not None:
        return list(range(n)), []
    if n < 2:
        return list(range(n)), list(range(n))
    k = min(max(1, round(VAL_SHARE * n)), val_pairs, n - 1)
    return list(range(n - k)), list(range(n - k, n))


def _centre_crop(sample: StereoSample, crop: tuple[int, int]) -> StereoSample:
    """The centre `crop` of a validation pair, shrunk to multiples of 32 that fit (the network's padding)."""
    H, W = sample.disp.shape
    h, w = min(crop[0], H // 32 * 32), min(crop[1], W // 32 * 32)
    if min(h, w) < 32:
        raise ValueError(f"validation pair {sample.name!r} is {W}x{H}; it needs at least 32x32 pixels")
    y, x = (H - h) // 2, (W - w) // 2
    cut = lambda a: None if a is None else a[y:y + h, x:x + w].copy()       # noqa: E731
    return StereoSample(cut(sample.left), cut(sample.right), cut(sample.disp), cut(sample.valid), cut(sample.noc),
                        sample.name)


def validation_set(data: str, val_data: str | None, val_pairs: int, crop: tuple[int, int],
                   log: Callable[[str], None] = print) -> list[StereoSample]:
    """The pairs validation scores: `val_data`, else a held-out split of `data` (`held_out`), else
    (synthetic `data`) the fixed procedural held-out set; a dataset's pairs are centre-cropped to
    `crop`. Logs which it is, so a run never reports procedural numbers for a user's data silently."""
    spec = val_data or data
    if spec == "synthetic":
        log(f"validation: {val_pairs} procedural held-out pairs at {crop[0]}x{crop[1]}")
        return heldout_set(val_pairs, *crop)
    ds = open_training_data(spec)
    picks = list(range(len(ds)))[:val_pairs] if val_data else held_out(len(ds), None, val_pairs)[1]
    where = "--val-data" if val_data else ("the only pair, also trained on" if len(ds) < 2 else
                                           f"held out of --data's {len(ds)}; --val-data names another set")
    log(f"validation: {len(picks)} pair(s) of {spec} ({where}): {', '.join(ds.pairs[i].name for i in picks[:8])}")
    return [_centre_crop(ds[i], crop) for i in picks]


def progress_line(step: int, loss: float, lr: float, done: float, rate: float, eta_s: float,
                  phase: dict[str, float], steps: int) -> str:
    """A progress log line: loss, LR, done share, steps/s, the estimated time left and seconds per phase."""
    eta = time.strftime("%H:%M:%S", time.gmtime(max(eta_s, 0))) if np.isfinite(eta_s) else "?"
    split = " ".join(f"{k} {v / max(steps, 1):.3f}" for k, v in phase.items())
    return (f"step {step} loss {loss:.4f} lr {lr:.2e} progress {100 * done:.1f}% {rate:.2f} steps/s ETA {eta} "
            f"{time.strftime('%H:%M:%S')} s/step: {split}")
