"""``helpcue.v1.NeedService``: translation between the protos and the engine, nothing more.

Every rule (ordering, watermark, queues, limits) lives in the engine or in
:mod:`helpcue.server.sessions`; this module turns proto messages into engine inputs
(:mod:`helpcue.inputs` types validate them) and engine events into proto messages, and
maps errors to statuses through :mod:`helpcue.server.status`. Which version a new
session gets (default, canary, or the one it names) is the model registry's rule
(:meth:`~helpcue.server.registry.ModelRegistry.assign`); a ``migrate`` message becomes an
engine op (:mod:`helpcue.server.migration`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import re
import secrets
import time
from collections.abc import AsyncIterable, AsyncIterator
from typing import TYPE_CHECKING, Any

import grpc

from helpcue.engine import NeedEngine
from helpcue.errors import BackendError, HelpcueError, InputError, LimitError, ProtocolError
from helpcue.inputs import MAX_TIME_S, GazeSample, RobotSpeech, Utterance
from helpcue.proto import helpcue_pb2 as pb
from helpcue.proto import helpcue_pb2_grpc as pb_grpc
from helpcue.recorder import INPUT_KINDS, OUTPUT_KINDS, SessionRecorder
from helpcue.server.backends import FrameInput
from helpcue.server.batcher import MigrateTarget
from helpcue.server.config import ServerConfig
from helpcue.server.events import (
    EndedEvent,
    EstimateEvent,
    Event,
    FatalEvent,
    FrameGazeEvent,
    MigratedEvent,
    RejectedEvent,
    TranscriptEvent,
    WarningEvent,
)
from helpcue.server.metrics import Metrics
from helpcue.server.queues import Item
from helpcue.server.registry import ModelRegistry
from helpcue.server.sessions import LiveSession, SessionOptions, SessionRegistry
from helpcue.server.status import DrainingError, abort, code_number, status_for

__all__ = ["NeedServicer"]

logger = logging.getLogger(__name__)

if TYPE_CHECKING:
    Context = grpc.aio.ServicerContext[Any, Any]
else:
    Context = grpc.aio.ServicerContext

#: How long a stream that ended without End is watched for a cancel before it counts as End.
_HALF_CLOSE_GRACE_S = 0.05
_SESSION_ID = re.compile(r"^[A-Za-z0-9._:-]{1,128}$")
#: Engine field names → the proto fields a client sent.
_FIELDS = {
    "gaze.t_s": "gaze_sample.capture_time_s",
    "utterance.start_s": "utterance.start_s",
    "session.start_s": "config.start_s",
    "gaze.gaze_angle_x": "gaze_sample.gaze_angle_x_rad",
    "gaze.gaze_angle_y": "gaze_sample.gaze_angle_y_rad",
    "gaze.pose_rx": "gaze_sample.pose_rx_rad",
    "gaze.pose_ry": "gaze_sample.pose_ry_rad",
    "gaze.pose_rz": "gaze_sample.pose_rz_rad",
    "gaze.confidence": "gaze_sample.confidence",
    "calibration.center_offset_x_rad": "config.calibration.center_offset_x_rad",
    "calibration.center_offset_y_rad": "config.calibration.center_offset_y_rad",
    "snapshot": "config.resume_snapshot",
    "snapshot.format": "config.resume_snapshot",
    "snapshot.bundle": "config.resume_snapshot",
}
_DIRECTIONS = {
    "None": pb.GAZE_DIRECTION_NO_FACE, "Up": pb.GAZE_DIRECTION_UP, "UpRight": pb.GAZE_DIRECTION_UP_RIGHT,
    "Right": pb.GAZE_DIRECTION_RIGHT, "DownRight": pb.GAZE_DIRECTION_DOWN_RIGHT, "Down": pb.GAZE_DIRECTION_DOWN,
    "DownLeft": pb.GAZE_DIRECTION_DOWN_LEFT, "Left": pb.GAZE_DIRECTION_LEFT, "UpLeft": pb.GAZE_DIRECTION_UP_LEFT,
    "Center": pb.GAZE_DIRECTION_CENTER,
}
_OUTPUTS = {pb.OUTPUT_KIND_NEED_ESTIMATE: "estimate", pb.OUTPUT_KIND_TRANSCRIPT: "transcript",
            pb.OUTPUT_KIND_FRAME_GAZE: "frame_gaze"}
_WARNINGS = {"frames_dropped": pb.WARNING_KIND_FRAMES_DROPPED, "late_utterance": pb.WARNING_KIND_LATE_UTTERANCE}
_ENDS = {"client_end": pb.END_REASON_CLIENT_END, "server_draining": pb.END_REASON_SERVER_DRAINING}
_MODES = {"restored": pb.MIGRATION_MODE_STATE_RESTORED, "fresh": pb.MIGRATION_MODE_FRESH_WINDOW,
          "unchanged": pb.MIGRATION_MODE_UNCHANGED}


def _field(name: str) -> str:
    return _FIELDS.get(name, name)


class NeedServicer(pb_grpc.NeedServiceServicer):
    def __init__(self, config: ServerConfig, registry: SessionRegistry, metrics: Metrics,
                 models: ModelRegistry) -> None:
        self.config = config
        self.registry = registry
        self.metrics = metrics
        self.models = models
        self.engines = models.engines

    # ------------------------------------------------------------ helpers
    def engine(self, name: str, version: int, field: str) -> NeedEngine:
        """A loaded engine: ``version`` 0 is the bundle's default (never the canary)."""
        return self.models.resolve(name, version, field)

    async def _fail(self, context: Context, exc: BaseException) -> None:
        self.metrics.errors.labels(status_for(exc).name).inc()
        await abort(context, exc)

    def options(self, c: pb.SessionConfig) -> SessionOptions:
        """A validated :class:`SessionOptions` from ``config``; errors name ``config.*``."""
        if c.session_id and not _SESSION_ID.match(c.session_id):
            raise InputError("expected 1-128 characters of [A-Za-z0-9._:-]", field="config.session_id")
        if c.resume_token and not c.session_id:
            raise InputError("a resume needs the session_id the token belongs to", field="config.session_id")
        session_id = c.session_id or secrets.token_hex(8)
        if c.resume_token or c.resume_snapshot:
            engine, assignment = self.engine(c.bundle_name, c.bundle_version, "config."), "resumed"
        else:
            engine, assignment = self.models.assign(c.bundle_name, c.bundle_version, session_id, "config.")
        if c.record and self.config.record_dir is None:
            raise BackendError("this server records no sessions (start it with --record-dir)", field="config.record")
        outputs = set()
        for kind in c.outputs:
            if kind not in _OUTPUTS:
                raise InputError(f"unknown output kind {kind}", field="config.outputs")
            outputs.add(_OUTPUTS[kind])
        decimation = max(1, c.estimate_decimation)
        if decimation > self.config.max_estimate_decimation:
            raise InputError(f"expected at most {self.config.max_estimate_decimation}, got {decimation}",
                             field="config.estimate_decimation")
        budget = c.lateness_budget_s if c.HasField("lateness_budget_s") else self.config.lateness_budget_s
        if not (math.isfinite(budget) and 0.0 <= budget <= self.config.max_lateness_budget_s):
            raise InputError(f"expected seconds in [0, {self.config.max_lateness_budget_s:g}], got {budget}",
                             field="config.lateness_budget_s")
        if c.queue_policy not in (pb.QUEUE_POLICY_UNSPECIFIED, pb.QUEUE_POLICY_LIVE, pb.QUEUE_POLICY_BACKPRESSURE):
            raise InputError(f"unknown queue policy {c.queue_policy}", field="config.queue_policy")
        camera: list[float | None] = []
        for name in ("fx_px", "fy_px", "cx_px", "cy_px"):
            v = getattr(c.camera, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise InputError(f"expected positive pixels (0 = unset), got {v}", field=f"config.camera.{name}")
            camera.append(v or None)
        for name in ("center_offset_x_rad", "center_offset_y_rad"):
            v = getattr(c.calibration, name)
            if not (math.isfinite(v) and abs(v) <= 1.0):
                raise InputError(f"expected radians in [-1, 1], got {v}", field=f"config.calibration.{name}")
        start_s = c.start_s if c.HasField("start_s") else 0.0
        if not (math.isfinite(start_s) and 0.0 <= start_s <= MAX_TIME_S):
            raise InputError(f"expected seconds in [0, {MAX_TIME_S:.0f}], got {start_s}", field="config.start_s")
        return SessionOptions(
            session_id=session_id,
            engine=engine,
            explicit_version=c.bundle_version != 0,
            assignment=assignment,
            start_s=start_s,
            center_offset_x_rad=c.calibration.center_offset_x_rad,
            center_offset_y_rad=c.calibration.center_offset_y_rad,
            outputs=frozenset(outputs or {"estimate", "transcript"}),
            decimation=decimation,
            lateness_budget_s=budget,
            lossless=c.queue_policy == pb.QUEUE_POLICY_BACKPRESSURE,
            camera=(camera[0], camera[1], camera[2], camera[3]),
            resume_token=c.resume_token,
            resume_snapshot=bytes(c.resume_snapshot),
        )

    @staticmethod
    def gaze(g: pb.GazeSample, index: int, now: float) -> Item:
        try:
            sample = GazeSample(
                t_s=g.capture_time_s, gaze_angle_x=g.gaze_angle_x_rad, gaze_angle_y=g.gaze_angle_y_rad,
                pose_rx=g.pose_rx_rad, pose_ry=g.pose_ry_rad, pose_rz=g.pose_rz_rad,
                confidence=g.confidence if g.HasField("confidence") else 1.0,
                face=g.success if g.HasField("success") else True,
            )
        except InputError as exc:
            raise InputError(exc.detail, field=_field(exc.field)) from None
        return Item("gaze", sample, now, index)

    @staticmethod
    def item(msg: pb.ClientMessage, index: int) -> Item:
        """One input message as a queue item (engine types validate the values)."""
        kind = msg.WhichOneof("kind")
        now = time.monotonic()
        try:
            if kind == "gaze_sample":
                return NeedServicer.gaze(msg.gaze_sample, index, now)
            if kind == "utterance":
                u = msg.utterance
                return Item("utterance", Utterance(u.start_s, u.end_s, u.text), now, index)
            if kind == "robot_speech":
                r = msg.robot_speech
                return Item("robot_speech", RobotSpeech(r.start_s, r.end_s), now, index)
            if kind == "video_frame":
                f = msg.video_frame
                if not (math.isfinite(f.capture_time_s) and f.capture_time_s >= 0):
                    raise InputError(f"expected seconds >= 0, got {f.capture_time_s}",
                                     field="video_frame.capture_time_s")
                payload = FrameInput(f.capture_time_s, f.encoding, f.data, f.width_px, f.height_px)
                return Item("video_frame", payload, now, index)
            if kind == "audio_chunk":
                a = msg.audio_chunk
                if not (math.isfinite(a.capture_time_s) and a.capture_time_s >= 0):
                    raise InputError(f"expected seconds >= 0, got {a.capture_time_s}",
                                     field="audio_chunk.capture_time_s")
                if a.sample_rate_hz <= 0 or a.channels <= 0:
                    raise InputError("expected sample_rate_hz > 0 and channels > 0", field="audio_chunk.sample_rate_hz")
                seconds = len(a.pcm16) / (2.0 * a.channels * a.sample_rate_hz)
                payload4 = (a.capture_time_s, a.sample_rate_hz, a.channels, a.pcm16)
                return Item("audio_chunk", payload4, now, index, audio_s=seconds)
        except InputError as exc:
            raise InputError(exc.detail, field=_field(exc.field)) from None
        if kind is None:
            raise InputError("empty message: set one field of the 'kind' oneof", field="kind")
        raise ProtocolError(f"{kind} is only valid as the first message", field=kind)  # config

    def to_proto(self, ev: Event, live: LiveSession) -> pb.ServerMessage | None:
        if isinstance(ev, EstimateEvent):
            e = ev.estimate
            now = time.monotonic()
            if live.clock_offset_s is None:
                live.clock_offset_s = ev.trigger_arrival_s - e.t_s
            self.metrics.estimates.inc()
            self.models.count_estimate(e.bundle, e.bundle_version)
            self.metrics.child("stage_seconds", "estimate_latency").observe(now - ev.trigger_arrival_s)
            self.metrics.estimate_lag_seconds.observe(max(0.0, now - (e.t_s + live.clock_offset_s)))
            a = e.attribution
            est = pb.NeedEstimate(
                time_s=e.t_s, p_need=e.p_need, needs_help=e.needs_help, mutual_gaze=e.mutual_gaze,
                confirmatory_gaze=e.confirmatory_gaze, language=e.language,
                gaze_direction=_DIRECTIONS.get(e.gaze_direction, pb.GAZE_DIRECTION_UNSPECIFIED),
                last_utterance=e.last_utterance,
                attribution=pb.Attribution(mutual_gaze=a.get("mutual_gaze", 0.0),
                                           confirmatory_gaze=a.get("confirmatory_gaze", 0.0),
                                           language=a.get("language", 0.0)),
                bundle_name=e.bundle, bundle_version=e.bundle_version,
                server_latency_s=now - ev.trigger_arrival_s,
            )
            if e.levels:
                lv = e.levels
                est.levels.CopyFrom(pb.NeedLevels(flow=lv.get("flow", 0.0), level_0=lv.get("0", 0.0),
                                                  level_1=lv.get("1", 0.0), level_2=lv.get("2", 0.0),
                                                  level_3=lv.get("3", 0.0)))
            return pb.ServerMessage(estimate=est)
        if isinstance(ev, TranscriptEvent):
            source = pb.TRANSCRIPT_SOURCE_SERVER_ASR if ev.server_asr else pb.TRANSCRIPT_SOURCE_CLIENT
            u = ev.utterance
            return pb.ServerMessage(transcript=pb.Transcript(start_s=u.start_s, end_s=u.end_s, text=u.text,
                                                             p_help=ev.p_help, source=source))
        if isinstance(ev, WarningEvent):
            return pb.ServerMessage(warning=pb.Warning(kind=_WARNINGS[ev.kind], message=ev.message,
                                                       time_s=ev.time_s, count=ev.count))
        if isinstance(ev, RejectedEvent):
            self.metrics.child("inputs_rejected", ev.input_kind).inc()
            return pb.ServerMessage(input_rejected=pb.InputRejected(
                status_code=ev.status_code, field=_field(ev.field), message=ev.message, input_kind=ev.input_kind,
                message_index=max(0, ev.message_index)))
        if isinstance(ev, MigratedEvent):
            self.registry.update_version_gauges()
            if ev.mode != "unchanged":
                self.models.count_session(live.core.engine, "migrated")
            return pb.ServerMessage(migrated=pb.SessionMigrated(
                from_bundle_name=ev.from_bundle, from_bundle_version=ev.from_version, bundle_name=ev.bundle,
                bundle_version=ev.version, mode=_MODES[ev.mode], boundary_time_s=ev.boundary_time_s,
                message=ev.reason, fusion_rate_hz=ev.fusion_rate_hz, window_len=ev.window_len))
        if isinstance(ev, FrameGazeEvent):
            return pb.ServerMessage(frame_gaze=pb.FrameGaze(
                capture_time_s=ev.capture_time_s, face_found=ev.face_found, gaze_angle_x_rad=ev.gaze_angle_x_rad,
                gaze_angle_y_rad=ev.gaze_angle_y_rad, pose_rx_rad=ev.pose_rx_rad, pose_ry_rad=ev.pose_ry_rad,
                pose_rz_rad=ev.pose_rz_rad, confidence=ev.confidence))
        return None

    # ------------------------------------------------------------ Session
    async def _read(
        self,
        requests: AsyncIterator[pb.ClientMessage],
        live: LiveSession,
        context: Context,
        recorder: SessionRecorder | None,
    ) -> None:
        index = 0
        reg = self.registry
        ended = False
        async for msg in requests:
            index += 1
            kind = msg.WhichOneof("kind")
            if recorder is not None and kind in INPUT_KINDS:
                # Every input as sent, rejected ones too: a replay rejects them the same way.
                recorder.input(kind, getattr(msg, kind), index=index)
            if kind == "gaze_sample":  # the most frequent input first
                try:
                    item = self.gaze(msg.gaze_sample, index, time.monotonic())
                except InputError as exc:
                    live.emit(RejectedEvent(code_number(status_for(exc)), exc.field, exc.detail, kind, index))
                    continue
                await reg.submit(live, item)
                continue
            if kind == "end":
                ended = True
                break
            if kind == "config":
                live.fail(ProtocolError("a session takes one SessionConfig, as its first message", field="config"))
                return
            if kind == "migrate":
                try:
                    target = self.engine(live.core.engine.name, msg.migrate.bundle_version, "migrate.")
                except InputError as exc:
                    live.emit(RejectedEvent(code_number(status_for(exc)), exc.field, exc.detail, "migrate", index))
                    continue
                opts = live.options
                payload = MigrateTarget(target, "requested by the client", opts.center_offset_x_rad,
                                        opts.center_offset_y_rad)
                await reg.submit(live, Item("migrate", payload, time.monotonic(), index))
                continue
            if kind == "gaze_samples":
                now = time.monotonic()
                for k, g in enumerate(msg.gaze_samples.samples):
                    try:
                        item = self.gaze(g, index, now)
                    except InputError as exc:
                        field = exc.field.replace("gaze_sample.", f"gaze_samples.samples[{k}].")
                        live.emit(RejectedEvent(code_number(status_for(exc)), field, exc.detail, "gaze_samples",
                                                index))
                        continue
                    await reg.submit(live, item)
                continue
            try:
                item = self.item(msg, index)
            except HelpcueError as exc:
                live.emit(RejectedEvent(code_number(status_for(exc)), exc.field, exc.detail, kind or "", index))
                continue
            await reg.submit(live, item)
        if not ended:
            # The request stream ended without End: a cancel (the session stays resumable)
            # or a half-close, which counts as End.
            await asyncio.sleep(_HALF_CLOSE_GRACE_S)
            if context.cancelled() or context.done():
                return
        await reg.submit(live, Item("end", None, time.monotonic(), index))

    async def Session(  # noqa: N802 - gRPC method name
        self, request_iterator: AsyncIterable[pb.ClientMessage], context: Context
    ) -> AsyncIterator[pb.ServerMessage]:
        requests = aiter(request_iterator)
        try:
            if self.registry.draining:
                raise DrainingError("the server is shutting down; connect to another instance")
            try:
                first = await asyncio.wait_for(anext(requests), self.config.first_message_timeout_s)
            except StopAsyncIteration:
                raise ProtocolError("the stream ended before its SessionConfig", field="config") from None
            except TimeoutError:
                raise LimitError(f"no SessionConfig within {self.config.first_message_timeout_s:g} s",
                                 field="first_message_timeout_s") from None
            if first.WhichOneof("kind") != "config":
                raise ProtocolError(f"the first message must be a SessionConfig, got {first.WhichOneof('kind')}",
                                    field="config")
            options = self.options(first.config)
            live = await self.registry.open(options)
            self.models.count_session(live.core.engine, "resumed" if live.resumed else options.assignment)
        except HelpcueError as exc:
            exc2 = InputError(exc.detail, field=_field(exc.field)) if type(exc) is InputError else exc
            await self._fail(context, exc2)
            return
        recorder = None
        if first.config.record and self.config.record_dir is not None:
            recorder = SessionRecorder(self.config.record_dir, live.id, first.config)
        reader = asyncio.get_running_loop().create_task(
            self._read(requests, live, context, recorder), name=f"helpcue-read-{live.id}"
        )
        live.tasks.append(reader)
        outcome, resumable = "cancelled", True
        try:
            core = live.core
            rate = core.rate_hz
            started = pb.ServerMessage(started=pb.SessionStarted(
                session_id=live.id, resume_token=live.token, bundle_name=core.engine.name,
                bundle_version=core.engine.version, fusion_rate_hz=rate, estimate_rate_hz=rate / core.decimation,
                window_len=core.engine.params.fusion.window_len, lateness_budget_s=core.lateness_budget_s,
                queue_policy=pb.QUEUE_POLICY_BACKPRESSURE if options.lossless else pb.QUEUE_POLICY_LIVE,
                resumed=live.resumed, resumed_after_time_s=live.resumed_after_s,
                max_frame_queue=self.config.max_frame_queue, max_audio_queue_s=self.config.max_audio_queue_s,
                idle_timeout_s=self.config.idle_timeout_s))
            if recorder is not None:
                recorder.output(started)
            yield started
            while True:
                ev = await live.out.get()
                if isinstance(ev, FatalEvent):
                    outcome = "error"
                    self.registry.close(live, outcome=outcome, resumable=True)
                    await self._fail(context, InputError(ev.error.detail, field=_field(ev.error.field))
                                     if type(ev.error) is InputError else ev.error)
                    return
                if isinstance(ev, EndedEvent):
                    outcome, resumable = ev.reason, False
                    ended = pb.ServerMessage(ended=pb.SessionEnded(
                        reason=_ENDS[ev.reason], estimates_sent=core.estimates_sent,
                        frames_dropped=live.frames_dropped, late_utterances=core.session.state.late_utterances,
                        inputs_rejected=live.rejected, last_estimate_time_s=core.last_estimate_s))
                    if recorder is not None:
                        recorder.output(ended)
                    yield ended
                    return
                msg = self.to_proto(ev, live)
                if msg is not None:
                    if recorder is not None and msg.WhichOneof("kind") in OUTPUT_KINDS:
                        recorder.output(msg)
                    yield msg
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
            loop = asyncio.get_running_loop()
            p = await loop.run_in_executor(self.registry.engine_pool, engine.score_texts, [request.text])
        except HelpcueError as exc:
            await self._fail(context, exc)
        return pb.ScoreUtteranceResponse(p_help=float(p[0]), bundle_name=engine.name, bundle_version=engine.version)

    async def GetSessionState(  # noqa: N802
        self, request: pb.GetSessionStateRequest, context: Context
    ) -> pb.GetSessionStateResponse:
        try:
            st = await self.registry.state(request.session_id, request.resume_token)
        except HelpcueError as exc:
            await self._fail(context, exc)
        engine: NeedEngine = st["engine"]
        return pb.GetSessionStateResponse(
            session_id=request.session_id, attached=st["attached"], bundle_name=engine.name,
            bundle_version=engine.version, snapshot=st["snapshot"], last_estimate_time_s=st["last"],
            resumable_for_s=st["left"])
