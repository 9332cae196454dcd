"""``helpcue.v1.NeedService``: the RPC handlers, between the protos and the engine.

Every rule (ordering, watermark, queues, limits) lives in the engine or in the session
(:mod:`helpcue.server.sessions.live`, :mod:`helpcue.server.sessions.registry`); the message translation is
:mod:`helpcue.server.transport.wire` (proto messages to engine inputs, which :mod:`helpcue.inputs`
types validate, and engine events to proto messages). This module reads a session's
stream in one direction (each message: read, ``wire.decode``, recorded,
``LiveSession.submit``), writes its outputs, counts what it sends, and maps errors to
statuses through :mod:`helpcue.server.status`. Which version a new session gets (default,
canary, or the one it names) is the model registry's rule
(:meth:`~helpcue.server.models.registry.ModelRegistry.assign`); a ``migrate`` message is resolved
by its session against that registry and becomes an engine op (:mod:`helpcue.migration`);
the room a call needs first (streams waiting for their config, unary calls per client) is
:mod:`helpcue.server.transport.admission`.

Nothing a client sends ends a call UNKNOWN: a message that does not parse is
INVALID_ARGUMENT at once (the first: ``config``; a later one: ``message``), a reader
that fails ends the call with its status, and an error outside helpcue's tree is
INTERNAL (our bug, logged with its traceback).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterable, AsyncIterator, Callable
from typing import TYPE_CHECKING, Any

import grpc
from google.protobuf.message import DecodeError

from helpcue.engine import NeedEngine
from helpcue.errors import DrainingError, HelpcueError, InputError, ProtocolError
from helpcue.inputs import Utterance
from helpcue.proto import helpcue_pb2 as pb
from helpcue.proto import helpcue_pb2_grpc as pb_grpc
from helpcue.recordings.mcap import INPUT_KINDS, OUTPUT_KINDS, SessionRecorder
from helpcue.server.config import ServerConfig
from helpcue.server.models.registry import ModelRegistry
from helpcue.server.observability.metrics import Metrics
from helpcue.server.sessions.events import (
    EndedEvent,
    EstimateEvent,
    Event,
    FatalEvent,
    MigratedEvent,
    RejectedEvent,
    WarningEvent,
)
from helpcue.server.sessions.fair_pool import OFFLINE
from helpcue.server.sessions.live import LiveSession
from helpcue.server.sessions.registry import SessionRegistry
from helpcue.server.status import abort, status_for
from helpcue.server.transport.admission import ConfigWaits, UnaryCalls
from helpcue.server.transport.record import open_session_recorder
from helpcue.server.transport.security import TokenTable, principal_of
from helpcue.server.transport.wire import (
    END_REASONS,
    WireLimits,
    client_field,
    decode,
    end_of_stream,
    estimate_message,
    event_message,
    resume_point_message,
    session_options,
)

__all__ = ["NeedServicer"]

logger = logging.getLogger(__name__)

if TYPE_CHECKING:
    Context = grpc.aio.ServicerContext[Any, Any]
else:
    Context = grpc.aio.ServicerContext

#: How long a stream that ended without End is watched for a cancel before it counts as End.
_HALF_CLOSE_GRACE_S = 0.05


def _not_a_message(index: int, exc: DecodeError, field: str) -> InputError:
    """A message of the stream that does not parse as a ClientMessage (garbage bytes, a
    string field that is not UTF-8, ...)."""
    return InputError(f"message {index} of the stream is not a valid helpcue.v1.ClientMessage ({exc}; string "
                      "fields must be UTF-8)", field=field)


class NeedServicer(pb_grpc.NeedServiceServicer):
    def __init__(self, config: ServerConfig, registry: SessionRegistry, metrics: Metrics,
                 models: ModelRegistry, tokens: TokenTable | None = None,
                 on_call: Callable[[str], None] | None = None) -> None:
        self.config = config
        #: Told the peer of every Session call (the connection guard: this connection made a call).
        self.on_call = on_call
        #: The tokens that name the callers (:func:`~helpcue.server.transport.security.principal_of`).
        self.tokens = tokens
        self.registry = registry
        self.metrics = metrics
        self.models = models
        self.engines = models.engines
        #: What :func:`~helpcue.server.transport.wire.decode` checks on each message.
        self.limits = WireLimits.of(config)
        self._config_waits = ConfigWaits(config.max_unconfigured_streams, config.first_message_timeout_s)
        self._unary = UnaryCalls(config.max_unary_calls, config.max_unary_calls_per_client)

    # ------------------------------------------------------------ helpers
    def engine(self, name: str, version: int, field: str) -> NeedEngine:
        """A loaded engine: ``version`` 0 is the bundle's default (never the canary)."""
        return self.models.resolve(name, version, field)

    async def _fail(self, context: Context, exc: BaseException) -> None:
        self.metrics.errors.labels(status_for(exc).name).inc()
        await abort(context, exc)

    def to_proto(self, ev: Event, live: LiveSession) -> pb.ServerMessage | None:
        """The message for ``ev``, with the metrics and version counts it implies."""
        if isinstance(ev, EstimateEvent):
            e = ev.estimate
            now = time.monotonic()
            if live.clock_offset_s is None:
                live.clock_offset_s = ev.trigger_arrival_s - e.t_s
            self.metrics.estimates.inc()
            self.models.count_estimate(e.bundle, e.bundle_version)
            self.metrics.child("stage_seconds", "estimate_latency").observe(now - ev.trigger_arrival_s)
            self.metrics.estimate_lag_seconds.observe(max(0.0, now - (e.t_s + live.clock_offset_s)))
            return estimate_message(e, now - ev.trigger_arrival_s)
        if isinstance(ev, RejectedEvent):
            self.metrics.child("inputs_rejected", ev.input_kind).inc()
        elif isinstance(ev, MigratedEvent):
            self.registry.update_version_gauges()
            if ev.mode != "unchanged":
                self.models.count_session(live.core.engine, "migrated")
        return event_message(ev)

    # ------------------------------------------------------------ Session
    async def _first_message(self, requests: AsyncIterator[pb.ClientMessage], context: Context) -> pb.ClientMessage:
        """The stream's SessionConfig (within the limits of :class:`ConfigWaits`)."""
        try:
            first = await self._config_waits.first(requests, context.peer())
        except DecodeError as exc:
            raise _not_a_message(1, exc, "config") from None
        if first.WhichOneof("kind") != "config":
            raise ProtocolError(f"the first message must be a SessionConfig, got {first.WhichOneof('kind')}",
                                field="config")
        return first

    async def _read(
        self,
        requests: AsyncIterator[pb.ClientMessage],
        live: LiveSession,
        context: Context,
        recorder: SessionRecorder | None,
    ) -> None:
        try:
            await self._read_inputs(requests, live, context, recorder)
        except DecodeError as exc:
            live.fail(_not_a_message(live.messages_read + 1, exc, "message"))
        except Exception as exc:  # the reader must not die silently: the call ends with a status
            if not (context.cancelled() or context.done()):
                live.fail(exc)

    async def _read_inputs(
        self,
        requests: AsyncIterator[pb.ClientMessage],
        live: LiveSession,
        context: Context,
        recorder: SessionRecorder | None,
    ) -> None:
        index = 0
        async for msg in requests:
            index += 1
            received = decode(msg, index, time.monotonic(), self.limits)
            if recorder is not None and received.kind in INPUT_KINDS:
                # Every input as sent, rejected ones too: a replay rejects them the same way.
                recorder.input(received.kind, getattr(msg, received.kind), index=index)
            if not await live.submit(received):
                return  # its End (queued), or a config after the first message (fatal)
        # The request stream ended without End: a cancel (the session stays resumable)
        # or a half-close, which counts as End.
        await asyncio.sleep(_HALF_CLOSE_GRACE_S)
        if context.cancelled() or context.done():
            return
        await live.submit(end_of_stream(index, time.monotonic()))

    async def Session(  # noqa: N802 - gRPC method name
        self, request_iterator: AsyncIterable[pb.ClientMessage], context: Context
    ) -> AsyncIterator[pb.ServerMessage]:
        requests = aiter(request_iterator)
        if self.on_call is not None:
            self.on_call(context.peer())
        try:
            if self.registry.draining:
                raise DrainingError("the server is shutting down; connect to another instance")
            first = await self._first_message(requests, context)
            options = session_options(first.config, self.config, self.models,
                                      principal=principal_of(context, self.tokens))
            live = await self.registry.open(options, resolve_engine=self.models.resolve)
            recorder = None
            if first.config.record and self.config.record_dir is not None:
                recorder = await open_session_recorder(self.registry, self.config.record_dir, live, options,
                                                       first.config)
            live.resumed_from = b""  # recorded (or not to be): let it go
            self.models.count_session(live.opened_engine, "resumed" if live.resumed else options.assignment)
        except HelpcueError as exc:
            exc2 = InputError(exc.detail, field=client_field(exc.field)) if type(exc) is InputError else exc
            await self._fail(context, exc2)
            return
        except grpc.aio.AbortError:
            raise
        except Exception as exc:  # our bug: INTERNAL, logged with its traceback (never UNKNOWN)
            await self._fail(context, exc)
            return
        if recorder is not None:
            loop = asyncio.get_running_loop()

            def recording_stopped(reason: str) -> None:  # called on the recorder's thread
                loop.call_soon_threadsafe(live.emit, WarningEvent("recording_stopped", reason, 0.0, 1))

            recorder.on_stop = recording_stopped
        reader = asyncio.get_running_loop().create_task(
            self._read(requests, live, context, recorder), name=f"helpcue-read-{live.id}"
        )
        live.tasks.append(reader)
        outcome, resumable = "cancelled", True
        try:
            core = live.core
            # The version it opened on (a migration queued at a resume may already have run:
            # it is announced in its place, after this).
            engine = live.opened_engine
            rate = engine.params.fusion.rate_hz
            started = pb.ServerMessage(started=pb.SessionStarted(
                session_id=live.id, resume_token=live.token, bundle_name=engine.name,
                bundle_version=engine.version, fusion_rate_hz=rate, estimate_rate_hz=rate / core.decimation,
                window_len=engine.params.fusion.window_len, lateness_budget_s=core.lateness_budget_s,
                queue_policy=pb.QUEUE_POLICY_BACKPRESSURE if options.lossless else pb.QUEUE_POLICY_LIVE,
                resumed=live.resumed, resumed_after_time_s=live.resumed_after_s,
                max_frame_queue=self.config.max_frame_queue, max_audio_queue_s=self.config.max_audio_queue_s,
                idle_timeout_s=self.config.idle_timeout_s, audio_stall_s=options.audio_stall_s,
                max_queued_inputs=self.config.max_queued_inputs,
                max_gaze_samples_per_message=self.config.max_gaze_samples_per_message,
                max_pending_gaze_samples=self.config.max_pending_gaze_samples,
                max_pending_utterances=self.config.max_pending_utterances,
                resume_point=resume_point_message(live.resume_marks)))
            if recorder is not None:
                recorder.output(started)
            yield started
            while True:
                ev = await live.next_output()
                if isinstance(ev, FatalEvent):
                    outcome = "error"
                    self.registry.close(live, outcome=outcome, resumable=True)
                    await self._fail(context, InputError(ev.error.detail, field=client_field(ev.error.field))
                                     if type(ev.error) is InputError else ev.error)
                    return
                if isinstance(ev, EndedEvent):
                    outcome, resumable = ev.reason, False
                    ended = pb.ServerMessage(ended=pb.SessionEnded(
                        reason=END_REASONS[ev.reason], estimates_sent=live.estimates_sent,
                        frames_dropped=live.frames_dropped, late_utterances=core.session.state.late_utterances,
                        inputs_rejected=live.rejected, last_estimate_time_s=core.last_estimate_s))
                    if recorder is not None:
                        recorder.finish(after_index=live.messages_handled)  # when the client sent no End
                        recorder.output(ended)
                    yield ended
                    return
                if recorder is not None and isinstance(ev, MigratedEvent):
                    recorder.migration(ev.version, after_index=ev.after_index, boundary_time_s=ev.boundary_time_s)
                msg = self.to_proto(ev, live)
                if msg is not None:
                    kind = msg.WhichOneof("kind")
                    if recorder is not None and kind in OUTPUT_KINDS:
                        recorder.output(msg)
                    if kind == "estimate":
                        live.estimates_sent += 1
                        if self.registry.checkpoints is not None:  # a window boundary
                            self.registry.checkpoints.estimate(live, msg.estimate.time_s)
                    yield msg
        except grpc.aio.AbortError:
            raise
        except Exception as exc:  # our bug: INTERNAL, logged with its traceback (never UNKNOWN)
            outcome = "error"
            await self._fail(context, exc)
        finally:
            self.registry.close(live, outcome=outcome, resumable=resumable)
            if recorder is not None:
                # Joins the writer thread: off the event loop.
                await asyncio.get_running_loop().run_in_executor(None, recorder.close)

    # ------------------------------------------------------------ unary calls
    async def ScoreUtterance(  # noqa: N802
        self, request: pb.ScoreUtteranceRequest, context: Context
    ) -> pb.ScoreUtteranceResponse:
        try:
            if self.registry.draining:
                raise DrainingError("the server is shutting down")
            engine = self.engine(request.bundle_name, request.bundle_version, "")
            try:
                Utterance(0.0, 0.0, request.text)
            except InputError as exc:
                raise InputError(exc.detail, field="text") from None
            with self._unary.slot(context.peer()) as client:
                p = await self.registry.text.run(client, engine.score_texts, [request.text], job_class=OFFLINE)
        except HelpcueError as exc:
            await self._fail(context, exc)
        except grpc.aio.AbortError:
            raise
        except Exception as exc:  # our bug: INTERNAL, logged with its traceback (never UNKNOWN)
            await self._fail(context, exc)
        return pb.ScoreUtteranceResponse(p_help=float(p[0]), bundle_name=engine.name, bundle_version=engine.version)

    async def GetSessionState(  # noqa: N802
        self, request: pb.GetSessionStateRequest, context: Context
    ) -> pb.GetSessionStateResponse:
        try:
            with self._unary.slot(context.peer()):
                try:
                    st = await self.registry.state(principal_of(context, self.tokens), request.session_id,
                                                   request.resume_token)
                except InputError:
                    # The token is the capability; the same answer whether or not the id exists.
                    raise InputError(f"no session {request.session_id!r} with this resume token",
                                     field="resume_token") from None
        except HelpcueError as exc:
            await self._fail(context, exc)
        except grpc.aio.AbortError:
            raise
        except Exception as exc:  # our bug: INTERNAL, logged with its traceback (never UNKNOWN)
            await self._fail(context, exc)
        engine: NeedEngine = st["engine"]
        return pb.GetSessionStateResponse(
            session_id=request.session_id, attached=st["attached"], bundle_name=engine.name,
            bundle_version=engine.version, snapshot=st["snapshot"], last_estimate_time_s=st["last"],
            resumable_for_s=st["left"], snapshot_valid_for_s=self.config.snapshot_ttl_s)
