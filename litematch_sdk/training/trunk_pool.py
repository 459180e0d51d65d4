"""Replayed trunk outputs for training the full-resolution stage alone (trainer stage 4).

With every other parameter frozen, the trunk's output for a pair never changes, and the trunk's
forward pass costs ~50x the stage's forward and backward. So the trainer keeps a pool of batches
with their trunk outputs (the upsampled disparity and the coarse confidence), draws each step's
batch from it, and renders one fresh batch (replacing a random slot) every `replay` steps: the
stage sees `replay` x more steps per hour at the cost of seeing each pair several times. Each
step trains on a random strip of `STRIP_ROWS` rows of its entry, full width (the stage is local:
its receptive field is 17 px and its cost slice looks only along the row), so a replayed entry
gives a different strip each time and a step costs a fraction of the whole crop's.
"""
from __future__ import annotations

from typing import Callable, Iterator

import numpy as np
import torch

#: Rows of each training strip (whole entries when they are no taller).
STRIP_ROWS = 64
#: One pool entry: left, right, disparity, valid, the trunk's disparity and its coarse confidence.
Entry = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


class TrunkPool:
    """Batches with the frozen trunk's outputs; `next()` replays a random entry, refreshing one every
    `replay` calls (the first `size` calls fill the pool with fresh batches)."""

    def __init__(self, model: torch.nn.Module, batches: Iterator[tuple[torch.Tensor, ...]], size: int, replay: int,
                 seed: int, iters: int | None = None):
        if size < 1 or replay < 1:
            raise ValueError(f"the trunk pool needs size >= 1 and replay >= 1, got {size} and {replay}")
        self.model, self.batches, self.size, self.replay, self.iters = model, batches, size, replay, iters
        self.rng = np.random.default_rng(seed)
        self.entries: list[Entry] = []
        self.calls = 0

    def fresh(self) -> Entry:
        left, right, disp, valid = next(self.batches)
        with torch.no_grad():
            d, conf = self.model.coarse(left, right, self.iters)
        return left, right, disp, valid, d, conf

    def next(self) -> Entry:
        """A random `STRIP_ROWS`-row strip of the next entry (see the class docstring)."""
        return self.strip(self.entry())

    def entry(self) -> Entry:
        self.calls += 1
        if len(self.entries) < self.size:
            self.entries.append(self.fresh())
            return self.entries[-1]
        if self.calls % self.replay == 0:
            slot = int(self.rng.integers(self.size))
            self.entries[slot] = self.fresh()
            return self.entries[slot]
        return self.entries[int(self.rng.integers(self.size))]

    def strip(self, entry: Entry) -> Entry:
        h = entry[0].shape[-2]
        if h <= STRIP_ROWS:
            return entry
        y = int(self.rng.integers(h - STRIP_ROWS + 1))
        return tuple(t[..., y:y + STRIP_ROWS, :] for t in entry)


def stage_outputs(model: torch.nn.Module, entry: Entry, autocast: Callable[[], object]) -> dict:
    """The full-resolution stage's outputs on one pool entry, in the form `training_loss` reads."""
    left, right, _, _, d, conf = entry
    with autocast():
        refined, logit = model.fullres(left, right, d, conf)
    return {"disparity": refined.float(), "conf_logit": logit.float()}
