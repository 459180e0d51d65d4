"""A bounded inference pool: `workers` threads, at most `queue` jobs waiting, never more.

A job that cannot be admitted raises `QueueFull` at once (the caller answers 503 with the
`retry_after` it carries) instead of piling up. A job still waiting when its caller gives up
(deadline passed, client gone) is cancelled and frees its slot at once; one already running
cannot be interrupted (neither torch nor onnxruntime stops mid-graph here), so its slot frees
when the forward pass ends and its result is dropped.
"""
from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")
#: Weight of the newest job in the moving average of job time that sets Retry-After.
EWMA_WEIGHT = 0.2
RETRY_AFTER_MAX_S = 60


class QueueFull(Exception):
    """Every slot (running and waiting) is taken; retry after `retry_after` seconds."""

    def __init__(self, retry_after: int):
        super().__init__(f"all inference slots are busy; retry after {retry_after} s")
        self.retry_after = retry_after


class InferencePool:
    """Run blocking jobs on `workers` threads with room for `queue` more waiting."""

    def __init__(self, workers: int, queue: int):
        self.workers, self.capacity = workers, workers + queue
        self._executor = ThreadPoolExecutor(workers, thread_name_prefix="litematch-infer")
        self._lock = threading.Lock()
        self._admitted = 0
        self._running = 0
        self._job_s: float | None = None

    def retry_after(self) -> int:
        """Seconds until a slot is likely free: the average job time times the jobs ahead per worker."""
        with self._lock:
            ahead = self._admitted - self.workers + 1
            job_s = self._job_s or 1.0
        return int(min(RETRY_AFTER_MAX_S, max(1, math.ceil(job_s * max(ahead, 1) / self.workers))))

    def _admit(self) -> None:
        with self._lock:
            if self._admitted < self.capacity:
                self._admitted += 1
                return
        raise QueueFull(self.retry_after())

    def _release(self, _: Future) -> None:
        with self._lock:
            self._admitted -= 1

    def _timed(self, fn: Callable[[], T]) -> T:
        with self._lock:
            self._running += 1
        t0 = time.perf_counter()
        try:
            return fn()
        finally:
            dt = time.perf_counter() - t0
            with self._lock:
                self._running -= 1
                self._job_s = dt if self._job_s is None else (1 - EWMA_WEIGHT) * self._job_s + EWMA_WEIGHT * dt

    def submit(self, fn: Callable[[], T]) -> "asyncio.Future[T]":
        """Admit `fn` or raise `QueueFull`; the awaitable's cancellation cancels a job not yet started."""
        self._admit()
        try:
            fut = self._executor.submit(self._timed, fn)
        except BaseException:
            self._release(Future())
            raise
        fut.add_done_callback(self._release)
        return asyncio.wrap_future(fut)

    def shutdown(self) -> None:
        """Finish the jobs admitted so far, then stop the threads."""
        self._executor.shutdown(wait=True)

    def stats(self) -> dict[str, Any]:
        """workers, capacity, running and waiting (the queue depth) jobs."""
        with self._lock:
            return {"workers": self.workers, "capacity": self.capacity, "running": self._running,
                    "waiting": self._admitted - self._running}
