"""The sans-I/O core of :class:`~helpcue_client.Client` and :class:`~helpcue_client.AsyncClient`.

As httpx's ``BaseClient`` serves its ``Client`` and ``AsyncClient``, everything the two
clients do that needs no I/O is here, once. Each client is a thin transport: it opens the
channel and the calls, pulls the caller's inputs, waits and sleeps in its own way
(threads, or asyncio), and otherwise does what this module tells it.

* :class:`ClientCore`, the base class of both clients: the targets, the connection
  options, the channel's target, credentials and options, each call's metadata and
  request messages (:meth:`ClientCore.session_call`, :meth:`ClientCore.resume_flow`).
* :class:`RequestSteps`: one ``Session`` stream's requests as steps, from a generator the
  transport drives (as httpx's clients drive ``Auth.auth_flow``). A step is a
  ``ClientMessage`` (send it; reply None), :data:`PULL` (pull the caller's next input
  and reply with it, None once the inputs are exhausted), :class:`AwaitStarted` (wait up
  to ``timeout_s`` until the stream's ``wake`` is called; reply whether it was) or
  :data:`CANCEL` (cancel the call: not a half-close, which would end the session); None
  from :meth:`RequestSteps.next`: the stream sends nothing more. The streams of one
  session share its inputs, so a transport advances them under one lock per session,
  taken before each :meth:`RequestSteps.next` and held through the pulls that follow
  until a step that is not :data:`PULL`: a broken call's request thread may still be
  pulling when the next stream starts.
* :class:`ResumeFlow`, one ``session_with_resume`` session, and its :class:`Stream`
  for each call: what the stream sends, which server messages go to the caller
  (:meth:`Stream.received`), and when a call fails, how long to wait before the next
  stream or what to raise (:meth:`Stream.broke`). The rules are
  :mod:`helpcue_client.resume`'s.

A transport's resume loop (``session_with_resume`` of either client) is then, per
stream: :meth:`ResumeFlow.open_stream` with a wake for its waiting request side; one call
whose requests perform the stream's :attr:`Stream.requests` and whose server messages
pass through :meth:`Stream.received`; on success, return; on failure, sleep for what
:meth:`Stream.broke` returns (it raises when the session is not to be resumed) and go on.

Nothing here opens a socket, starts a thread, waits or reads a clock (the one I/O left is
:class:`ClientCore`'s, once, when a client is made: reading the TLS files and resolving
the host names of several targets). The core is tested by feeding it replies and server
messages (tests/test_client_core.py).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import grpc

from helpcue_client.errors import ResumeTimeoutError, status_of
from helpcue_client.messages import end
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.resume import STARTED_TIMEOUT_S, ResendPoint, ResumeState
from helpcue_client.targets import SESSION_ID_HEADER, channel_target, parse_targets, with_session_id

__all__ = ["CANCEL", "PULL", "AwaitStarted", "Cancel", "ClientCore", "ConnectOptions", "Keep", "Metadata", "Pull",
           "Reply", "RequestSteps", "ResumeFlow", "Step", "Stream", "channel_args", "session_metadata", "status_of"]

logger = logging.getLogger(__name__)

_Channel = TypeVar("_Channel")

#: A call's metadata.
Metadata = tuple[tuple[str, str], ...]
#: Which of a call's server messages go to the caller (:meth:`Stream.received`).
Keep = Callable[[pb.ServerMessage], bool]


@dataclass(frozen=True, kw_only=True)
class ConnectOptions:
    """How to reach the server: TLS files (PEM), bearer token, message size."""

    token: str | None = None
    tls: bool = False
    ca_file: Path | None = None
    client_cert_file: Path | None = None
    client_key_file: Path | None = None
    server_name: str | None = None
    max_message_bytes: int = 4 * 1024 * 1024

    def credentials(self) -> grpc.ChannelCredentials | None:
        if not (self.tls or self.ca_file or self.client_cert_file):
            return None
        return grpc.ssl_channel_credentials(
            root_certificates=self.ca_file.read_bytes() if self.ca_file else None,
            private_key=self.client_key_file.read_bytes() if self.client_key_file else None,
            certificate_chain=self.client_cert_file.read_bytes() if self.client_cert_file else None,
        )

    def metadata(self) -> Metadata:
        return (("authorization", f"Bearer {self.token}"),) if self.token else ()


def channel_args(options: ConnectOptions) -> list[tuple[str, int | str]]:
    args: list[tuple[str, int | str]] = [
        ("grpc.max_receive_message_length", options.max_message_bytes),
        ("grpc.max_send_message_length", options.max_message_bytes),
    ]
    if options.server_name:
        args.append(("grpc.ssl_target_name_override", options.server_name))
    return args


def session_metadata(options: ConnectOptions, config: pb.ClientMessage) -> Metadata:
    """A session call's metadata: the token, and the session id the ring hash is keyed by
    (:mod:`helpcue_client.targets`)."""
    sid = config.config.session_id
    return options.metadata() + (((SESSION_ID_HEADER, sid),) if sid else ())


@dataclass(frozen=True, slots=True)
class Pull:
    """Step: pull the caller's next input and reply with it (None: they are exhausted)."""


