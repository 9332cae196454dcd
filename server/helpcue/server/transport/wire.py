"""The proto side of ``helpcue.v1.NeedService``: proto messages to engine inputs, engine
events to proto messages, and engine field names to the proto fields a client sent.

The wire format's one reader of a session's stream is :func:`decode`: a ``ClientMessage``
becomes, once and validated, a :class:`~helpcue.server.sessions.live.Received` (its queue item, or
its in-band rejections) that the servicer hands to the session
(:meth:`~helpcue.server.sessions.live.LiveSession.submit`); :mod:`helpcue.proto_inputs` converts the
proto values to the engine's types for it (and for MCAP replay).

Pure translation: the servicer (:mod:`helpcue.server.transport.servicer`) adds the metrics and
counts, and every rule (ordering, watermark, queues, limits) stays in the engine and
the session (:mod:`helpcue.server.sessions.live`, :mod:`helpcue.server.sessions.registry`).
"""

from __future__ import annotations

import math
import re
import secrets
from dataclasses import dataclass

from helpcue.audio.pcm import check_format
from helpcue.driver import ResumeMarks
from helpcue.errors import BackendError, HelpcueError, InputError, LimitError, ProtocolError
from helpcue.inputs import MAX_TIME_S, NeedEstimate
from helpcue.ops import GazeOp, Origin, RobotSpeechOp
from helpcue.perception import FrameGazeEvent, FrameInput
from helpcue.proto import helpcue_pb2 as pb
from helpcue.proto_inputs import CALIBRATION_MODES, gaze_sample_of, robot_speech_of, utterance_of
from helpcue.server.config import ServerConfig
from helpcue.server.models.registry import ModelRegistry
from helpcue.server.sessions.events import Event, MigratedEvent, RejectedEvent, TranscriptEvent, WarningEvent
from helpcue.server.sessions.live import MigrateRequest, Received, SessionOptions
from helpcue.server.sessions.queues import Item
from helpcue.server.status import code_number, status_for
from helpcue.vision.config import MAX_FOCAL_PX, MAX_PRINCIPAL_PX
from helpcue.vocabulary import MAX_SESSION_ENTRIES, Vocabulary
from helpcue.watermark import DEFAULT_AUDIO_STALL_S, MAX_AUDIO_STALL_S

__all__ = [
    "END_REASONS",
    "GAZE_SAMPLE_BYTES",
    "WireLimits",
    "client_field",
    "decode",
    "end_of_stream",
    "estimate_message",
    "event_message",
    "resume_point_message",
    "session_options",
]

#: What a gaze_sample message counts in a session's queued bytes (its largest size on the wire).
GAZE_SAMPLE_BYTES = 72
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
}
_DIRECTIONS = {
    "None": pb.GAZE_DIRECTION_NO_FACE, "Up": pb.GAZE_DIRECTION_UP, "UpRight": pb.GAZE_DIRECTION_UP_RIGHT,
    "Right": pb.GAZE_DIRECTION_RIGHT, "DownRight": pb.GAZE_DIRECTION_DOWN_RIGHT, "Down": pb.GAZE_DIRECTION_DOWN,
    "DownLeft": pb.GAZE_DIRECTION_DOWN_LEFT, "Left": pb.GAZE_DIRECTION_LEFT, "UpLeft": pb.GAZE_DIRECTION_UP_LEFT,
    "Center": pb.GAZE_DIRECTION_CENTER,
}
_CENTER_SOURCES = {"fixed": pb.CENTER_SOURCE_FIXED, "auto": pb.CENTER_SOURCE_AUTO,
                   "searching": pb.CENTER_SOURCE_SEARCHING}
_OUTPUTS = {pb.OUTPUT_KIND_NEED_ESTIMATE: "estimate", pb.OUTPUT_KIND_TRANSCRIPT: "transcript",
            pb.OUTPUT_KIND_FRAME_GAZE: "frame_gaze"}
_WARNINGS = {"frames_dropped": pb.WARNING_KIND_FRAMES_DROPPED, "late_utterance": pb.WARNING_KIND_LATE_UTTERANCE,
             "audio_stalled": pb.WARNING_KIND_AUDIO_STALLED, "recording_stopped": pb.WARNING_KIND_RECORDING_STOPPED,
             "checkpoints_stopped": pb.WARNING_KIND_CHECKPOINTS_STOPPED,
             "checkpoints_resumed": pb.WARNING_KIND_CHECKPOINTS_RESUMED}
