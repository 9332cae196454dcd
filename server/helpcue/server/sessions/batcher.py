"""Batched fusion of the live sessions on the single engine thread.

The :class:`Batcher` takes the pending ops of every session that has some, and in ONE
call on the engine thread applies them session by session
(:meth:`~helpcue.server.sessions.session_core.SessionCore.apply_batch`: the op-stream driver,
:mod:`helpcue.driver`), then
fuses the ticks of all sessions of one loaded (bundle, version) in one fusion call
(:meth:`NeedEngine.estimates`, the second half of :meth:`NeedEngine.advance_many`):
sessions pinned to different versions of a bundle are fused by their own versions, side
by side. A batch starts ``batch_window_ms`` after the first session has an op that may
make an estimate due (so that sessions arriving together share one call); under load a
batch takes longer and the next one holds more sessions.

Ops that cannot make an estimate due (a gaze sample before the time its session's next
tick waits for: :attr:`~helpcue.server.sessions.session_core.SessionCore.due_gaze_s`) are *lazy*:
they wait up to :data:`LAZY_WINDOW_S` for such an op of any session (or for
:data:`LAZY_MAX_OPS` of one session) and go in its batch. Most samples of a 30 Hz stream
are lazy, so the engine thread is handed a few dozen batches a second instead of one per
couple of samples (each hand-over costs the event loop and the engine thread a wake-up),
and the estimates come as soon as before. Only the timing changes, never a result: every
session's ops are applied in their order whatever the batches.

The engine thread is a single worker, so a session's engine state is only ever touched
by one thread; snapshots run on the same worker, and so do migrations. In one batch a
session does at most its share (:class:`~helpcue.driver.BatchLimits`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Protocol

from helpcue.driver import BatchLimits
from helpcue.engine import NeedEngine
from helpcue.ops import DueTick, Op
from helpcue.server.observability.metrics import Metrics
from helpcue.server.sessions.events import EstimateEvent, Event, FatalEvent
from helpcue.server.sessions.session_core import SessionCore
from helpcue.server.tasks import cancel_and_wait
from helpcue.session import Tick

__all__ = ["LAZY_MAX_OPS", "LAZY_WINDOW_S", "BatchedSession", "Batcher", "run_batch"]

logger = logging.getLogger(__name__)

#: The longest a lazy op (module docstring) waits for a batch (s).
LAZY_WINDOW_S = 0.02
#: A session with this many ops waiting makes a batch at once, lazy or not.
LAZY_MAX_OPS = 64


def run_batch(work: Sequence[tuple[SessionCore, Sequence[Op]]],
              limits: BatchLimits = BatchLimits()) -> list[tuple[list[Event], int]]:
    """Apply each session's ops (within ``limits``), then one fusion call per engine
    (loaded bundle version) for all kept ticks. Each session's outputs come out in the
    order its ops made them: an estimate where its tick fell due, among the transcripts,
    warnings and rejections; with them, how many of its ops were applied."""
    # Slots in each session's output; those of estimates filled after the fusion calls.
    rows: list[list[Event | None]] = []
    applied: list[int] = []
    by_engine: dict[int, tuple[NeedEngine, list[tuple[int, int, float]], list[Tick]]] = {}
    for i, (core, ops) in enumerate(work):
        row: list[Event | None] = []
        rows.append(row)
        try:
            items, done = core.apply_batch(ops, limits)
        except Exception as exc:  # one session's bug must not take the others down
            logger.exception("session engine step failed")
            row.append(FatalEvent(exc))
            applied.append(len(ops))
            continue
        applied.append(done)
        for item in items:
            if not isinstance(item, DueTick):
                row.append(item)
                continue
            if not core.keep(item.tick, item.engine):
                continue
            group = by_engine.setdefault(id(item.engine), (item.engine, [], []))
            group[1].append((i, len(row), item.arrival_s))
            group[2].append(item.tick)
            row.append(None)
    for engine, places, group_ticks in by_engine.values():
        (estimates,) = engine.estimates([group_ticks])
        for (i, pos, arrival), est in zip(places, estimates, strict=True):
            rows[i][pos] = EstimateEvent(est, arrival)
    out: list[tuple[list[Event], int]] = []
    for (core, _ops), row, done in zip(work, rows, applied, strict=True):
        events: list[Event] = []
        for ev in row:
            assert ev is not None  # every slot was filled above
            events.append(ev)
            if isinstance(ev, EstimateEvent):
                core.last_estimate_s = ev.estimate.t_s
        out.append((events, done))
    return out


class BatchedSession(Protocol):
    """What the batcher needs of a live session (:class:`~helpcue.server.sessions.live.LiveSession`)."""

    @property
    def core(self) -> SessionCore: ...

    @property
    def closed(self) -> bool: ...

    def take_ops(self) -> list[Op]:
        """The ops waiting for the engine, oldest first (the session forgets them)."""
        ...

    def deliver(self, events: list[Event], leftover: Sequence[Op] = ()) -> None:
        """The events of a batch, and the ops it did not get to (they go first next time)."""
        ...


class Batcher:
    """Schedules :func:`run_batch` on the single engine thread (see module docstring)."""

    def __init__(self, pool: ThreadPoolExecutor, metrics: Metrics, *, window_s: float = 0.0,
                 limits: BatchLimits = BatchLimits()) -> None:
        self._pool = pool
        self._window_s = window_s
        self._limits = limits
        self._metrics = metrics
        self._due: dict[int, BatchedSession] = {}
        self._wake = asyncio.Event()
        self._urgent = asyncio.Event()  # a session has an op that may make an estimate due
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run(), name="helpcue-batcher")

    async def stop(self) -> None:
        await cancel_and_wait(self._task)
        self._task = None

    def notify(self, live: BatchedSession, *, urgent: bool = True) -> None:
        """``live`` (a :class:`~helpcue.server.sessions.live.LiveSession`) has ops pending; ``urgent``:
        one of them may make an estimate due (else they are lazy: module docstring)."""
        self._due[id(live)] = live
        self._wake.set()
        if urgent:
            self._urgent.set()

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await self._wake.wait()
            if not self._urgent.is_set():  # only lazy ops: wait for an urgent one, or the lazy window
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._urgent.wait(), LAZY_WINDOW_S)
            if self._window_s > 0:
                await asyncio.sleep(self._window_s)  # let more sessions join this fusion call
            self._wake.clear()
            self._urgent.clear()
            due = list(self._due.values())
            self._due.clear()
            lives, work = [], []
            for live in due:
                ops = live.take_ops()
                # A backlogged session has ticks due even when no op is waiting.
                if (ops or live.core.backlogged) and not live.closed:
                    lives.append(live)
                    work.append((live.core, ops))
            if not work:
                continue
            t0 = time.monotonic()
            try:
                results = await loop.run_in_executor(self._pool, run_batch, work, self._limits)
            except Exception as exc:  # pragma: no cover - run_batch catches per session
                logger.exception("engine batch failed")
                results = [([FatalEvent(exc)], len(ops)) for _core, ops in work]
            self._metrics.child("stage_seconds", "engine_batch").observe(time.monotonic() - t0)
            self._metrics.batch_sessions.observe(len(work))
            for live, (core, ops), (events, done) in zip(lives, work, results, strict=True):
                live.deliver(events, ops[done:])
                if (done < len(ops) or core.backlogged) and not live.closed:
                    self.notify(live)  # the rest in the next batch