@dataclass(frozen=True, slots=True)
class AwaitStarted:
    """Step: wait until the stream's ``wake`` is called or ``timeout_s`` has passed; reply
    whether it was called."""

    timeout_s: float


@dataclass(frozen=True, slots=True)
class Cancel:
    """Step: cancel the call (not a half-close: that would end the session)."""


PULL = Pull()
CANCEL = Cancel()

#: What a stream's requests ask of the transport.
Step = pb.ClientMessage | Pull | AwaitStarted | Cancel
#: The transport's answer to a step: the input pulled, whether the wait ended in time, or None.
Reply = pb.ClientMessage | bool | None


class RequestSteps:
    """One stream's requests, a step at a time (module docstring)."""

    def __init__(self, steps: Generator[Step, Reply, None]) -> None:
        self._steps = steps

    def next(self, reply: Reply = None) -> Step | None:
        """The next step, given the reply to the previous one (None at first); None when the
        stream sends nothing more."""
        try:
            return self._steps.send(reply)
        except StopIteration:
            return None


def _session_steps(config: pb.ClientMessage, send_end: bool) -> Generator[Step, Reply, None]:
    yield config
    while isinstance(msg := (yield PULL), pb.ClientMessage):
        yield msg
    if send_end:
        yield end()


class Stream:
    """One call of a :class:`ResumeFlow`: its :attr:`requests`, and what the transport
    tells the core about the call (a server message, a failure)."""

    def __init__(self, flow: ResumeFlow, wake: Callable[[], None]) -> None:
        self._state = flow.state
        self._wake = wake
        #: Whether this stream resumes the session (its inputs wait for its ``SessionStarted``).
        self.resumed = flow.state.resuming
        #: Where this stream resends from, once its ``SessionStarted`` came (resumed streams).
        self.point: ResendPoint | None = None
        #: Whether the stream was cancelled for a late ``SessionStarted``.
        self.timed_out = False
        self.requests = RequestSteps(flow.stream_steps(self))

    def received(self, out: pb.ServerMessage) -> bool:
        """A server message of this stream; returns whether it goes to the caller (an
        estimate for a tick already yielded does not). A ``SessionStarted`` sets where the
        stream resends from and wakes its requests."""
        if out.HasField("started"):
            self.point = self._state.on_started(out.started)
            self._wake()
        return self._state.fresh(out)

    def broke(self, exc: BaseException) -> float:
        """The call failed with ``exc``: the seconds to wait before the next stream. Raises
        :class:`ResumeTimeoutError` when this stream was cancelled for a late
        ``SessionStarted``, and ``exc`` itself when the session is not resumed (not a
        broken stream, no ``SessionStarted`` yet, or no attempt left)."""
        state = self._state
        if self.timed_out:
            raise ResumeTimeoutError(state.started.session_id if state.started else "",
                                     state.started_timeout_s) from exc
        if not isinstance(exc, grpc.RpcError):
            raise exc
        code, details = status_of(exc)
        wait_s = state.on_break(code, details)
        if wait_s is None:
            raise exc
        logger.warning("stream broke (%s); resuming session %s (attempt %d)", code,
                       state.started.session_id if state.started else "", state.attempt)
        return wait_s


