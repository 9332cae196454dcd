"""One attached session: its validated options, its inputs, its pending engine ops and its outputs.

A :class:`LiveSession` is created by :class:`~helpcue.server.sessions.registry.SessionRegistry`
(which owns the lifecycle: limits, idle timeout, resume, drain). The servicer hands it
each client message as :func:`helpcue.server.transport.wire.decode` made it (:meth:`LiveSession.submit`:
rejections sent, a migrate request resolved against the model registry, the input queued)
and writes its output queue to the client. A watched session (:mod:`helpcue.observer`)
tells its watch the gaze and robot speech it hands to the engine and the estimates and
transcripts it delivers, with the Center calibration after each delivery.

Why this file is long: a session's way in (submit, its queue and the engine ops) and its
way out (the output queue, its byte limit and the run of rejections that ends it) share
its counters and its closed state; each half reads the other's (a rejection is sent at
once, a full output queue ends the intake).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from helpcue.driver import ResumeMarks
from helpcue.engine import NeedEngine
from helpcue.errors import BackendError, HelpcueError, InputError, LimitError
from helpcue.observer import SessionWatch
from helpcue.ops import GazeOp, MigrateOp, Op, Origin, RobotSpeechOp, UtteranceOp
from helpcue.perception import FrameInput
from helpcue.server.observability.metrics import Metrics
from helpcue.server.sessions.batcher import LAZY_MAX_OPS, Batcher
from helpcue.server.sessions.events import (
    EndedEvent,
    EstimateEvent,
    Event,
    FatalEvent,
    MigratedEvent,
    RejectedEvent,
    TranscriptEvent,
    WarningEvent,
)
from helpcue.server.sessions.fair_pool import BULK, REALTIME
from helpcue.server.sessions.queues import InputQueue, Item
from helpcue.server.sessions.session_core import SessionCore
from helpcue.server.status import code_number, status_for
from helpcue.vocabulary import NO_VOCABULARY, Vocabulary
from helpcue.watermark import DEFAULT_AUDIO_STALL_S

__all__ = [
    "MAX_PENDING_OPS",
    "OUTPUT_BASE_BYTES",
    "REALTIME_UTTERANCES_PER_S",
    "REALTIME_UTTERANCE_BURST",
    "LiveLimits",
    "LiveSession",
    "MigrateRequest",
    "Received",
    "SessionOptions",
    "output_bytes",
    "rejection_run_error",
]

#: Engine ops a session may have waiting for the batcher before its processor waits.
MAX_PENDING_OPS = 256
#: Client utterances a LIVE session may send per second (after a first burst) and still
#: have them scored as real-time work; beyond, they are bulk work (a robot's own ASR makes
#: far fewer).
REALTIME_UTTERANCES_PER_S = 2.0
REALTIME_UTTERANCE_BURST = 10
#: Inputs that go to the engine as they are (utterances are scored on the text threads first).
_LIGHT = frozenset({"gaze", "gaze_samples", "robot_speech"})
#: The error class of an in-band rejection's status code (3, 8, 12), for ending a session.
_REJECTION_ERRORS: dict[int, type[HelpcueError]] = {3: InputError, 8: LimitError, 12: BackendError}


#: What an output counts in a session's unread bytes besides its texts (each text counts
#: its characters): about the size of the largest message without text.
OUTPUT_BASE_BYTES = 256


def output_bytes(event: Event) -> int:
    """What ``event`` counts against ``max_output_queue_bytes``: :data:`OUTPUT_BASE_BYTES`
    and the characters of its texts (a transcript's, a warning's, a rejection's)."""
    if isinstance(event, TranscriptEvent):
        return OUTPUT_BASE_BYTES + len(event.utterance.text)
    if isinstance(event, RejectedEvent):
        return OUTPUT_BASE_BYTES + len(event.message) + len(event.field)
    if isinstance(event, (WarningEvent, MigratedEvent)):
        return OUTPUT_BASE_BYTES + len(event.message if isinstance(event, WarningEvent) else event.reason)
    return OUTPUT_BASE_BYTES


def rejection_run_error(run: int, last: RejectedEvent) -> HelpcueError:
    """The error that ends a session after ``run`` messages in a row were rejected in-band:
    the last rejection's status and field, and what happened."""
    cls = _REJECTION_ERRORS.get(last.status_code, InputError)
    return cls(f"{run} input messages in a row were rejected (max_consecutive_rejections), the last "
               f"(message {last.message_index}, {last.input_kind}) with: {last.message}; the session ends",
               field=last.field)


@dataclass(frozen=True, slots=True)
class MigrateRequest:
    """A ``migrate`` message: the version of the session's bundle it asks for (0: the
    bundle's default). The session resolves it against the model registry
    (:meth:`LiveSession.submit`)."""

    bundle_version: int


@dataclass(frozen=True, slots=True)
class Received:
    """One client message as :func:`helpcue.server.transport.wire.decode` made it, for its session to
    take in this order: the in-band rejections (sent at once), then ``fatal`` (the session
    ends with its status) or ``item`` (queued for the processor; None: nothing to queue)."""

    kind: str  # the ClientMessage field ("" for an empty message)
    index: int  # position in the stream (1 = the first input after the config)
    arrival_s: float  # time.monotonic() when the message was read
    rejections: tuple[RejectedEvent, ...] = ()
    item: Item | None = None
    fatal: HelpcueError | None = None


def _ops_of(item: Item) -> list[Op]:
    """The ops of an input that needs no perception (its payload: the op, or the ops of a
    ``gaze_samples`` message)."""
    return list(item.payload) if item.kind == "gaze_samples" else [item.payload]


@dataclass(frozen=True, kw_only=True)
class SessionOptions:
    """A validated ``SessionConfig`` (built by the servicer)."""

    session_id: str
    engine: NeedEngine
    start_s: float = 0.0
    center_offset_x_rad: float = 0.0
    center_offset_y_rad: float = 0.0
    #: How Center is found ("auto", "fixed"; None: fixed when an offset is set, else the bundle's mode).
    calibration: Literal["auto", "fixed"] | None = None
    outputs: frozenset[str] = frozenset({"estimate", "transcript"})
    decimation: int = 1
    lateness_budget_s: float = 0.5
    #: How far audio may lag the gaze before estimates stop waiting for it (s; 0: never wait).
    audio_stall_s: float = DEFAULT_AUDIO_STALL_S
    lossless: bool = False
    camera: tuple[float | None, float | None, float | None, float | None] = (None, None, None, None)
    #: The speech recogniser's task vocabulary: the config's words, then the bundle's.
    vocabulary: Vocabulary = NO_VOCABULARY
    resume_token: str = ""
    resume_snapshot: bytes = b""
    #: The config named a version (not 0): a resume must be of that version.
    explicit_version: bool = False
    #: How the version was chosen: "default", "canary" or "explicit".
    assignment: str = "default"
    #: Who opened it (:func:`helpcue.server.transport.security.principal_of`): its ids are this principal's own.
    principal: str = "anonymous"


@dataclass(frozen=True, kw_only=True)
class LiveLimits:
    """The server's limits on one attached session (from :class:`~helpcue.server.config.ServerConfig`'s
    fields of the same names), handed to it when it is made."""

    #: Outputs unread by the client after which the session ends (RESOURCE_EXHAUSTED).
    max_output_queue: int = 4096
    #: Bytes of outputs unread (:func:`output_bytes`) after which it ends.
    max_output_queue_bytes: int = 8 * 1024 * 1024
    #: How far its audio may run ahead of real time and still be real-time work (s).
    realtime_audio_burst_s: float = 2.0
    #: Messages rejected in a row after which the session ends (0: never).
    max_consecutive_rejections: int = 100


@dataclass(eq=False)
class LiveSession:
    """One attached stream's session (see module docstring)."""

    id: str
    token: str
    options: SessionOptions
    core: SessionCore
    queue: InputQueue
    out: asyncio.Queue[Event]
    resumed: bool
    resumed_after_s: float
    #: The version the session was opened on (a resume: the one it ran on when detached).
    opened_engine: NeedEngine
    #: The server's batcher, told when ops are queued (:mod:`helpcue.server.sessions.batcher`).
    batcher: Batcher
    #: The server's metrics (inputs counted as they are queued).
    metrics: Metrics
    #: The model registry's rule for a version a client names
    #: (:meth:`~helpcue.server.models.registry.ModelRegistry.resolve`): ``(name, version, field)``
    #: to a loaded engine, or InputError naming ``field``.
    resolve_engine: Callable[[str, int, str], NeedEngine]
    limits: LiveLimits = field(default_factory=LiveLimits)
    #: The snapshot a resumed session continued from (unsealed; empty for a new one): a
    #: recording of the stream starts from it, so that it replays alone.
    resumed_from: bytes = b""
    last_input_s: float = field(default_factory=time.monotonic)
    closed: bool = False
    ending: bool = False
    busy: bool = False  # the processor holds an input (perception running, or ops waiting for room)
    clock_offset_s: float | None = None  # monotonic − originating time, fixed at the first timed input
    rejected: int = 0
    #: Messages of the stream read so far after the config (1 = the first input).
    messages_read: int = 0
    #: The newest of those queued for the engine (:meth:`submit` returned):
    #: an end the server makes comes after it (a drain cancels the reader, maybe while it
    #: waits for room to queue the next one).
    messages_handled: int = 0
    frames_dropped: int = 0
    #: Estimates handed to gRPC on this stream (made ones a client never read are not counted).
    estimates_sent: int = 0
    #: Newest time of the gaze handed to the engine (samples, and frames once decoded), so
    #: a frame that goes back in time is rejected before it is decoded.
    newest_gaze_s: float | None = None
    _ops: list[Op] = field(default_factory=list)
    _ops_room: asyncio.Event = field(default_factory=asyncio.Event)
    _out_bytes: int = 0
    _rejected_run: int = 0
    _last_rejected_index: int = -1
    #: The version the op stream will be on after the ops queued so far (a queued
    #: ``migrate`` changes it): the text model that scores the next utterance.
    _scoring_engine: NeedEngine | None = None
    tasks: list[asyncio.Task[Any]] = field(default_factory=list)
    #: The session's watch (:mod:`helpcue.observer`), None when it is not watched.
    watch: SessionWatch | None = None
    #: Who opened it: the session is ``(principal, id)`` (its id is the principal's own).
    principal: str = "anonymous"
    #: Seconds of audio received, and when the first chunk arrived (monotonic): the
    #: real-time budget of its speech work (:meth:`speech_class`).
    audio_received_s: float = 0.0
    audio_first_s: float | None = None
    #: Client utterances received, and when the first arrived (monotonic).
    utterances_received: int = 0
    utterances_first_s: float | None = None
    #: A resumed session: where its restored state ends per stream (SessionStarted.resume_point;
    #: the gaze time and :class:`helpcue.driver.ResumeMarks`), and the audio its processor
    #: skips before it hears the resent chunks (already heard before the break).
    resume_marks: tuple[float | None, ResumeMarks] | None = None
    audio_skip_until_s: float | None = None
    #: The resume token this stream was opened with ("" for a new session).
    resumed_with: str = ""

    async def submit(self, msg: Received) -> bool:
        """Take one decoded client message (called by the servicer's reader, in stream
        order): send its rejections, end the session on a fatal one, resolve a migrate
        request, and queue its item. Whether to read on (False after ``end`` or a fatal)."""
        self.messages_read = msg.index
        self.last_input_s = msg.arrival_s  # a message rejected in-band is activity too
        for rejection in msg.rejections:
            self.emit(rejection)
        if msg.fatal is not None:
            self.fail(msg.fatal)
            return False
        item = msg.item
        if item is None:
            return True
        if isinstance(item.payload, MigrateRequest):
            try:
                target = self.resolve_engine(self.core.engine.name, item.payload.bundle_version, "migrate.")
            except InputError as exc:
                self.emit(RejectedEvent(code_number(status_for(exc)), exc.field, exc.detail, msg.kind, msg.index))
                return True
            opts = self.options
            item = Item("migrate", MigrateOp(target, "requested by the client", opts.center_offset_x_rad,
                                             opts.center_offset_y_rad, Origin(item.arrival_s, item.index, "migrate")),
                        item.arrival_s, item.index)
        await self._queue(item)
        return item.kind != "end"

    async def _queue(self, item: Item) -> None:
        """Queue one input: straight to the engine ops when nothing is ahead of it and it
        needs no perception, else on the input queue (its policies: :mod:`helpcue.server.sessions.queues`)."""
        now = time.monotonic()
        self.last_input_s = now
        if item.kind == "audio_chunk":
            self.note_audio(item.audio_s, now)
        elif item.kind == "utterance":
            self.note_utterance(now)
        # The ClientMessage field (a queue item "gaze" is one gaze_sample), per sample for gaze_samples.
        label = "gaze_sample" if item.kind == "gaze" else item.kind
        count = len(item.payload) if item.kind == "gaze_samples" else 1
        # Nothing ahead of it, and room for all of its ops: straight to the engine ops (same
        # order, less hand-off; a message's ops stay together).
        if item.kind in _LIGHT and not self.busy and not len(self.queue) and self.try_add_ops(_ops_of(item)):
            self.metrics.child("inputs", label).inc(count)
            self.messages_handled = item.index
            return
        try:
            dropped = await self.queue.put(item)
        except LimitError as exc:
            self.fail(exc)
            return
        self.messages_handled = item.index
        self.metrics.child("inputs", label).inc(count)
        if item.kind == "audio_chunk":
            self.metrics.audio_queue_seconds.observe(self.queue.audio_queued_s)
        if dropped:
            self.frames_dropped += dropped
            self.metrics.frames_dropped.inc(dropped)
            self.emit(WarningEvent("frames_dropped", f"{dropped} queued frame(s) dropped: frames arrive faster "
                                   "than they are processed (keep-newest policy)", item.payload.capture_time_s
                                   if isinstance(item.payload, FrameInput) else 0.0, self.frames_dropped))

    def note_audio(self, seconds: float, now_s: float) -> None:
        """A chunk of ``seconds`` of audio arrived at ``now_s``."""
        if self.audio_first_s is None:
            self.audio_first_s = now_s
        self.audio_received_s += seconds

    def speech_class(self, now_s: float) -> int:
        """The class of its speech and text jobs (:mod:`helpcue.server.sessions.fair_pool`):
        REALTIME for a LIVE session whose audio keeps within ``realtime_audio_burst_s`` of
        real time, BULK for a BACKPRESSURE session or one whose audio runs further ahead."""
        if self.options.lossless:
            return BULK
        if self.audio_first_s is None:
            return REALTIME
        ahead = self.audio_received_s - (now_s - self.audio_first_s)
        return REALTIME if ahead <= self.limits.realtime_audio_burst_s else BULK

    def note_utterance(self, now_s: float) -> None:
        """A client utterance arrived at ``now_s``."""
        if self.utterances_first_s is None:
            self.utterances_first_s = now_s
        self.utterances_received += 1

    def text_class(self, source: str, now_s: float) -> int:
        """The class of scoring an utterance: a server-ASR one has its audio's class
        (:meth:`speech_class`); a client one is REALTIME for a LIVE session within
        :data:`REALTIME_UTTERANCES_PER_S` (after a burst of :data:`REALTIME_UTTERANCE_BURST`)."""
        if source == "asr":
            return self.speech_class(now_s)
        if self.options.lossless or self.utterances_first_s is None:
            return BULK if self.options.lossless else REALTIME
        allowed = REALTIME_UTTERANCE_BURST + REALTIME_UTTERANCES_PER_S * (now_s - self.utterances_first_s)
        return REALTIME if self.utterances_received <= allowed else BULK

    @property
    def input_class(self) -> int:
        """The class of its vision jobs: REALTIME for LIVE, BULK for BACKPRESSURE."""
        return BULK if self.options.lossless else REALTIME

    @property
    def key(self) -> tuple[str, str]:
        return (self.principal, self.id)

    @property
    def pool_key(self) -> str:
        """Its key in the shared thread pools (:class:`~helpcue.server.sessions.fair_pool.FairPool`)."""
        return f"{self.principal}/{self.id}"

    @property
    def working(self) -> bool:
        """The server still has work of this session: an input in perception or queued,
        ops for the engine, ticks still due (the client is not idle while it waits)."""
        return self.busy or bool(len(self.queue)) or bool(self._ops) or self.core.backlogged

    @property
    def scoring_engine(self) -> NeedEngine:
        return self._scoring_engine or self.core.engine

    def mark_closed(self) -> None:
        """The session is closed: :attr:`closed`, and an :meth:`add_op` waiting for room returns."""
        self.closed = True
        self._ops_room.set()

    def take_ops(self) -> list[Op]:
        ops, self._ops = self._ops, []
        self._ops_room.set()
        return ops

    def utterances_waiting(self) -> int:
        """Utterance ops waiting for the engine."""
        return sum(1 for op in self._ops if isinstance(op, UtteranceOp))

    async def add_op(self, op: Op) -> None:
        """Queue ``op`` for the engine, waiting while ``MAX_PENDING_OPS`` are waiting."""
        while len(self._ops) >= MAX_PENDING_OPS and not self.closed:
            self._ops_room.clear()
            await self._ops_room.wait()
        self.batcher.notify(self, urgent=self._append(op))

    def try_add_ops(self, ops: Sequence[Op]) -> bool:
        """Queue all of ``ops`` at once, without waiting, if there is room for them (else
        none, and False): the ops of one message then stand together in the op stream."""
        if len(self._ops) + len(ops) > MAX_PENDING_OPS or self.closed:
            return False
        urgent = False
        for op in ops:
            urgent = self._append(op) or urgent
        self.batcher.notify(self, urgent=urgent)
        return True

    def _append(self, op: Op) -> bool:
        """Queue ``op``; whether it may make an estimate due (else the batcher lets it wait
        for others: :mod:`helpcue.server.sessions.batcher`)."""
        self._ops.append(op)
        if isinstance(op, GazeOp):
            t = op.sample.t_s
            if self.newest_gaze_s is None or t > self.newest_gaze_s:
                self.newest_gaze_s = t
            if self.watch is not None:
                self.watch.gaze(op.sample)
            return t >= self.core.due_gaze_s or len(self._ops) >= LAZY_MAX_OPS
        if isinstance(op, RobotSpeechOp) and self.watch is not None:
            self.watch.robot_speech(op.speech)
        elif isinstance(op, MigrateOp):
            self._scoring_engine = op.engine
        return True

    def emit(self, event: Event) -> None:
        if self.closed:
            return
        size = output_bytes(event)
        limits = self.limits
        if not isinstance(event, (FatalEvent, EndedEvent)):
            if self.out.qsize() >= limits.max_output_queue:
                self.fail(LimitError(f"more than {limits.max_output_queue} outputs unread: the client is not reading",
                                     field="max_output_queue"))
                return
            if self._out_bytes + size > limits.max_output_queue_bytes:
                self.fail(LimitError(f"more than {limits.max_output_queue_bytes} bytes of outputs unread: the client "
                                     "is not reading", field="max_output_queue_bytes"))
                return
        self._out_bytes += size
        self.out.put_nowait(event)
        if isinstance(event, RejectedEvent):
            self.rejected += 1
            self._count_rejection(event)

    async def next_output(self) -> Event:
        """The oldest output not yet sent (waits for one)."""
        event = await self.out.get()
        self._out_bytes -= output_bytes(event)
        return event

    def _count_rejection(self, event: RejectedEvent) -> None:
        """Messages rejected in a row (by message index: a message between two rejected
        ones that was not rejected breaks the run; several rejections of one message count
        once); at ``limits.max_consecutive_rejections`` the session ends with the last one's status."""
        index = event.message_index
        if index == self._last_rejected_index:
            return
        self._rejected_run = self._rejected_run + 1 if index == self._last_rejected_index + 1 else 1
        self._last_rejected_index = index
        most = self.limits.max_consecutive_rejections
        if most and self._rejected_run >= most:
            self.fail(rejection_run_error(self._rejected_run, event))

    def deliver(self, events: list[Event], leftover: Sequence[Op] = ()) -> None:
        """The outputs of a batch, and the ops it had no room for (first in line next time)."""
        if leftover:
            self._ops[:0] = leftover
        for e in events:
            self.emit(e)
        if self.watch is not None and not self.closed:
            self._tell_watch(self.watch, events)
        if self.core.finished and not self.closed:
            self.emit(EndedEvent("server_draining" if self.ending else "client_end"))

    def _tell_watch(self, watch: SessionWatch, events: list[Event]) -> None:
        """The estimates and transcripts of one delivery, then the Center calibration as of
        the newest estimate (read between engine batches, so it is the state the batch left)."""
        estimates = [e.estimate for e in events if isinstance(e, EstimateEvent)]
        for e in events:
            if isinstance(e, TranscriptEvent):
                watch.utterance(e.utterance, e.p_help, e.source)
        if estimates:
            watch.estimates(estimates)
            analyzer = self.core.session.state.analyzer
            c = analyzer.center
            if c is not None:
                p = self.core.session.engine.params.gaze_analyzer
                watch.center(estimates[-1].t_s, c[0] - p.robot_x_rad, c[1] - p.robot_y_rad)

    def fail(self, exc: BaseException) -> None:
        """End the session with the status of ``exc`` (the servicer aborts the call)."""
        if not self.closed:
            self.out.put_nowait(FatalEvent(exc))
