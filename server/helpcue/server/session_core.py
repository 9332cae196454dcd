"""The engine side of one live session: its ops, and the originating-time rule.

Each live session's inputs become *ops* (:class:`Op`) in arrival order; the
:class:`~helpcue.server.batcher.Batcher` hands a session's pending ops to
:meth:`SessionCore.apply` on the engine thread, in batches of all sessions that have some.

The originating-time rule. After each op a session is advanced to its *watermark*
(:func:`helpcue.session.watermark_s`, the same function the batch scorer and replay use)::

    watermark = min(newest gaze time, newest audio time while audio is live) - lateness_budget_s

where audio is live while it is at most ``audio_stall_s`` behind the gaze (no gaze and no
audio yet: no watermark). When audio falls further behind (a muted microphone,
push-to-talk, a lost device) the watermark follows the gaze alone, and the client gets one
``audio_stalled`` warning per stall. Ticks are collected right after the op that
moves the watermark, so what a tick sees depends only on the order and content of the
inputs, never on when they arrived or how the batches fell: the same inputs, sent in real
time or as fast as possible, give the same estimates. An utterance that arrives before
the gaze stream is ``lateness_budget_s`` past its end is on time. ``End`` (and a drain)
advances to the newest input of any stream, ignoring the budget (``Session.finish``).

A ``migrate`` op moves the session to another version at its place in the op stream (see
:mod:`helpcue.server.migration`): each tick is fused by the version that made it.

Fair share of the engine thread. In one batch a session applies at most ``max_ops`` ops
and collects at most ``max_ticks`` ticks (:class:`BatchLimits`); the rest waits for the
next batch, in order: ticks still due from an op are collected before the next op is
applied, so what each tick sees is unchanged and estimates are the same, only later.
A session that jumps 599 s ahead, or floods utterances, thus costs the others at most
its share of one batch. Utterances come to the engine already scored
(:class:`UtteranceScore`, by the text model of the version they will meet, off this
thread), so an op is a few microseconds and a tick ~50 (collect and fusion).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from helpcue.engine import NeedEngine, Session
from helpcue.errors import HelpcueError, InputError
from helpcue.inputs import GazeSample, RobotSpeech, Utterance
from helpcue.server.events import Event, MigratedEvent, RejectedEvent, TranscriptEvent, WarningEvent
from helpcue.server.migration import migrate_session
from helpcue.server.status import code_number, status_for
from helpcue.session import DEFAULT_AUDIO_STALL_S, Tick
from helpcue.watermark import Watermark

__all__ = ["BatchLimits", "ClientGaze", "MigrateTarget", "Op", "SessionCore", "TickItem", "UtteranceScore"]


@dataclass(frozen=True, slots=True)
class Op:
    """One input for the engine: ``gaze``, ``utterance``, ``asr_utterance`` (an
    :class:`UtteranceScore`), ``robot_speech``, ``audio_mark`` (audio processed up to a
    time), ``migrate`` (a :class:`MigrateTarget`), ``rejected`` (a RejectedEvent of an
    input refused before the engine) or ``finish``."""

    kind: str
    payload: Any
    arrival_s: float
    index: int
    input_kind: str = ""


@dataclass(frozen=True, slots=True)
class ClientGaze:
    """Payload of a ``gaze`` op for a sample the client sent: where it was in its message,
    so that a rejection names it (``field`` is ``gaze_sample`` or ``gaze_samples.samples[k]``,
    ``input_kind`` the ClientMessage field). Gaze measured on a video frame is a bare
    :class:`GazeSample` (its op's ``input_kind`` is ``video_frame``)."""

    sample: GazeSample
    input_kind: str
    field: str


@dataclass(frozen=True, slots=True)
class UtteranceScore:
    """Payload of an ``utterance`` / ``asr_utterance`` op: the utterance, its P(help), and
    the engine (version) whose text model gave it. Applied to a session on another
    version (a migration came between), it is scored again by that version's model."""

    utterance: Utterance
    p_help: float
    engine: NeedEngine


@dataclass(frozen=True, slots=True)
class BatchLimits:
    """What one session may do in one engine batch (``ServerConfig.max_session_ops_per_batch``
    and ``max_session_ticks_per_batch``)."""

    max_ops: int = 128
    max_ticks: int = 100


@dataclass(frozen=True, slots=True)
class MigrateTarget:
    """Payload of a ``migrate`` op: the version to move to, why, the session's calibration."""

    engine: NeedEngine
    reason: str
    center_offset_x_rad: float = 0.0
    center_offset_y_rad: float = 0.0


#: A collected tick, the arrival time of the input that made it due, the engine that made it.
TickItem = tuple[Tick, float, NeedEngine]


class SessionCore:
    """The engine-thread part of one live session."""

    def __init__(
        self,
        session: Session,
        *,
        lateness_budget_s: float,
        decimation: int,
        want_estimates: bool,
        want_transcripts: bool,
        max_input_gap_s: float = 600.0,
        audio_stall_s: float = DEFAULT_AUDIO_STALL_S,
    ) -> None:
        self.session = session
        self.max_input_gap_s = max_input_gap_s
        self.engine: NeedEngine = session.engine
        #: The originating-time rule's state (:mod:`helpcue.watermark`).
        self.watermark = Watermark(lateness_budget_s, audio_stall_s, target_s=session.state.last_tick_s)
        self.decimation = max(1, decimation)
        self.want_estimates = want_estimates
        self.want_transcripts = want_transcripts
        self.rate_hz = session.engine.params.fusion.rate_hz
        self.last_estimate_s = session.state.last_tick_s or 0.0
        self.finished = False
        self.audio_stalled = False
        self.audio_stalls = 0
        #: Ticks still due from an op when the batch's tick budget ran out: collect up to
        #: this time (for the op that arrived then; True: it was ``finish``) first.
        self._backlog: tuple[float, float, bool] | None = None
        #: Utterances the engine holds ahead of the gaze stream (after the last batch).
        self.pending_utterances = 0

    @property
    def backlogged(self) -> bool:
        """Ticks are still due from an op applied in an earlier batch."""
        return self._backlog is not None

    @property
    def lateness_budget_s(self) -> float:
        return self.watermark.lateness_budget_s

    @property
    def audio_stall_s(self) -> float:
        return self.watermark.audio_stall_s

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

    def apply(self, ops: Sequence[Op], limits: BatchLimits = BatchLimits()) -> tuple[list[Event | TickItem], int]:
        """Apply ``ops`` in order, collecting ticks as the watermark moves (see module doc),
        within ``limits``: the ticks still due when they run out are collected first next
        time, before any op.

        Returns what the ops made, in their order: events (transcripts, warnings,
        rejections, a migration at the boundary it makes) and the ticks that fell due;
        and how many of ``ops`` were applied (the caller keeps the rest for later)."""
        items: list[Event | TickItem] = []
        budget = self._collect_backlog(items, limits.max_ticks)
        done = 0
        if self._backlog is not None:
            return items, done
        session, state = self.session, self.session.state
        for op in ops:
            if done >= limits.max_ops:
                break
            done += 1
            kind = op.kind
            input_kind = op.input_kind or kind
            try:
                if kind == "gaze":
                    payload = op.payload
                    if isinstance(payload, ClientGaze):
                        sample, input_kind, where = payload.sample, payload.input_kind, payload.field
                    else:
                        sample, where = payload, "video_frame" if input_kind == "video_frame" else "gaze_sample"
                    time_field = f"{where}.capture_time_s"
                    self._check_gap(sample.t_s, self.watermark.gaze_t, time_field)
                    try:
                        session.push_gaze(sample)
                    except HelpcueError as exc:
                        if exc.field == "gaze.t_s":  # order and start_s: the sample's own time
                            raise type(exc)(exc.detail, field=time_field) from None
                        raise
                    self.watermark.gaze_t = sample.t_s
                elif kind in ("utterance", "asr_utterance"):
                    scored: UtteranceScore = op.payload
                    utt = scored.utterance
                    known = [x for x in (self.watermark.gaze_t, self.watermark.audio_t) if x is not None]
                    self._check_gap(utt.end_s, max(known) if known else None, "utterance.end_s")
                    late_before = state.late_utterances
                    p = scored.p_help
                    if scored.engine is not self.engine:  # scored before a migration
                        p = float(self.engine.score_texts([utt.text])[0])
                    state.push_language(utt, p)
                    if self.want_transcripts:
                        items.append(TranscriptEvent(utt, p, kind == "asr_utterance"))
                    if state.late_utterances > late_before:
                        items.append(
                            WarningEvent(
                                "late_utterance",
                                f"utterance ending at {utt.end_s:.3f} s arrived after the estimate at "
                                f"{state.last_tick_s:.3f} s; it counts from the next estimate on",
                                utt.end_s,
                                state.late_utterances,
                            )
                        )
                elif kind == "robot_speech":
                    speech: RobotSpeech = op.payload
                    session.push_robot_speech(speech)
                elif kind == "audio_mark":
                    self._check_gap(float(op.payload), self.watermark.audio_t, "audio_chunk.capture_time_s",
                                    what="audio up to")
                    self.watermark.audio_t = float(op.payload)
                elif kind == "migrate":
                    items.append(self._migrate(op.payload))
                    session, state = self.session, self.session.state
                elif kind == "rejected":  # refused before the engine (perception, limits): in its place
                    items.append(op.payload)
                    continue
                elif kind == "finish":
                    last = state.last_input_s
                    if last is None:
                        self.finished = True
                        continue
                    self._backlog = (last, op.arrival_s, True)
                    budget = self._collect_backlog(items, budget)
                    if self._backlog is not None:
                        break
                    continue
                else:  # pragma: no cover - ops are made by our own code
                    raise AssertionError(f"unknown op {kind!r}")
            except HelpcueError as exc:
                code = code_number(status_for(exc))
                items.append(RejectedEvent(code, exc.field, exc.detail, input_kind, op.index))
                continue
            if self.watermark.audio_t is not None:
                warning = self._stall_warning()
                if warning is not None:
                    items.append(warning)
            w = self.watermark.due_s()
            if w is not None:
                self._backlog = (w, op.arrival_s, False)
                budget = self._collect_backlog(items, budget)
                if self._backlog is not None:
                    break
        self.pending_utterances = self.session.state.pending_utterances
        return items, done

    def _collect_backlog(self, items: list[Event | TickItem], budget: int) -> int:
        """Collect at most ``budget`` of the ticks still due (the backlog); returns the
        budget left. The backlog is done when no tick up to its time is left: the target
        moves there (or, after ``finish``, the session is finished)."""
        if self._backlog is None:
            return budget
        until, arrival, finish = self._backlog
        state = self.session.state
        if budget > 0:
            # Ticks fall at k / rate: collecting up to the budget-th next one takes at most `budget`.
            limit = min(until, (round(state.next_tick_s() * self.rate_hz) + budget - 1) / self.rate_hz)
            ticks = state.collect(limit)
            items.extend((t, arrival, self.engine) for t in ticks)
            budget -= len(ticks)
        if state.next_tick_s() > until + 1e-9:  # nothing up to `until` left (collect's own rule)
            self._backlog = None
            if finish:
                self.finished = True
            else:
                self.watermark.reached(until)
        return budget

    def _migrate(self, target: MigrateTarget) -> MigratedEvent:
        old = self.engine
        boundary = self.session.state.last_tick_s
        self.session, mode = migrate_session(
            self.session, target.engine, center_offset_x_rad=target.center_offset_x_rad,
            center_offset_y_rad=target.center_offset_y_rad,
        )
        self.engine = target.engine
        self.rate_hz = target.engine.params.fusion.rate_hz
        return MigratedEvent(old.name, old.version, self.engine.name, self.engine.version, mode,
                             boundary or 0.0, target.reason, self.rate_hz, self.engine.params.fusion.window_len)

    def _check_gap(self, t: float, previous: float | None, field: str, *, what: str = "time") -> None:
        """Refuse a jump of more than ``max_input_gap_s`` past the stream's previous input (or
        the session start): it would make the engine emit every tick in between at once.
        For audio ``t`` is the end of the chunk (``what`` says so in the message)."""
        ref = previous if previous is not None else self.session.state.start_s
        if t - ref > self.max_input_gap_s:
            raise InputError(
                f"{what} {t:.3f} s is {t - ref:.0f} s after the previous input (or the session start at "
                f"{self.session.state.start_s:g} s); at most max_input_gap_s={self.max_input_gap_s:g} s: set "
                "SessionConfig.start_s to the time of the first input",
                field=field,
            )

    def keep(self, tick: Tick, engine: NeedEngine | None = None) -> bool:
        """Whether this tick's estimate is sent (every ``decimation``-th tick of the clock
        of the version that made it)."""
        rate = self.rate_hz if engine is None else engine.params.fusion.rate_hz
        return self.want_estimates and round(tick.t_s * rate) % self.decimation == 0