#: How the encoded images begin (a frame whose bytes do not is rejected before decoding).
END_REASONS = {"client_end": pb.END_REASON_CLIENT_END, "server_draining": pb.END_REASON_SERVER_DRAINING}
_MODES = {"restored": pb.MIGRATION_MODE_STATE_RESTORED, "fresh": pb.MIGRATION_MODE_FRESH_WINDOW,
          "unchanged": pb.MIGRATION_MODE_UNCHANGED}


def client_field(name: str) -> str:
    """The proto field a client sent for an engine field name (a value inside a snapshot:
    ``config.resume_snapshot.<its path>``)."""
    if name == "snapshot" or name.startswith("snapshot."):
        return "config.resume_snapshot" + name[len("snapshot"):]
    return _FIELDS.get(name, name)


def session_options(c: pb.SessionConfig, config: ServerConfig, models: ModelRegistry, *,
                    principal: str = "anonymous") -> SessionOptions:
    """A validated :class:`SessionOptions` from a SessionConfig of ``principal``; errors
    name ``config.*``."""
    if c.session_id and not _SESSION_ID.match(c.session_id):
        raise InputError("expected 1-128 characters of [A-Za-z0-9._:-]", field="config.session_id")
    if c.resume_token and not c.session_id:
        raise InputError("a resume needs the session_id the token belongs to", field="config.session_id")
    # A snapshot names its session: the id is left empty for the registry to take it from there.
    session_id = c.session_id or ("" if c.resume_snapshot and not c.resume_token else secrets.token_hex(8))
    if c.resume_token or c.resume_snapshot:
        engine, assignment = models.resolve(c.bundle_name, c.bundle_version, "config."), "resumed"
    else:
        engine, assignment = models.assign(c.bundle_name, c.bundle_version, session_id, "config.")
    if c.record and config.record_dir is None:
        raise BackendError("this server records no sessions (start it with --record-dir)", field="config.record")
    outputs = set()
    for kind in c.outputs:
        if kind not in _OUTPUTS:
            raise InputError(f"unknown output kind {kind}", field="config.outputs")
        outputs.add(_OUTPUTS[kind])
    decimation = max(1, c.estimate_decimation)
    if decimation > config.max_estimate_decimation:
        raise InputError(f"expected at most {config.max_estimate_decimation}, got {decimation}",
                         field="config.estimate_decimation")
    budget = c.lateness_budget_s if c.HasField("lateness_budget_s") else config.lateness_budget_s
    if not (math.isfinite(budget) and 0.0 <= budget <= config.max_lateness_budget_s):
        raise InputError(f"expected seconds in [0, {config.max_lateness_budget_s:g}], got {budget}",
                         field="config.lateness_budget_s")
    if c.queue_policy not in (pb.QUEUE_POLICY_UNSPECIFIED, pb.QUEUE_POLICY_LIVE, pb.QUEUE_POLICY_BACKPRESSURE):
        raise InputError(f"unknown queue policy {c.queue_policy}", field="config.queue_policy")
    camera: list[float | None] = []
    for name in ("fx_px", "fy_px", "cx_px", "cy_px"):
        v = getattr(c.camera, name)
        lo, hi = (1.0, MAX_FOCAL_PX) if name[0] == "f" else (0.0, MAX_PRINCIPAL_PX)
        if not (v == 0.0 or lo <= v <= hi):  # NaN fails both
            raise InputError(f"expected pixels in [{lo:g}, {hi:g}] (0 = unset), got {v:g}",
                             field=f"config.camera.{name}")
        camera.append(v or None)
    for name in ("center_offset_x_rad", "center_offset_y_rad"):
        v = getattr(c.calibration, name)
        if not (math.isfinite(v) and abs(v) <= 1.0):
            raise InputError(f"expected radians in [-1, 1], got {v}", field=f"config.calibration.{name}")
    if c.calibration.mode not in CALIBRATION_MODES:
        raise InputError(f"unknown calibration mode {c.calibration.mode}", field="config.calibration.mode")
    start_s = c.start_s if c.HasField("start_s") else 0.0
    if not (math.isfinite(start_s) and 0.0 <= start_s <= MAX_TIME_S):
        raise InputError(f"expected seconds in [0, {MAX_TIME_S:.0f}], got {start_s}", field="config.start_s")
    words = Vocabulary.of(c.vocabulary, field="config.vocabulary", max_entries=MAX_SESSION_ENTRIES)
    stall = c.audio_stall_s if c.HasField("audio_stall_s") else DEFAULT_AUDIO_STALL_S
    if not (math.isfinite(stall) and 0.0 <= stall <= MAX_AUDIO_STALL_S):
        raise InputError(f"expected seconds in [0, {MAX_AUDIO_STALL_S:g}], got {stall}", field="config.audio_stall_s")
    return SessionOptions(
        session_id=session_id,
        engine=engine,
        explicit_version=c.bundle_version != 0,
        assignment=assignment,
        start_s=start_s,
        center_offset_x_rad=c.calibration.center_offset_x_rad,
        center_offset_y_rad=c.calibration.center_offset_y_rad,
        calibration=CALIBRATION_MODES[c.calibration.mode],
        outputs=frozenset(outputs or {"estimate", "transcript"}),
        decimation=decimation,
        lateness_budget_s=budget,
        audio_stall_s=stall,
        lossless=c.queue_policy == pb.QUEUE_POLICY_BACKPRESSURE,
        camera=(camera[0], camera[1], camera[2], camera[3]),
        vocabulary=words.merged(engine.vocabulary),
        resume_token=c.resume_token,
        resume_snapshot=bytes(c.resume_snapshot),
        principal=principal,
    )


