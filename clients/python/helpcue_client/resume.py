"""The rules of ``session_with_resume``, without I/O: one :class:`ResumeState` serves the
blocking :class:`~helpcue_client.Client` and the asyncio
:class:`~helpcue_client.AsyncClient` (each does its own waiting, sleeping and calls).

A session's streams, in order: the first sends the config as given; after
``SessionStarted`` every later stream's first message is that config with the session's
id and resume token. Every input pulled from the caller's iterable is kept
(:attr:`ResumeState.sent`) until the session ends. A resumed stream holds its inputs
until its own ``SessionStarted`` and then resends what the server's restored state lacks
(:class:`ResendPoint`), then goes on with new inputs; ``End`` goes last,
once the caller's inputs are exhausted, never before. A resumed stream with no
``SessionStarted`` within :data:`STARTED_TIMEOUT_S` (``started_timeout_s``) is cancelled,
not ended, and the call raises :class:`ResumeTimeoutError`: the server keeps the session
for its idle timeout, but a server that did resume it gave it a new resume token the
client never received.

What is resent: with the server's ``SessionStarted.resume_point``, each stream after its
own point — gaze samples and frames after ``gaze_time_s`` (a ``gaze_samples`` message cut
to its later samples), audio chunks that end after ``audio_time_s``, utterances and robot
speech ending after theirs, and the ``migrate`` requests after the first ``migrations`` —
so no stream is cut short by another's newer time, and a migration the server had not
applied is made again in its place. From a server without it, every input after
``resumed_after_time_s`` (``migrate`` requests are then not resent). Estimates the
restored session makes again for ticks already received (a resume from a checkpoint
older than the break) are not yielded twice (:meth:`ResumeState.fresh`).

A stream that breaks is resumed when it broke (:func:`is_broken_stream`: UNAVAILABLE,
or grpc's own INTERNAL for a write on a dropped connection, never a server's refusal), a
``SessionStarted`` has been seen on some stream (a session to resume exists), and fewer
than ``max_attempts`` streams have been opened; the ``n``-th retry waits ``n ×
backoff_s`` before it reconnects. The errors, and which status is a broken stream, are
:mod:`helpcue_client.errors`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import grpc

from helpcue_client.errors import LOCAL_WRITE_FAILURE, RETRYABLE, ResumeTimeoutError, is_broken_stream
from helpcue_client.messages import input_time
from helpcue_client.proto import helpcue_pb2 as pb

__all__ = ["LOCAL_WRITE_FAILURE", "RETRYABLE", "STARTED_TIMEOUT_S", "ResendPoint", "ResumeState",
           "ResumeTimeoutError", "is_broken_stream"]

#: How long a resumed stream waits for its ``SessionStarted`` before it is cancelled (s).
STARTED_TIMEOUT_S = 60.0


@dataclass(frozen=True, slots=True)
class ResendPoint:
    """Where a resumed stream resends from: the server's ``resumed_after_time_s`` and, when
    it sent one, its per-stream ``resume_point``."""

    after_s: float
    point: pb.ResumePoint | None = None

    def resend(self, msg: pb.ClientMessage, migrations: int) -> pb.ClientMessage | None:
        """``msg`` (or the part of it) the restored state lacks; None when it has it all.
        ``migrations``: the ``migrate`` requests among the inputs so far, this one included."""
        p = self.point
        if p is None:
            return msg if (input_time(msg) or 0.0) > self.after_s else None
        kind = msg.WhichOneof("kind")
        if kind in ("gaze_sample", "video_frame"):
            return msg if not p.HasField("gaze_time_s") or getattr(msg, kind).capture_time_s > p.gaze_time_s else None
        if kind == "gaze_samples":
            if not p.HasField("gaze_time_s"):
                return msg
            later = [g for g in msg.gaze_samples.samples if g.capture_time_s > p.gaze_time_s]
            if len(later) == len(msg.gaze_samples.samples):
                return msg
            return pb.ClientMessage(gaze_samples=pb.GazeSamples(samples=later)) if later else None
        if kind == "audio_chunk":
            a = msg.audio_chunk
            seconds = len(a.pcm16) / (2 * max(1, a.channels) * max(1, a.sample_rate_hz))
            return msg if not p.HasField("audio_time_s") or a.capture_time_s + seconds > p.audio_time_s else None
        if kind == "utterance":
            return msg if not p.HasField("utterance_time_s") or msg.utterance.end_s > p.utterance_time_s else None
        if kind == "robot_speech":
            late = not p.HasField("robot_speech_time_s") or msg.robot_speech.end_s > p.robot_speech_time_s
            return msg if late else None
        if kind == "migrate":
            return msg if migrations > p.migrations else None
        return msg


class ResumeState:
    """One ``session_with_resume`` session: what to send on each stream, whether to retry
    a broken one and how long to wait first (module docstring)."""

    def __init__(self, config: pb.ClientMessage, *, max_attempts: int = 5, backoff_s: float = 0.5,
                 started_timeout_s: float = STARTED_TIMEOUT_S) -> None:
        if max_attempts < 1:
            raise ValueError(f"max_attempts: expected at least 1, got {max_attempts}")
        if backoff_s < 0:
            raise ValueError(f"backoff_s: expected a number >= 0, got {backoff_s}")
        if not 0 < started_timeout_s < float("inf"):
            raise ValueError(f"started_timeout_s: expected a number of seconds > 0, got {started_timeout_s}")
        self.config = config
        self.max_attempts = max_attempts
        self.backoff_s = backoff_s
        #: How long a resumed stream waits for its ``SessionStarted`` (s).
        self.started_timeout_s = started_timeout_s
        #: Every input pulled from the caller so far, in order.
        self.sent: list[pb.ClientMessage] = []
        #: Streams that broke so far.
        self.attempt = 0
        #: The session's latest ``SessionStarted`` (kept across streams: a reconnect that
        #: breaks before its own ``SessionStarted`` is retried too).
        self.started: pb.SessionStarted | None = None
        #: Whether the current stream resumes the session (its inputs wait for its
        #: ``SessionStarted``).
        self.resuming = False
        #: The newest estimate time yielded to the caller (None: none yet).
        self.newest_estimate_s: float | None = None

    def first_message(self) -> pb.ClientMessage:
        """The first message of the next stream: the config, with the session's id and
        resume token once a ``SessionStarted`` has been seen."""
        if self.started is None:
            return self.config
        msg = pb.ClientMessage()
        msg.CopyFrom(self.config)
        msg.config.session_id = self.started.session_id
        msg.config.resume_token = self.started.resume_token
        return msg

    def on_started(self, started: pb.SessionStarted) -> ResendPoint | None:
        """The current stream's ``SessionStarted``; returns where a resumed stream resends
        from, None for the first stream (it sends everything)."""
        self.started = started
        if not self.resuming:
            return None
        return ResendPoint(started.resumed_after_time_s,
                           started.resume_point if started.HasField("resume_point") else None)

    @staticmethod
    def resend(msg: pb.ClientMessage, after: ResendPoint | float | None,
               migrations: int = 0) -> pb.ClientMessage | None:
        """What of input ``msg`` goes on a stream that resends after ``after`` (None: all
        of it; a float: ``resumed_after_time_s`` alone); None when nothing does."""
        if after is None:
            return msg
        point = after if isinstance(after, ResendPoint) else ResendPoint(after)
        return point.resend(msg, migrations)

    def fresh(self, out: pb.ServerMessage) -> bool:
        """Whether ``out`` is news to the caller: not an estimate for a tick already yielded
        (a session resumed from a checkpoint older than the break makes those again)."""
        if not out.HasField("estimate"):
            return True
        t = out.estimate.time_s
        if self.newest_estimate_s is not None and t <= self.newest_estimate_s + 1e-9:
            return False
        self.newest_estimate_s = t
        return True

    def on_break(self, code: grpc.StatusCode | None, details: str | None) -> float | None:
        """The current stream ended with an error: the seconds to wait before the next
        stream, or None when the error is the caller's (not resumable, or no attempt left)."""
        self.attempt += 1
        if not is_broken_stream(code, details) or self.started is None or self.attempt >= self.max_attempts:
            return None
        self.resuming = True
        return self.backoff_s * self.attempt
