"""The trainer's batches: procedural pairs by seed, a dataset's augmented crops, rendered ahead on a
thread, as channels-last tensors."""
from __future__ import annotations

import queue
import threading
from typing import Iterator, Sequence

import numpy as np
import torch

from ..data.sample import StereoSample
from ..data.scenes import SceneSpec
from ..data.synthetic import render_pair
from ..data.textures import TexturePool
from .run_config import TrainConfig
from .training_data import held_out, open_training_data


def prefetch(batches: Iterator, depth: int = 2) -> Iterator:
    """Render the next batches on a thread while the current step runs (numpy and OpenCV release the GIL).

    Raises in the training loop what the renderer or dataset raised (a bare thread would die
    silently and leave the loop waiting forever)."""
    q: queue.Queue = queue.Queue(maxsize=depth)

    def work() -> None:
        try:
            for b in batches:
                q.put((b, None))
        except BaseException as e:               # noqa: BLE001 - handed to the consumer, which re-raises it
            q.put((None, e))

    threading.Thread(target=work, daemon=True).start()
    while True:
        batch, error = q.get()
        if error is not None:
            raise error
        yield batch


def pair_seeds(batch: int, seed: int, start: int, share: Sequence[int]) -> Iterator[list[int]]:
    """The seeds of this rank's pairs of each batch from step `start`: pair k is `seed * 1_000_003 + k`."""
    k = start * batch
    while True:
        yield [seed * 1_000_003 + k + i for i in share]
        k += batch


def synthetic_batches(batch: int, crop: tuple[int, int], seed: int, start: int,
                      textures: TexturePool | None = None, share: Sequence[int] | None = None,
                      scenes: str = "planar") -> Iterator[list[StereoSample]]:
    """Endless batches of procedural pairs rendered in this process (seeds: `pair_seeds`).

    `share`: the positions of each batch this rank renders (all of them in one process), so
    ranks never render the same pair and together render what one process would."""
    share = range(batch) if share is None else share
    for seeds in pair_seeds(batch, seed, start, share):
        yield [render_pair(s, crop[0], crop[1], textures=textures, scenes=scenes) for s in seeds]


def to_tensors(samples: list[StereoSample], device: str) -> tuple[torch.Tensor, ...]:
    """Batch tensors; images channels-last (NHWC memory), which makes depth-wise convs ~10x faster on CPU."""
    def stack(key: str) -> np.ndarray:
        return np.stack([getattr(s, key) for s in samples])

    left = torch.from_numpy(stack("left")).permute(0, 3, 1, 2).float().contiguous(memory_format=torch.channels_last)
    right = torch.from_numpy(stack("right")).permute(0, 3, 1, 2).float().contiguous(memory_format=torch.channels_last)
    disp = torch.from_numpy(stack("disp"))
    valid = torch.from_numpy(stack("valid"))
    return tuple(t.to(device) for t in (left, right, disp, valid))


def dataset_batches(cfg: TrainConfig, start: int, share: range | None = None) -> Iterator[list[StereoSample]]:
    """This rank's `share` of each global batch (all of it in one process)."""
    share = range(cfg.batch) if share is None else share
    if cfg.data == "synthetic" and cfg.workers:
        from ..data.render_pool import rendered_batches

        return rendered_batches(pair_seeds(cfg.batch, cfg.seed, start, share), cfg.crop, cfg.textures, cfg.workers,
                                scenes=cfg.scenes)
    if cfg.data == "synthetic":
        pool = TexturePool.from_dir(cfg.textures) if cfg.textures else None
        return synthetic_batches(cfg.batch, cfg.crop, cfg.seed, start, pool, share, cfg.scenes)
    if cfg.textures:
        raise ValueError("--textures applies to --data synthetic only; drop it for a real dataset")
    if str(SceneSpec.parse(cfg.scenes)) != "planar":
        raise ValueError("--scenes applies to --data synthetic only; drop it for a real dataset")
    from ..data.augment import Augmenter

    ds = open_training_data(cfg.data)
    keep = held_out(len(ds), cfg.val_data, cfg.val_pairs)[0]
    # every rank draws the same global index stream and keeps its share (a distributed sampler);
    # augmentation draws its own stream per rank (rank 0's is the one-process stream)
    aug = Augmenter(crop=cfg.crop, seed=[cfg.seed + start, share.start] if share.start else cfg.seed + start)
    rng = np.random.default_rng(cfg.seed + start)

    def gen() -> Iterator[list[StereoSample]]:
        while True:
            picks = rng.integers(0, len(keep), cfg.batch)
            yield [aug(ds[keep[int(picks[i])]]) for i in share]
    return gen()
