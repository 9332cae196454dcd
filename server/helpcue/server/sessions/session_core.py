"""The engine side of one live session: the op-stream driver, as the server runs it.

Each live session's inputs become :mod:`ops <helpcue.ops>` in arrival order; the
:class:`~helpcue.server.sessions.batcher.Batcher` hands a session's pending ops to
:meth:`SessionCore.apply_batch` on the engine thread, in batches of all sessions that have some.
:class:`SessionCore` *is* the one :class:`~helpcue.driver.SessionDriver` that
``helpcue score``, replay and the tests run (the originating-time rule, the input gap,
migration, the fair share of a batch: see :mod:`helpcue.driver`); what it adds is the
server's side of the outputs:

* a refused input becomes a :class:`~helpcue.server.sessions.events.RejectedEvent` with the gRPC
  status its error maps to;
* transcripts are sent only when the session asked for them, and estimates only every
  ``decimation``-th tick (:meth:`SessionCore.keep`);
* after each batch it notes what the event loop may read without touching engine state
  (:attr:`SessionCore.pending_utterances`).

In one batch a session applies at most ``max_ops`` ops and collects at most ``max_ticks``
ticks (:class:`~helpcue.driver.BatchLimits`), so a session that jumps 599 s ahead, or
floods utterances, costs the others at most its share of one batch. Utterances come to
the engine already scored (by the text model of the version they will meet, off this
thread), so an op is a few microseconds and a tick ~50 (collect and fusion).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from helpcue.driver import BatchLimits, SessionDriver
from helpcue.engine import NeedEngine, Session
from helpcue.ops import DueTick, Op, RefusedInput, TranscriptEvent
from helpcue.server.sessions.events import Event, RejectedEvent
from helpcue.server.status import code_number, status_for
from helpcue.session import Tick
from helpcue.watermark import DEFAULT_AUDIO_STALL_S

__all__ = ["BatchLimits", "SessionCore"]


class SessionCore(SessionDriver):
    """The engine-thread part of one live session (module docstring)."""

    def __init__(
        self,
        session: Session,
        *,
        lateness_budget_s: float,
        decimation: int,
        want_estimates: bool,
        want_transcripts: bool,
        max_input_gap_s: float,
        audio_stall_s: float = DEFAULT_AUDIO_STALL_S,
        max_pending_gaze_samples: int | None = None,
        max_pending_utterances: int | None = None,
    ) -> None:
        super().__init__(session, lateness_budget_s=lateness_budget_s, audio_stall_s=audio_stall_s,
                         max_input_gap_s=max_input_gap_s, max_pending_gaze_samples=max_pending_gaze_samples,
                         max_pending_utterances=max_pending_utterances)
        self.decimation = max(1, decimation)
        self.want_estimates = want_estimates
        self.want_transcripts = want_transcripts
        self.last_estimate_s = session.state.last_tick_s or 0.0
        #: Utterances the engine holds ahead of the gaze stream (after the last batch).
        self.pending_utterances = session.state.pending_utterances
        #: A gaze sample before this time cannot make an estimate due (its session's next
        #: tick plus the lateness budget, as of the last batch; -inf: any may). The event
        #: loop reads it to let such samples wait for a batch (:mod:`helpcue.server.sessions.batcher`).
        self.due_gaze_s = -math.inf

    def apply_batch(self, ops: Sequence[Op], limits: BatchLimits) -> tuple[list[Event | DueTick], int]:
        """:meth:`~helpcue.driver.SessionDriver.apply`, its outputs as the server sends them
        (module docstring); ticks stay :class:`~helpcue.ops.DueTick` for the batch's fusion."""
        outputs, done = self.apply(ops, limits)
        items: list[Event | DueTick] = []
        for o in outputs:
            if isinstance(o, RefusedInput):
                e = o.error
                items.append(RejectedEvent(code_number(status_for(e)), e.field, e.detail, o.input_kind, o.index))
            elif isinstance(o, TranscriptEvent):
                if self.want_transcripts:
                    items.append(o)
            else:
                items.append(o)
        self.pending_utterances = self.session.state.pending_utterances
        self.due_gaze_s = (-math.inf if self.backlogged
                           else self.session.state.next_tick_s() + self.lateness_budget_s - 1e-6)
        return items, done

    def keep(self, tick: Tick, engine: NeedEngine | None = None) -> bool:
        """Whether this tick's estimate is sent (every ``decimation``-th tick of the clock
        of the version that made it)."""
        rate = self.rate_hz if engine is None else engine.params.fusion.rate_hz
        return self.want_estimates and round(tick.t_s * rate) % self.decimation == 0
