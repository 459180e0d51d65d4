"""Procedural training pairs rendered by worker processes, for trainers that outrun one thread.

A GPU consumes a 128x256 batch in milliseconds while one CPU thread renders a pair in ~20 ms;
`rendered_batches` keeps `workers` spawned processes busy on the batches ahead (a bounded window,
in order, so a run is as deterministic as the in-process renderer: pair k keeps its seed).
"""
from __future__ import annotations

import multiprocessing as mp
from collections import deque
from typing import Iterator

from .sample import StereoSample
from .synthetic import render_pair
from .textures import TexturePool

_TEXTURES: TexturePool | None = None        # each worker's own copy, loaded once by `_start`


def _start(textures: str | None) -> None:
    import cv2

    global _TEXTURES
    cv2.setNumThreads(1)                    # one process per core: no nested thread pools
    _TEXTURES = TexturePool.from_dir(textures) if textures else None


def _render(seeds: list[int], crop: tuple[int, int], scenes: str) -> list[StereoSample]:
    return [render_pair(s, crop[0], crop[1], textures=_TEXTURES, scenes=scenes) for s in seeds]


def rendered_batches(seeds: Iterator[list[int]], crop: tuple[int, int], textures: str | None, workers: int,
                     ahead: int | None = None, scenes: str = "planar") -> Iterator[list[StereoSample]]:
    """One batch per list of pair seeds, rendered by `workers` processes, `ahead` batches in flight
    (`scenes`: the SceneSpec spelling every pair is rendered with)."""
    ahead = ahead or 2 * workers
    with mp.get_context("spawn").Pool(workers, initializer=_start, initargs=(textures,)) as pool:
        window = deque(pool.apply_async(_render, (next(seeds), crop, scenes)) for _ in range(ahead))
        while True:
            batch = window.popleft().get()
            window.append(pool.apply_async(_render, (next(seeds), crop, scenes)))
            yield batch
