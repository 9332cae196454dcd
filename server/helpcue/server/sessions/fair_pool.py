"""Blocking jobs of many sessions on a few threads, shared by the time each has used.

A :class:`FairPool` sits in front of a bounded :class:`~concurrent.futures.ThreadPoolExecutor`
(speech recognition, text scoring, frame decoding and vision): callers ``await
pool.run(key, fn, *args)`` with a key per session (or per client), and the pool hands the
threads out by **least used time first** (start-time fair queueing): each key has a
virtual time, the seconds of thread time its jobs have taken; a free thread takes the
oldest job of the waiting key with the smallest virtual time. A key that has been idle
comes back at the current virtual time (the smallest of those waiting), so idleness
earns no credit, and a key that keeps its threads busy falls behind every lighter one.

So one session that floods a pool (a long audio chunk cut into slices, one text after
another) delays another session's job by at most the job that is running when it
arrives, per thread; it never waits behind the flood's queue. Jobs run in submission
order within a key. Nothing here looks at what a job computes: results are the same as
running the jobs directly, only their timing changes.

**Classes.** Each job has a class: :data:`REALTIME` (a live robot's speech, within its
real-time budget), :data:`BULK` (a recording streamed as fast as possible, or a live
session over its budget) or :data:`OFFLINE` (``ScoreUtterance``). A free thread takes the
waiting key whose oldest job has the best class, and of those the least used time. With
``reserved`` threads, only real-time jobs may run once ``workers`` jobs are running: a
real-time job then waits for no other class's job at all, while bulk and offline work
share ``workers`` threads.
"""

from __future__ import annotations

import asyncio
import functools
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

__all__ = ["BULK", "OFFLINE", "REALTIME", "FairPool"]

#: Job classes, best first (module docstring).
REALTIME, BULK, OFFLINE = 0, 1, 2

T = TypeVar("T")

#: Keys whose virtual time is behind the pool's are forgotten past this many (they would
#: be brought up to it anyway when they come back).
_PRUNE_AT = 4096


class FairPool:
    """See the module docstring. Lives on one event loop; not thread-safe."""

    def __init__(self, executor: ThreadPoolExecutor, workers: int, *, reserved: int = 0) -> None:
        """``executor`` must have ``workers + reserved`` threads."""
        self._executor = executor
        self._workers = max(1, workers)
        self._reserved = max(0, reserved)
        self._running = 0
        self._queues: dict[str, deque[tuple[Callable[[], Any], asyncio.Future[Any], int]]] = {}
        self._used: dict[str, float] = {}
        self._vtime = 0.0

    @property
    def waiting(self) -> int:
        """Jobs queued, not yet running."""
        return sum(len(q) for q in self._queues.values())

    def used_s(self, key: str) -> float:
        """The virtual time of ``key`` (seconds of thread time, plus where it joined)."""
        return self._used.get(key, self._vtime)

    async def run(self, key: str, fn: Callable[..., T], *args: Any, job_class: int = BULK) -> T:
        """Run ``fn(*args)`` on a thread when ``key``'s turn comes (``job_class``: module
        docstring); its result or error."""
        fut: asyncio.Future[T] = asyncio.get_running_loop().create_future()
        queue = self._queues.get(key)
        if queue is None:
            queue = self._queues[key] = deque()
            self._used[key] = max(self._used.get(key, 0.0), self._vtime)
        queue.append((lambda: fn(*args), fut, job_class))
        self._dispatch()
        return await fut

    def forget(self, key: str) -> None:
        """Drop what the pool knows of ``key`` (its session ended); queued jobs still run."""
        if key not in self._queues:
            self._used.pop(key, None)

    def _dispatch(self) -> None:
        while self._queues and self._running < self._workers + self._reserved:
            queues, used = self._queues, self._used
            key = min(queues, key=lambda k: (queues[k][0][2], used[k]))
            queue = queues[key]
            if self._running >= self._workers and queue[0][2] != REALTIME:
                return  # the reserved threads are for real-time jobs only
            call, fut, _class = queue.popleft()
            if not queue:
                del self._queues[key]
            if fut.cancelled():  # its caller went away (a cancelled session)
                continue
            self._vtime = max(self._vtime, self._used[key])
            self._running += 1
            loop = asyncio.get_running_loop()
            started = time.perf_counter()
            job = loop.run_in_executor(self._executor, _timed, call)
            job.add_done_callback(functools.partial(self._done, key, fut, started=started))
        if len(self._used) > _PRUNE_AT:
            for k in [k for k, v in self._used.items() if v <= self._vtime and k not in self._queues]:
                del self._used[k]

    def _done(self, key: str, fut: asyncio.Future[Any], job: asyncio.Future[Any], *, started: float) -> None:
        self._running -= 1
        exc = job.exception() if not job.cancelled() else asyncio.CancelledError()
        if exc is None:
            elapsed, result = job.result()
        else:
            elapsed = time.perf_counter() - started
        self._used[key] = self._used.get(key, self._vtime) + elapsed
        if not fut.done():
            if exc is None:
                fut.set_result(result)
            else:
                fut.set_exception(exc)
        self._dispatch()


def _timed(call: Callable[[], T]) -> tuple[float, T]:
    """``call()`` and the thread time it took (wall time on its thread)."""
    t0 = time.perf_counter()
    result = call()
    return time.perf_counter() - t0, result
