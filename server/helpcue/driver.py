"""The one op-stream driver: a session's ops applied in order by the originating-time rule.

The live server (:class:`helpcue.server.sessions.session_core.SessionCore`, on its engine thread),
``helpcue score`` (:mod:`helpcue.scoring.offline`), the replay of an MCAP recording and
the tests all apply a session's :mod:`ops <helpcue.ops>` through
:meth:`SessionDriver.apply`: the same inputs give the same ticks, however they are run.

The originating-time rule. After each op the session is advanced to its *watermark*
(the formula, once: :func:`helpcue.watermark.watermark_s`; its state:
:class:`~helpcue.watermark.Watermark`). When audio falls more than ``audio_stall_s``
behind the gaze (a muted microphone, push-to-talk, a lost device) the watermark follows
the gaze alone, with one ``audio_stalled`` warning per stall. Ticks are collected right after the op that moves
the watermark, so what a tick sees depends only on the order and content of the inputs,
never on when they arrived or how they were batched. An utterance that arrives before the
gaze stream is ``lateness_budget_s`` past its end is on time; a later one is counted from
the next tick on, with a ``late_utterance`` warning. :class:`~helpcue.ops.FinishOp`
advances to the newest input of any stream, ignoring the budget.

A :class:`~helpcue.ops.MigrateOp` moves the session to another version at its place in
the op stream (:mod:`helpcue.migration`): each tick is fused by the version that made it
(:class:`~helpcue.ops.DueTick` names it).

Limits. An input more than ``max_input_gap_s`` past its stream's previous one (or the
session start) is refused: it would make the engine emit every tick in between at once.
With ``max_pending_gaze_samples``, a gaze sample is refused (a :class:`LimitError`) when
that many samples already wait for a tick not yet collected and this one lets no tick
fall due (one that does is taken: the ticks it makes due take the waiting samples, so the
session can always go on); it is reported once per message, the message's later samples
that find no room are refused with it. With ``max_pending_utterances``, an utterance that
would wait ahead of the gaze stream beyond that many is refused likewise. Both depend
only on the inputs (not on when they arrived), so a replay with the same limits (those a
session recording's ``SessionStarted`` reports) refuses the same ones.
In one call the driver applies at most ``limits.max_ops`` ops and collects at most
``limits.max_ticks`` ticks (:class:`BatchLimits`); ticks still due when the budget runs out
are collected first on the next call, before any op, so what each tick sees is unchanged,
only later. The server gives each session such a share of each engine batch; offline
callers pass :data:`UNLIMITED`.

Snapshots. :meth:`SessionDriver.snapshot` is the session's snapshot with the driver's
own state in it (the watermark, ticks still due, the stall state); :meth:`SessionDriver.restore`
continues from it exactly, so a session that was detached, migrated or moved to another
server continues as if it had not been. It also holds where each input stream stands
(:class:`ResumeMarks`: the newest gaze, the audio whose speech has all been given out, the
newest client utterance and robot speech, the client's migrations applied), which a
resumed session reports so that its client resends each stream from its own point.

Why this file is long: one class, the op-stream driver: the rules of applying ops (room,
stalls, backlog, migration, input gaps) and the snapshot and restore of its state, which
set the driver's private state and so stay with it (tests/test_private_state.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from helpcue.engine import NeedEngine, Session
from helpcue.errors import HelpcueError, InputError, LimitError
from helpcue.migration import migrate_session
from helpcue.ops import (
    AudioMarkOp,
    DueTick,
    FinishOp,
    GazeBlockOp,
    GazeOp,
    MigratedEvent,
    MigrateOp,
    Op,
    Output,
    RefusedInput,
    RejectedOp,
    RobotSpeechOp,
    TranscriptEvent,
    UtteranceOp,
    WarningEvent,
)
from helpcue.session import MAX_SNAPSHOT_LEAD_S, SessionState
from helpcue.snapshots import Fields
from helpcue.watermark import DEFAULT_AUDIO_STALL_S, Watermark, watermark_s

__all__ = ["UNLIMITED", "BatchLimits", "ResumeMarks", "SessionDriver"]


@dataclass(frozen=True, slots=True)
class BatchLimits:
    """What one :meth:`SessionDriver.apply` call may do (the server:
    ``ServerConfig.max_session_ops_per_batch`` and ``max_session_ticks_per_batch``)."""

    max_ops: int = 128
    max_ticks: int = 100


#: No limit: apply every op and collect every tick due (offline).
UNLIMITED = BatchLimits(max_ops=2**62, max_ticks=2**62)


@dataclass(slots=True)
class ResumeMarks:
    """Where each input stream of a session stands in its state (bookkeeping only: nothing
    here changes what a tick sees). A resumed session's client resends each stream after
    its mark (``helpcue.v1.ResumePoint``); None: nothing of that stream yet."""

    #: The newest time audio's utterances have all been given out up to (``AudioMarkOp.settled_s``).
    audio_settled_s: float | None = None
    #: The newest end of a client utterance applied, and of robot speech.
    utterance_s: float | None = None
    robot_speech_s: float | None = None
    #: The client's own ``migrate`` requests applied (not those the server made).
    migrations: int = 0

    def state(self) -> dict[str, Any]:
        return {"audio_settled_s": self.audio_settled_s, "utterance_s": self.utterance_s,
                "robot_speech_s": self.robot_speech_s, "migrations": self.migrations}

    @classmethod
    def restore(cls, f: Fields, hi_s: float) -> ResumeMarks:
        return cls(audio_settled_s=f.number("audio_settled_s", 0.0, hi_s, optional=True),
                   utterance_s=f.number("utterance_s", 0.0, hi_s, optional=True),
                   robot_speech_s=f.number("robot_speech_s", 0.0, hi_s, optional=True),
                   migrations=f.integer("migrations", 0, 2**53))


class SessionDriver:
    """Apply a session's ops by the originating-time rule (module docstring)."""

    def __init__(
        self,
        session: Session,
        *,
        lateness_budget_s: float,
        audio_stall_s: float = DEFAULT_AUDIO_STALL_S,
        max_input_gap_s: float = math.inf,
        max_pending_gaze_samples: int | None = None,
        max_pending_utterances: int | None = None,
    ) -> None:
        self.session = session
        self.max_input_gap_s = max_input_gap_s
        #: Gaze samples and utterances the session may hold ahead of its ticks (None: no
        #: limit but the engine's own; module docstring).
        self.max_pending_gaze_samples = max_pending_gaze_samples
        self.max_pending_utterances = max_pending_utterances
        #: The message whose gaze sample was last refused for want of room (reported once).
        self._gaze_full_index = -1
        #: The originating-time rule's state (:mod:`helpcue.watermark`).
        self.watermark = Watermark(lateness_budget_s, audio_stall_s, target_s=session.state.last_tick_s)
        self.finished = False
        self.audio_stalled = False
        self.audio_stalls = 0
        #: Index of the newest client message whose op was applied (0: none yet).
        self.last_index = 0
        #: Ticks still due from an op when the tick budget ran out: collect up to this
        #: time (for the op that arrived then; True: it was a finish) first.
        self._backlog: tuple[float, float, bool] | None = None
        #: Where each input stream stands (:class:`ResumeMarks`).
        self.marks = ResumeMarks()

    @property
    def engine(self) -> NeedEngine:
        """The version the session runs on now (a migration changes it)."""
        return self.session.engine

    @property
    def rate_hz(self) -> float:
        return self.session.engine.params.fusion.rate_hz

    @property
    def backlogged(self) -> bool:
        """Ticks are still due from an op applied in an earlier call."""
        return self._backlog is not None

    @property
    def lateness_budget_s(self) -> float:
        return self.watermark.lateness_budget_s

    @property
    def audio_stall_s(self) -> float:
        return self.watermark.audio_stall_s

    # ------------------------------------------------------------------ apply
    def apply(self, ops: Sequence[Op], limits: BatchLimits = UNLIMITED) -> tuple[list[Output], int]:
        """Apply ``ops`` in order, collecting ticks as the watermark moves (module
        docstring), within ``limits``.

        Returns what the ops made, in their order (ticks due, transcripts, warnings,
        refusals, a migration at the boundary it makes), and how many of ``ops`` were
        applied: the caller keeps the rest for the next call."""
        out: list[Output] = []
        budget = self._collect_backlog(out, limits.max_ticks)
        done = 0
        if self._backlog is not None:
            return out, done
        for op in ops:
            if done >= limits.max_ops:
                break
            done += 1
            origin = op.origin
            if origin.index > self.last_index:
                self.last_index = origin.index
            if isinstance(op, RejectedOp):  # refused before the engine: reported in its place
                out.append(RefusedInput(op.error, origin.input_kind, origin.index))
                continue
            if isinstance(op, FinishOp):
                last = self.session.state.last_input_s
                if last is None:
                    self.finished = True
                    continue
                self._backlog = (last, origin.arrival_s, True)
                budget = self._collect_backlog(out, budget)
                if self._backlog is not None:
                    break
                continue
            if isinstance(op, GazeOp) and self.max_pending_gaze_samples is not None:
                full = self._no_room_for(op)
                if full is not None:
                    if origin.index != self._gaze_full_index:
                        self._gaze_full_index = origin.index
                        out.append(RefusedInput(full, origin.input_kind or _input_kind(op), origin.index))
                    continue
            try:
                self._apply_one(op, out)
            except HelpcueError as exc:
                out.append(RefusedInput(exc, origin.input_kind or _input_kind(op), origin.index))
                continue
            if self.watermark.audio_t is not None:
                warning = self._stall_warning()
                if warning is not None:
                    out.append(warning)
            w = self.watermark.due_s()
            if w is not None:
                self._backlog = (w, origin.arrival_s, False)
                budget = self._collect_backlog(out, budget)
                if self._backlog is not None:
                    break
        return out, done

    def _apply_one(self, op: Op, out: list[Output]) -> None:
        session, wm = self.session, self.watermark
        if isinstance(op, GazeOp):
            sample = op.sample
            time_field = f"{op.field}.capture_time_s"
            self._check_gap(sample.t_s, wm.gaze_t, time_field)
            try:
                session.push_gaze(sample)
            except HelpcueError as exc:
                if exc.field == "gaze.t_s":  # order and start_s: the sample's own time
                    raise type(exc)(exc.detail, field=time_field) from None
                raise
            wm.gaze_t = sample.t_s
        elif isinstance(op, GazeBlockOp):
            if len(op) == 0:
                return
            if math.isfinite(self.max_input_gap_s):
                t = op.t_s
                self._check_gap(float(t[0]), wm.gaze_t, "gaze.t_s")
                for a, b in zip(t[:-1].tolist(), t[1:].tolist(), strict=True):
                    self._check_gap(b, a, "gaze.t_s")
            session.push_gaze_arrays(*op.columns())
            wm.gaze_t = float(op.t_s[-1])
        elif isinstance(op, UtteranceOp):
            self._push_utterance(op, out)
            if op.source == "client":
                self.marks.utterance_s = _later(self.marks.utterance_s, op.utterance.end_s)
        elif isinstance(op, RobotSpeechOp):
            session.push_robot_speech(op.speech)
            self.marks.robot_speech_s = _later(self.marks.robot_speech_s, op.speech.end_s)
        elif isinstance(op, AudioMarkOp):
            self._check_gap(op.end_s, wm.audio_t, "audio_chunk.capture_time_s", what="audio up to")
            wm.audio_t = float(op.end_s)
            if op.settled_s is not None:
                self.marks.audio_settled_s = _later(self.marks.audio_settled_s, op.settled_s)
        elif isinstance(op, MigrateOp):
            out.append(self._migrate(op))
            if op.origin.index > 0:  # the client's own request (a server-made one has index 0)
                self.marks.migrations += 1
        else:  # pragma: no cover - the union is closed
            raise AssertionError(f"unknown op {op!r}")

    def _no_room_for(self, op: GazeOp) -> LimitError | None:
        """Why ``op`` is refused for want of room (module docstring), or None."""
        limit, state, wm = self.max_pending_gaze_samples, self.session.state, self.watermark
        waiting = state.pending_gaze_samples
        if limit is None or waiting < limit:
            return None
        t = op.sample.t_s if wm.gaze_t is None else max(wm.gaze_t, op.sample.t_s)
        w = watermark_s(t, wm.audio_t, lateness_budget_s=wm.lateness_budget_s, audio_stall_s=wm.audio_stall_s)
        next_tick = state.next_tick_s()
        if w is not None and w + 1e-9 >= next_tick and (wm.target_s is None or w > wm.target_s):
            return None  # it makes ticks due, and they take the waiting samples
        return LimitError(
            f"max_pending_gaze_samples: already {waiting} gaze samples wait for the estimate at {next_tick:.3f} s "
            "(held back by the lateness budget or the audio); a sample that lets no estimate fall due is refused "
            "(this message's later samples without room are refused with this one)", field=f"{op.field}.capture_time_s")

    def _push_utterance(self, op: UtteranceOp, out: list[Output]) -> None:
        utt, state, wm = op.utterance, self.session.state, self.watermark
        known = [x for x in (wm.gaze_t, wm.audio_t) if x is not None]
        self._check_gap(utt.end_s, max(known) if known else None, "utterance.end_s")
        limit = self.max_pending_utterances
        if limit is not None and state.pending_utterances >= limit and not (
                state.last_tick_s is not None and utt.end_s < state.last_tick_s):  # a late one waits for nothing
            raise LimitError(f"max_pending_utterances: already {state.pending_utterances} utterances ahead of the "
                             "gaze stream (ended after the last estimate); send the gaze samples up to them first",
                             field="utterance.end_s")
        late_before = state.late_utterances
        p = op.p_help
        if p is None or op.scored_by is not self.engine:  # not scored yet, or before a migration
            p = float(self.engine.score_texts([utt.text])[0])
        state.push_language(utt, p)
        out.append(TranscriptEvent(utt, p, op.source))
        if state.late_utterances > late_before:
            out.append(WarningEvent(
                "late_utterance",
                f"utterance ending at {utt.end_s:.3f} s arrived after the estimate at {state.last_tick_s:.3f} s; "
                "it counts from the next estimate on",
                utt.end_s,
                state.late_utterances,
            ))

    def _stall_warning(self) -> WarningEvent | None:
        """A warning when audio has just become stalled (once per stall)."""
        wm = self.watermark
        stalled = wm.audio_stalled
        was, self.audio_stalled = self.audio_stalled, stalled
        if not stalled or was:
            return None
        self.audio_stalls += 1
        assert wm.audio_t is not None and wm.gaze_t is not None
        return WarningEvent(
            "audio_stalled",
            f"no audio after {wm.audio_t:.3f} s while the gaze is at {wm.gaze_t:.3f} s (more than "
            f"audio_stall_s={wm.audio_stall_s:g} s behind): estimates no longer wait for audio; utterances "
            "from audio sent later that ended before the last estimate count as late",
            wm.audio_t,
            self.audio_stalls,
        )

    def _collect_backlog(self, out: list[Output], budget: int) -> int:
        """Collect at most ``budget`` of the ticks still due (the backlog); returns the
        budget left. The backlog is done when no tick up to its time is left: the target
        moves there (or, after a finish, the session is finished)."""
        if self._backlog is None:
            return budget
        until, arrival, finish = self._backlog
        state = self.session.state
        if budget > 0:
            # Ticks fall at k / rate: collecting up to the budget-th next one takes at most `budget`.
            limit = min(until, (round(state.next_tick_s() * self.rate_hz) + budget - 1) / self.rate_hz)
            ticks = state.collect(limit)
            out.extend(DueTick(t, arrival, self.engine) for t in ticks)
            budget -= len(ticks)
        if state.next_tick_s() > until + 1e-9:  # nothing up to `until` left (collect's own rule)
            self._backlog = None
            if finish:
                self.finished = True
            else:
                self.watermark.reached(until)
        return budget

    def _migrate(self, op: MigrateOp) -> MigratedEvent:
        old = self.engine
        boundary = self.session.state.last_tick_s
        self.session, mode = migrate_session(
            self.session, op.engine, center_offset_x_rad=op.center_offset_x_rad,
            center_offset_y_rad=op.center_offset_y_rad,
        )
        return MigratedEvent(old.name, old.version, self.engine.name, self.engine.version, mode, boundary or 0.0,
                             op.reason, self.rate_hz, self.engine.params.fusion.window_len, self.last_index)

    def _check_gap(self, t: float, previous: float | None, field: str, *, what: str = "time") -> None:
        """Refuse a jump of more than ``max_input_gap_s`` past the stream's previous input (or
        the session start). For audio ``t`` is the end of the chunk (``what`` says so)."""
        ref = previous if previous is not None else self.session.state.start_s
        if t - ref > self.max_input_gap_s:
            raise InputError(
                f"{what} {t:.3f} s is {t - ref:.0f} s after the previous input (or the session start at "
                f"{self.session.state.start_s:g} s); at most max_input_gap_s={self.max_input_gap_s:g} s: set "
                "SessionConfig.start_s to the time of the first input",
                field=field,
            )

    # --------------------------------------------------------------- snapshot
    def snapshot(self) -> bytes:
        """The session's snapshot with the driver's state in it (module docstring).
        Blocking: on the thread that applies the ops."""
        backlog = self._backlog
        return self.session.snapshot(driver={
            "watermark": self.watermark.state(),
            "due_s": None if backlog is None else backlog[0],
            "due_finish": backlog is not None and backlog[2],
            "finished": self.finished,
            "audio_stalled": self.audio_stalled,
            "audio_stalls": self.audio_stalls,
            "resume": self.marks.state(),
        })

    @classmethod
    def restore(
        cls,
        engine: NeedEngine,
        data: bytes | Mapping[str, Any],
        *,
        lateness_budget_s: float,
        audio_stall_s: float = DEFAULT_AUDIO_STALL_S,
        max_input_gap_s: float = math.inf,
        max_lead_s: float = MAX_SNAPSHOT_LEAD_S,
        arrival_s: float = 0.0,
        max_pending_gaze_samples: int | None = None,
        max_pending_utterances: int | None = None,
    ) -> SessionDriver:
        """A driver continued from :meth:`snapshot` bytes of ``engine``'s bundle, with the
        session's settings now (see :meth:`load_state`); the snapshot is decoded once."""
        data = SessionState.read_snapshot(data)
        driver = cls(engine.restore_session(data, max_lead_s=max_lead_s), lateness_budget_s=lateness_budget_s,
                     audio_stall_s=audio_stall_s, max_input_gap_s=max_input_gap_s,
                     max_pending_gaze_samples=max_pending_gaze_samples, max_pending_utterances=max_pending_utterances)
        driver.load_state(data, max_lead_s=max_lead_s, arrival_s=arrival_s)
        return driver

    def load_state(self, data: bytes | Mapping[str, Any], *, max_lead_s: float = MAX_SNAPSHOT_LEAD_S,
                   arrival_s: float = 0.0) -> None:
        """Take the driver's state from :meth:`snapshot` bytes, those this driver's session
        was restored from (``engine.restore_session(data)``). Every value is checked first
        (InputError naming it, e.g. ``snapshot.extra.driver.watermark.audio_t``);
        ``arrival_s`` stamps the ticks that were still due. A snapshot of a bare
        :class:`~helpcue.engine.Session` (no driver state) leaves the watermark starting
        afresh at its last tick."""
        extra: dict[str, Any] = SessionState.read_snapshot(data).get("extra", {})
        if "driver" not in extra:
            return
        f = Fields(extra, "snapshot.extra").child("driver")
        state, wm = self.session.state, self.watermark
        hi = state.next_tick_s() + max_lead_s
        watermark = Watermark.restore(f.child("watermark"), last_gaze_t=state.last_gaze_s,
                                      lateness_budget_s=wm.lateness_budget_s, audio_stall_s=wm.audio_stall_s,
                                      lo_s=state.start_s - max_lead_s, hi_s=hi)
        due = f.number("due_s", state.start_s, hi, optional=True)
        backlog = None if due is None else (due, arrival_s, f.boolean("due_finish"))
        finished, stalled = f.boolean("finished"), f.boolean("audio_stalled")
        stalls = f.integer("audio_stalls", 0, 2**53)
        marks = ResumeMarks.restore(f.child("resume"), hi) if "resume" in f.data else ResumeMarks()
        # All checked: now take them.
        self.watermark, self._backlog, self.finished = watermark, backlog, finished
        self.audio_stalled, self.audio_stalls = stalled, stalls
        self.marks = marks


def _later(a: float | None, b: float) -> float:
    return float(b) if a is None or b > a else a


def _input_kind(op: Op) -> str:
    """The ClientMessage field an op made offline stands for, for a refusal
    (``gaze_samples.samples[3]`` → ``gaze_samples``)."""
    if isinstance(op, GazeOp):
        return op.field.split(".", 1)[0].split("[", 1)[0]
    return _KINDS[type(op)]


#: The ClientMessage field of each other op kind that can be refused.
_KINDS: dict[type, str] = {
    GazeBlockOp: "gaze", UtteranceOp: "utterance", RobotSpeechOp: "robot_speech", AudioMarkOp: "audio_chunk",
    MigrateOp: "migrate",
}