@dataclass(frozen=True, kw_only=True)
class WireLimits:
    """The limits :func:`decode` checks on one message (the :class:`ServerConfig` fields of
    the same names)."""

    max_gaze_samples_per_message: int
    max_audio_chunk_s: float

    @classmethod
    def of(cls, config: ServerConfig) -> WireLimits:
        return cls(max_gaze_samples_per_message=config.max_gaze_samples_per_message,
                   max_audio_chunk_s=config.max_audio_chunk_s)


def decode(msg: pb.ClientMessage, index: int, now: float, limits: WireLimits) -> Received:
    """Message ``index`` of a session's stream (read at ``now``), decoded and validated
    once: its queue item (engine types validate the values), or the in-band rejections
    of what is wrong with it. A ``config`` after the first message is fatal
    (FAILED_PRECONDITION on ``config``); ``end`` is the item that finishes the session."""
    kind = msg.WhichOneof("kind") or ""
    if kind == "end":
        return end_of_stream(index, now)
    if kind == "config":
        return Received(kind, index, now, fatal=ProtocolError("a session takes one SessionConfig, as its first "
                                                              "message", field="config"))
    if kind == "migrate":
        return Received(kind, index, now, item=Item("migrate", MigrateRequest(msg.migrate.bundle_version), now, index))
    rejections: list[RejectedEvent] = []  # a gaze_samples message's bad samples (the others go on)
    try:
        item = _input_item(msg, kind, index, now, limits, rejections)
    except HelpcueError as exc:
        item = None
        rejections.append(RejectedEvent(code_number(status_for(exc)), exc.field, exc.detail, kind, index))
    return Received(kind, index, now, tuple(rejections), item)


def end_of_stream(index: int, now: float) -> Received:
    """The end of a session's inputs after message ``index`` (its ``End``, or a half-close)."""
    return Received("end", index, now, item=Item("end", None, now, index))


