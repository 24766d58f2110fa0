"""The bounded queue in front of the model: a serving engine's admission control, in small.

At most ``concurrency`` requests generate at once and at most ``max_queue`` more wait for a turn;
a request beyond that is refused at once (``QueueFull``, answered 503 with ``Retry-After``)
instead of piling up work that its client will have given up on long before its turn. A waiting
request whose task is cancelled (its client went away) simply leaves the queue.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

_SMOOTHING = 0.3  # weight of the newest request in the running mean of service times


class QueueFull(Exception):
    """Every generating slot and every queue place is taken."""

    def __init__(self, retry_after_s: int, running: int, waiting: int) -> None:
        super().__init__(f"the server is busy: {running} requests generating and {waiting} queued")
        self.retry_after_s = retry_after_s


class Admission:
    def __init__(self, concurrency: int, max_queue: int) -> None:
        if concurrency < 1 or max_queue < 0:
            raise ValueError(f"need concurrency >= 1 and max_queue >= 0, got {concurrency}, {max_queue}")
        self.concurrency = concurrency
        self.max_queue = max_queue
        self.running = 0
        self.waiting = 0
        self._slots = asyncio.Semaphore(concurrency)
        self._mean_s: float | None = None

    def retry_after_s(self) -> int:
        """Whole seconds until a place is likely free: the queue ahead served at the mean pace seen."""
        mean = self._mean_s if self._mean_s is not None else 1.0
        return max(1, math.ceil(mean * (self.waiting + 1) / self.concurrency))

    @asynccontextmanager
    async def slot(self) -> AsyncIterator[float]:
        """Hold one generating slot for the block; yields the seconds spent waiting for it."""
        if self.running + self.waiting >= self.concurrency + self.max_queue:
            raise QueueFull(self.retry_after_s(), self.running, self.waiting)
        queued = time.perf_counter()
        self.waiting += 1
        try:
            await self._slots.acquire()
        finally:
            self.waiting -= 1
        self.running += 1
        started = time.perf_counter()
        try:
            yield started - queued
        finally:
            self.running -= 1
            self._slots.release()
            took = time.perf_counter() - started
            before = took if self._mean_s is None else self._mean_s
            self._mean_s = _SMOOTHING * took + (1 - _SMOOTHING) * before
