"""Synchronous client::

    from helpcue_client import Client, messages as m

    with Client("127.0.0.1:50051") as client:
        inputs = [m.gaze_sample(i / 30, 0.0, 0.3) for i in range(90)]
        for out in client.session(m.session_config(session_id="robot-1"), inputs):
            if out.HasField("estimate"):
                print(out.estimate.time_s, out.estimate.p_need)

:meth:`Client.session` sends the config, the inputs and ``End``, and yields what the
server sends. :meth:`Client.session_with_resume` does the same but, when the stream
breaks (UNAVAILABLE, or the connection drops), reconnects with the session's resume
token and resends the inputs after ``SessionStarted.resumed_after_time_s``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Generator, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import grpc

from helpcue_client.messages import end
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc
from helpcue_client.resume import STARTED_TIMEOUT_S, ResendPoint, ResumeState, ResumeTimeoutError
from helpcue_client.targets import SESSION_ID_HEADER, channel_target, parse_targets, with_session_id

__all__ = ["Client", "ConnectOptions", "channel_args", "session_metadata"]

logger = logging.getLogger(__name__)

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

    def metadata(self) -> tuple[tuple[str, str], ...]:
        return (("authorization", f"Bearer {self.token}"),) if self.token else ()


def channel_args(options: ConnectOptions) -> list[tuple[str, int | str]]:
    args: list[tuple[str, int | str]] = [
        ("grpc.max_receive_message_length", options.max_message_bytes),
        ("grpc.max_send_message_length", options.max_message_bytes),
    ]
    if options.server_name:
        args.append(("grpc.ssl_target_name_override", options.server_name))
    return args


class _Gate:
    """Holds a resumed stream's inputs until ``SessionStarted`` says where to resend from."""

    def __init__(self) -> None:
        self.ready = threading.Event()
        self.after: ResendPoint | None = None
        #: The stream's call, which the request thread cancels when ``SessionStarted`` is late
        #: (``has_call``: it is set; grpc starts the request thread before it returns the call).
        self.call: grpc.Future[object] | None = None
        self.has_call = threading.Event()
        self.timed_out = False


def session_metadata(options: ConnectOptions, config: pb.ClientMessage) -> tuple[tuple[str, str], ...]:
    """A session call's metadata: the token, and the session id the ring hash is keyed by
    (:mod:`helpcue_client.targets`)."""
    sid = config.config.session_id
    return options.metadata() + (((SESSION_ID_HEADER, sid),) if sid else ())


