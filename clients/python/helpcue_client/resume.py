"""The rules of ``session_with_resume``, without I/O: one :class:`ResumeState` serves the
blocking :class:`~helpcue_client.Client` and the asyncio
:class:`~helpcue_client.AsyncClient` (each does its own waiting, sleeping and calls).

A session's streams, in order: the first sends the config as given; after
``SessionStarted`` every later stream's first message is that config with the session's
id and resume token. Every input pulled from the caller's iterable is kept
(:attr:`ResumeState.sent`) until the session ends. A resumed stream holds its inputs
until its own ``SessionStarted`` and then resends those after ``resumed_after_time_s``,
the newest input the server still had, then goes on with new inputs; ``End`` goes last,
once the caller's inputs are exhausted, never before. A resumed stream with no
``SessionStarted`` within :data:`STARTED_TIMEOUT_S` (``started_timeout_s``) is cancelled,
not ended, and the call raises :class:`ResumeTimeoutError`: the server keeps the session
for its idle timeout, but a server that did resume it gave it a new resume token the
client never received.

A stream that breaks is resumed when it broke (:func:`is_broken_stream`: UNAVAILABLE,
or grpc's own INTERNAL for a write on a dropped connection, never a server's refusal), a
``SessionStarted`` has been seen on some stream (a session to resume exists), and fewer
than ``max_attempts`` streams have been opened; the ``n``-th retry waits ``n ×
backoff_s`` before it reconnects.
"""

from __future__ import annotations

import grpc

from helpcue_client.messages import input_time
from helpcue_client.proto import helpcue_pb2 as pb

__all__ = ["LOCAL_WRITE_FAILURE", "RETRYABLE", "STARTED_TIMEOUT_S", "ResumeState", "ResumeTimeoutError",
           "is_broken_stream"]

#: Status codes of a stream that broke (the server went away): worth resuming.
RETRYABLE = (grpc.StatusCode.UNAVAILABLE,)

#: The details of the INTERNAL status grpc gives a call when one of its writes fails
#: because the stream is already closing (a dropped connection): the real status,
#: UNAVAILABLE, is overwritten (grpc/grpc#36066). It is made on the client's side, never
#: sent by a server.
LOCAL_WRITE_FAILURE = "Internal error from Core"

#: How long a resumed stream waits for its ``SessionStarted`` before it is cancelled (s).
STARTED_TIMEOUT_S = 60.0


class ResumeTimeoutError(TimeoutError):
    """A resumed stream got no ``SessionStarted`` within its bound; it was cancelled (not
    ended: no ``End`` was sent)."""

    def __init__(self, session_id: str, timeout_s: float) -> None:
        super().__init__(f"session {session_id!r}: no SessionStarted within {timeout_s:g} s of reconnecting; "
                         "the stream was cancelled, not ended")
        self.session_id = session_id


def is_broken_stream(code: grpc.StatusCode | None, details: str | None) -> bool:
    """Whether a call that ended with ``code`` / ``details`` broke (worth resuming), rather
    than being refused by the server."""
    return code in RETRYABLE or (code == grpc.StatusCode.INTERNAL and details == LOCAL_WRITE_FAILURE)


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

    def on_started(self, started: pb.SessionStarted) -> float | None:
        """The current stream's ``SessionStarted``; returns where a resumed stream resends
        from (``resumed_after_time_s``), None for the first stream (it sends everything)."""
        self.started = started
        return started.resumed_after_time_s if self.resuming else None

    @staticmethod
    def resend(msg: pb.ClientMessage, after_s: float | None) -> bool:
        """Whether input ``msg`` goes on a stream that resends after ``after_s`` (None: all)."""
        return after_s is None or (input_time(msg) or 0.0) > after_s

    def on_break(self, code: grpc.StatusCode | None, details: str | None) -> float | None:
        """The current stream ended with an error: the seconds to wait before the next
        stream, or None when the error is the caller's (not resumable, or no attempt left)."""
        self.attempt += 1
        if not is_broken_stream(code, details) or self.started is None or self.attempt >= self.max_attempts:
            return None
        self.resuming = True
        return self.backoff_s * self.attempt