class ResumeFlow:
    """One ``session_with_resume`` session: its :class:`~helpcue_client.resume.ResumeState`,
    the caller's inputs pulled so far, and a :class:`Stream` per call (module docstring)."""

    def __init__(self, config: pb.ClientMessage, metadata: Metadata, *, max_attempts: int = 5,
                 backoff_s: float = 0.5, started_timeout_s: float = STARTED_TIMEOUT_S) -> None:
        self.state = ResumeState(config, max_attempts=max_attempts, backoff_s=backoff_s,
                                 started_timeout_s=started_timeout_s)
        #: Every stream's call metadata.
        self.metadata = metadata
        #: Whether the caller's inputs are exhausted.
        self.exhausted = False

    def open_stream(self, wake: Callable[[], None]) -> Stream:
        """The next stream; ``wake`` is how :meth:`Stream.received` ends the wait of its
        :class:`AwaitStarted` step (the transport also calls it once the call is over, so a
        wait for a ``SessionStarted`` that can no longer come ends too)."""
        return Stream(self, wake)

    def stream_steps(self, stream: Stream) -> Generator[Step, Reply, None]:
        """``stream``'s requests: the first message; on a resumed stream, the wait for its
        ``SessionStarted`` (cancelled when late; nothing more when the call ended first)
        and the inputs it lacks; then the new inputs and, once they are exhausted, ``End``."""
        state = self.state
        yield state.first_message()
        after: ResendPoint | None = None
        if stream.resumed:
            if not (yield AwaitStarted(state.started_timeout_s)):
                stream.timed_out = True
                yield CANCEL
                return
            if stream.point is None:  # the call ended before its SessionStarted
                return
            after = stream.point
        i = migrations = 0
        while True:
            if i == len(state.sent) and not self.exhausted:
                got = yield PULL
                if isinstance(got, pb.ClientMessage):
                    state.sent.append(got)
                else:
                    self.exhausted = True
            if i == len(state.sent):  # End goes last, once the caller's inputs are exhausted
                yield end()
                return
            msg = state.sent[i]
            i += 1
            migrations += msg.HasField("migrate")
            again = state.resend(msg, after, migrations)
            if again is not None:
                yield again


class ClientCore:
    """What :class:`~helpcue_client.Client` and :class:`~helpcue_client.AsyncClient` share:
    one helpcue server, or several with each session id kept on one of them (``target``:
    ``"HOST:PORT"``, ``"HOST:PORT,HOST:PORT,..."`` or a list; :mod:`helpcue_client.targets`),
    the options, and every call's messages and metadata."""

    def __init__(self, target: str | Sequence[str], options: ConnectOptions | None = None) -> None:
        self.targets = parse_targets(target)
        self.target, lb_args = channel_target(self.targets)
        #: Several servers: each session gets an id before its first call (the hash key).
        self.sticky = len(self.targets) > 1
        self.options = options or ConnectOptions()
        #: The channel's credentials (None: an insecure channel) and options.
        self.credentials = self.options.credentials()
        self.channel_args = channel_args(self.options) + lb_args

    def open_channel(self, secure: Callable[..., _Channel], insecure: Callable[..., _Channel]) -> _Channel:
        """The channel to the target, made by ``secure`` (``grpc.secure_channel`` or grpc.aio's)
        with the credentials, or else by ``insecure``; it connects on its first call."""
        if self.credentials is not None:
            return secure(self.target, self.credentials, options=self.channel_args)
        return insecure(self.target, options=self.channel_args)

    def _config(self, config: pb.ClientMessage) -> pb.ClientMessage:
        return with_session_id(config) if self.sticky else config

    def session_call(self, config: pb.ClientMessage, *, send_end: bool = True) -> tuple[RequestSteps, Metadata]:
        """A ``session`` call's requests (``config``, the inputs, ``End`` unless not
        ``send_end``) and metadata."""
        config = self._config(config)
        return RequestSteps(_session_steps(config, send_end)), session_metadata(self.options, config)

    def resume_flow(self, config: pb.ClientMessage, max_attempts: int = 5, backoff_s: float = 0.5,
                    started_timeout_s: float = STARTED_TIMEOUT_S) -> ResumeFlow:
        """A ``session_with_resume`` session (:mod:`helpcue_client.resume`)."""
        config = self._config(config)
        return ResumeFlow(config, session_metadata(self.options, config), max_attempts=max_attempts,
                          backoff_s=backoff_s, started_timeout_s=started_timeout_s)

    def metadata(self) -> Metadata:
        """A unary call's metadata."""
        return self.options.metadata()

    @staticmethod
    def score_request(text: str, bundle_name: str = "", bundle_version: int = 0) -> pb.ScoreUtteranceRequest:
        return pb.ScoreUtteranceRequest(text=text, bundle_name=bundle_name, bundle_version=bundle_version)

    @staticmethod
    def state_request(session_id: str, resume_token: str) -> pb.GetSessionStateRequest:
        return pb.GetSessionStateRequest(session_id=session_id, resume_token=resume_token)