class Client:
    """A channel to one helpcue server, or to several with each session id kept on one of
    them (``target``: ``"HOST:PORT"``, ``"HOST:PORT,HOST:PORT,..."`` or a list;
    :mod:`helpcue_client.targets`)."""

    def __init__(self, target: str | Sequence[str], options: ConnectOptions | None = None) -> None:
        self.targets = parse_targets(target)
        self.target, lb_args = channel_target(self.targets)
        #: Several servers: each session gets an id before its first call (the hash key).
        self.sticky = len(self.targets) > 1
        self.options = options or ConnectOptions()
        creds = self.options.credentials()
        args = channel_args(self.options) + lb_args
        self.channel = (grpc.secure_channel(self.target, creds, options=args) if creds is not None
                        else grpc.insecure_channel(self.target, options=args))
        self.stub = pb_grpc.NeedServiceStub(self.channel)  # type: ignore[no-untyped-call]

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object | TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        self.channel.close()

    def wait_ready(self, timeout_s: float = 10.0) -> None:
        grpc.channel_ready_future(self.channel).result(timeout=timeout_s)

    def session(
        self, config: pb.ClientMessage, inputs: Iterable[pb.ClientMessage], *, send_end: bool = True
    ) -> Generator[pb.ServerMessage, None, None]:
        """Run one session: ``config``, then ``inputs`` (then ``End``); yields server messages.

        A call error raises :class:`grpc.RpcError` (``.code()``, ``.details()``). Closing the
        generator (``.close()``) before the end cancels the call.
        """

        if self.sticky:
            config = with_session_id(config)

        def requests() -> Iterator[pb.ClientMessage]:
            yield config
            yield from inputs
            if send_end:
                yield end()

        call = self.stub.Session(requests(), metadata=session_metadata(self.options, config))
        try:
            yield from call
        finally:
            call.cancel()

    def session_with_resume(
        self, config: pb.ClientMessage, inputs: Iterable[pb.ClientMessage], *, max_attempts: int = 5,
        backoff_s: float = 0.5, started_timeout_s: float = STARTED_TIMEOUT_S,
    ) -> Generator[pb.ServerMessage, None, None]:
        """Like :meth:`session`, reconnecting with the resume token when the stream breaks,
        at most ``max_attempts`` streams in all; a resumed stream whose ``SessionStarted``
        does not come within ``started_timeout_s`` raises
        :class:`~helpcue_client.resume.ResumeTimeoutError`. The rules (what is resent,
        which errors are retried, when ``End`` goes) are :mod:`helpcue_client.resume`'s,
        the same for :class:`~helpcue_client.AsyncClient`. Estimates the server computed
        but could not deliver before a break are not sent again.
        """
        resume = ResumeState(with_session_id(config) if self.sticky else config, max_attempts=max_attempts,
                             backoff_s=backoff_s, started_timeout_s=started_timeout_s)
        source = iter(inputs)
        lock = threading.Lock()

        def stream(gate: _Gate | None) -> Iterator[pb.ClientMessage]:
            yield resume.first_message()
            after = None
            if gate is not None:  # a resume: wait for the server's resend point
                if not gate.ready.wait(resume.started_timeout_s):
                    gate.timed_out = True
                    gate.has_call.wait()
                    assert gate.call is not None
                    gate.call.cancel()  # not a half-close: that would end the session
                    return
                if gate.after is None:  # the call ended before its SessionStarted
                    return
                after = gate.after
            i = migrations = 0
            while True:
                with lock:  # the request thread of a broken call may still be pulling
                    if i == len(resume.sent):
                        got = next(source, None)
                        if got is not None:
                            resume.sent.append(got)
                    msg = resume.sent[i] if i < len(resume.sent) else None
                if msg is None:  # the caller's inputs are exhausted (End is yielded outside the lock)
                    yield end()
                    return
                i += 1
                migrations += msg.HasField("migrate")
                again = resume.resend(msg, after, migrations)
                if again is not None:
                    yield again

        gate: _Gate | None = None
        while True:
            call = self.stub.Session(stream(gate), metadata=session_metadata(self.options, resume.config))
            if gate is not None:
                gate.call = call
                gate.has_call.set()
            try:
                try:
                    for out in call:
                        if out.HasField("started"):
                            after = resume.on_started(out.started)
                            if gate is not None:
                                gate.after = after
                                gate.ready.set()
                        if resume.fresh(out):
                            yield out
                finally:
                    call.cancel()
                    if gate is not None:
                        gate.ready.set()  # release a request thread still waiting
                return
            except grpc.RpcError as exc:
                if gate is not None and gate.timed_out:
                    assert resume.started is not None
                    raise ResumeTimeoutError(resume.started.session_id, resume.started_timeout_s) from exc
                code, details = (exc.code(), exc.details()) if isinstance(exc, grpc.Call) else (None, None)
                wait_s = resume.on_break(code, details)
                if wait_s is None:
                    raise
                logger.warning("stream broke (%s); resuming session %s (attempt %d)", code,
                               resume.started.session_id if resume.started else "", resume.attempt)
                time.sleep(wait_s)
                gate = _Gate()

    def score_utterance(self, text: str, *, bundle_name: str = "", bundle_version: int = 0) -> float:
        """P(help) of ``text`` under the server's (or the named) bundle."""
        resp = self.stub.ScoreUtterance(
            pb.ScoreUtteranceRequest(text=text, bundle_name=bundle_name, bundle_version=bundle_version),
            metadata=self.options.metadata(),
        )
        return float(resp.p_help)

    def get_session_state(self, session_id: str, resume_token: str) -> pb.GetSessionStateResponse:
        resp: pb.GetSessionStateResponse = self.stub.GetSessionState(
            pb.GetSessionStateRequest(session_id=session_id, resume_token=resume_token),
            metadata=self.options.metadata(),
        )
        return resp