def _input_item(msg: pb.ClientMessage, kind: str, index: int, now: float, limits: WireLimits,
                rejections: list[RejectedEvent]) -> Item | None:
    """An input message as a queue item, its values converted to the engine's types
    (:mod:`helpcue.proto_inputs`, whose checks raise InputError; renamed here to the
    proto's fields). A ``gaze_samples`` message's bad samples are added to ``rejections``
    and its good ones make the item (None: none was good); too many samples, or an audio
    chunk longer than ``max_audio_chunk_s``, is a LimitError.

    One function for every kind, so that a message is converted in one pass: the
    conversions of :mod:`helpcue.proto_inputs` are called from here only."""
    try:
        if kind == "gaze_sample":  # the most frequent input first
            op = GazeOp(gaze_sample_of(msg.gaze_sample), kind, Origin(now, index, kind))
            return Item("gaze", op, now, index, size_bytes=GAZE_SAMPLE_BYTES)
        if kind == "gaze_samples":
            samples = msg.gaze_samples.samples
            most = limits.max_gaze_samples_per_message
            if len(samples) > most:
                raise LimitError(f"max_gaze_samples_per_message: {len(samples)} samples in one message, at most "
                                 f"{most}; send them in several", field="gaze_samples.samples")
            ops = []
            for k, g in enumerate(samples):
                path = f"gaze_samples.samples[{k}]"
                try:
                    ops.append(GazeOp(gaze_sample_of(g), path, Origin(now, index, kind)))
                except InputError as exc:
                    rejections.append(RejectedEvent(
                        code_number(status_for(exc)), _FIELDS.get(exc.field, exc.field).replace("gaze_sample", path, 1),
                        exc.detail, kind, index))
            return Item(kind, tuple(ops), now, index, weight=len(ops), size_bytes=msg.ByteSize()) if ops else None
        if kind == "utterance":
            return Item(kind, utterance_of(msg.utterance), now, index, size_bytes=msg.ByteSize())
        if kind == "robot_speech":
            return Item(kind, RobotSpeechOp(robot_speech_of(msg.robot_speech), Origin(now, index, kind)), now, index,
                        size_bytes=msg.ByteSize())
        if kind == "video_frame":
            f = msg.video_frame
            if not (math.isfinite(f.capture_time_s) and f.capture_time_s >= 0):
                raise InputError(f"expected seconds >= 0, got {f.capture_time_s}",
                                 field="video_frame.capture_time_s")
            payload = FrameInput(f.capture_time_s, f.encoding, f.data, f.width_px, f.height_px)
            return Item(kind, payload, now, index, size_bytes=msg.ByteSize())
        if kind == "audio_chunk":
            a = msg.audio_chunk
            if not (math.isfinite(a.capture_time_s) and a.capture_time_s >= 0):
                raise InputError(f"expected seconds >= 0, got {a.capture_time_s}",
                                 field="audio_chunk.capture_time_s")
            try:
                check_format(a.sample_rate_hz, a.channels)
            except InputError as exc:
                raise InputError(exc.detail, field=f"audio_chunk.{exc.field}") from None
            seconds = len(a.pcm16) / (2.0 * a.channels * a.sample_rate_hz)
            if seconds > limits.max_audio_chunk_s:
                raise LimitError(f"a chunk of {seconds:.2f} s of audio; at most max_audio_chunk_s="
                                 f"{limits.max_audio_chunk_s:g} s per chunk (send audio as it is captured, in short "
                                 "chunks)", field="audio_chunk.pcm16")
            payload4 = (a.capture_time_s, a.sample_rate_hz, a.channels, a.pcm16)
            return Item(kind, payload4, now, index, audio_s=seconds, size_bytes=msg.ByteSize())
    except InputError as exc:
        raise InputError(exc.detail, field=_FIELDS.get(exc.field, exc.field)) from None
    raise InputError("empty message: set one field of the 'kind' oneof", field="kind")


def estimate_message(e: NeedEstimate, server_latency_s: float) -> pb.ServerMessage:
    """A need estimate as sent to the client."""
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
        server_latency_s=server_latency_s,
        center=pb.Center(source=_CENTER_SOURCES.get(e.center_source, pb.CENTER_SOURCE_UNSPECIFIED),
                         x_rad=e.center_x_rad, y_rad=e.center_y_rad),
    )
    if e.levels:
        lv = e.levels
        est.levels.CopyFrom(pb.NeedLevels(flow=lv.get("flow", 0.0), level_0=lv.get("0", 0.0),
                                          level_1=lv.get("1", 0.0), level_2=lv.get("2", 0.0),
                                          level_3=lv.get("3", 0.0)))
    return pb.ServerMessage(estimate=est)


def event_message(ev: Event) -> pb.ServerMessage | None:
    """Any other event as sent to the client (None: the event has no message)."""
    if isinstance(ev, TranscriptEvent):
        source = pb.TRANSCRIPT_SOURCE_SERVER_ASR if ev.server_asr else pb.TRANSCRIPT_SOURCE_CLIENT
        u = ev.utterance
        return pb.ServerMessage(transcript=pb.Transcript(start_s=u.start_s, end_s=u.end_s, text=u.text,
                                                         p_help=ev.p_help, source=source))
    if isinstance(ev, WarningEvent):
        return pb.ServerMessage(warning=pb.Warning(kind=_WARNINGS[ev.kind], message=ev.message,
                                                   time_s=ev.time_s, count=ev.count))
    if isinstance(ev, RejectedEvent):
        return pb.ServerMessage(input_rejected=pb.InputRejected(
            status_code=ev.status_code, field=client_field(ev.field), message=ev.message, input_kind=ev.input_kind,
            message_index=max(0, ev.message_index)))
    if isinstance(ev, MigratedEvent):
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


def resume_point_message(marks: tuple[float | None, ResumeMarks] | None) -> pb.ResumePoint | None:
    """``SessionStarted.resume_point`` of a resumed session (None for a new one): the
    newest gaze time and the :class:`~helpcue.driver.ResumeMarks` of its restored state."""
    if marks is None:
        return None
    gaze_t, m = marks
    point = pb.ResumePoint(migrations=m.migrations)
    for name, value in (("gaze_time_s", gaze_t), ("audio_time_s", m.audio_settled_s),
                        ("utterance_time_s", m.utterance_s), ("robot_speech_time_s", m.robot_speech_s)):
        if value is not None:
            setattr(point, name, value)
    return point
