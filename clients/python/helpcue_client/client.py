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

What to send and when, which messages to yield and whether to resume are
:mod:`helpcue_client.core`'s, shared with :class:`~helpcue_client.AsyncClient`; this
module only performs them with a blocking channel: grpc's request thread pulls the
caller's inputs and waits on a :class:`threading.Event`. The calls go through a
:class:`~helpcue_client.transport.SessionTransport` (the channel's stub, or
:class:`~helpcue_client.mock.MockTransport`), inside :func:`~helpcue_client.errors.mapped_errors`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Generator, Iterable, Iterator, Sequence
from contextlib import contextmanager
from types import TracebackType
from typing import Any

import grpc

from helpcue_client import core
from helpcue_client.core import AwaitStarted, Cancel, ClientCore, ConnectOptions, Pull, channel_args, session_metadata
from helpcue_client.errors import mapped_errors
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc
from helpcue_client.resume import STARTED_TIMEOUT_S
from helpcue_client.transport import SessionCall, SessionTransport

__all__ = ["Client", "ConnectOptions", "channel_args", "session_metadata"]


class _Gate:
    """Where a stream's request thread waits for its ``SessionStarted``, and how it cancels
    the call (grpc starts the request thread before it returns the call: ``has_call``)."""

    def __init__(self) -> None:
        self.ready = threading.Event()
        self.call: SessionCall | None = None
        self.has_call = threading.Event()

    @contextmanager
    def open(self, call: SessionCall) -> Iterator[SessionCall]:
        """The call, cancelled at the end however it ends, and the waiting thread released."""
        self.call = call
        self.has_call.set()
        try:
            yield call
        finally:
            call.cancel()
            self.ready.set()

    def cancel(self) -> None:
        self.has_call.wait()
        assert self.call is not None
        self.call.cancel()


def _requests(steps: core.RequestSteps, source: Iterator[pb.ClientMessage], lock: threading.Lock,
              gate: _Gate) -> Iterator[pb.ClientMessage]:
    """Performs a stream's request steps (:mod:`helpcue_client.core`) in grpc's request thread."""
    reply: core.Reply = None
    while True:
        with lock:  # the request thread of a broken call may still be pulling
            step = steps.next(reply)
            while isinstance(step, Pull):
                step = steps.next(next(source, None))
        if step is None:
            return
        reply = None
        if isinstance(step, AwaitStarted):
            reply = gate.ready.wait(step.timeout_s)
        elif isinstance(step, Cancel):
            gate.cancel()
        else:
            yield step


class Client(ClientCore):
    """A channel to one helpcue server, or to several with each session id kept on one of
    them (``target``: ``"HOST:PORT"``, ``"HOST:PORT,HOST:PORT,..."`` or a list;
    :mod:`helpcue_client.targets`). ``transport``: what the calls go through instead of a
    channel's stub (:mod:`helpcue_client.mock`: in memory); then there is no channel."""

    def __init__(self, target: str | Sequence[str], options: ConnectOptions | None = None, *,
                 transport: SessionTransport | None = None) -> None:
        super().__init__(target, options)
        self.channel: grpc.Channel | None = None
        #: The channel's generated stub (None with a ``transport`` given).
        self.stub: Any = None
        if transport is None:
            self.channel = self.open_channel(grpc.secure_channel, grpc.insecure_channel)
            self.stub = transport = pb_grpc.NeedServiceStub(self.channel)  # type: ignore[no-untyped-call]
        self.transport: SessionTransport = transport

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object | TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        if self.channel is not None:
            self.channel.close()

    def wait_ready(self, timeout_s: float = 10.0) -> None:
        if self.channel is not None:
            grpc.channel_ready_future(self.channel).result(timeout=timeout_s)

    def session(
        self, config: pb.ClientMessage, inputs: Iterable[pb.ClientMessage], *, send_end: bool = True
    ) -> Generator[pb.ServerMessage, None, None]:
        """Run one session: ``config``, then ``inputs`` (then ``End``); yields server messages.

        A call error raises a :class:`~helpcue_client.errors.CallError` (a
        :class:`grpc.RpcError`: ``.code()``, ``.details()``, and ``.field``). Closing the
        generator (``.close()``) before the end cancels the call.
        """
        steps, metadata = self.session_call(config, send_end=send_end)
        yield from self._call(steps, metadata, iter(inputs), threading.Lock(), _Gate())

    def session_with_resume(
        self, config: pb.ClientMessage, inputs: Iterable[pb.ClientMessage], *, max_attempts: int = 5,
        backoff_s: float = 0.5, started_timeout_s: float = STARTED_TIMEOUT_S,
    ) -> Generator[pb.ServerMessage, None, None]:
        """Like :meth:`session`, reconnecting with the resume token when the stream breaks,
        at most ``max_attempts`` streams in all; a resumed stream whose ``SessionStarted``
        does not come within ``started_timeout_s`` raises
        :class:`~helpcue_client.errors.ResumeTimeoutError`, a stream that breaks and
        cannot be resumed :class:`~helpcue_client.errors.BrokenStreamError`. The rules (what is resent,
        which errors are retried, when ``End`` goes) are :mod:`helpcue_client.resume`'s,
        the same for :class:`~helpcue_client.AsyncClient`. Estimates the server computed
        but could not deliver before a break are not sent again.
        """
        flow = self.resume_flow(config, max_attempts, backoff_s, started_timeout_s)
        source, lock = iter(inputs), threading.Lock()
        while True:
            stream = flow.open_stream(wake=(gate := _Gate()).ready.set)
            try:
                yield from self._call(stream.requests, flow.metadata, source, lock, gate, stream.received)
                return
            except grpc.RpcError as exc:
                time.sleep(stream.broke(exc))

    def _call(self, steps: core.RequestSteps, metadata: core.Metadata, source: Iterator[pb.ClientMessage],
              lock: threading.Lock, gate: _Gate, keep: core.Keep | None = None) -> Iterator[pb.ServerMessage]:
        """One ``Session`` call: its requests performed from ``steps``, its server messages
        (those ``keep`` keeps); the call is cancelled when it ends or is left."""
        with mapped_errors(), gate.open(self.transport.Session(_requests(steps, source, lock, gate),
                                                               metadata=metadata)) as call:
            for out in call:
                if keep is None or keep(out):
                    yield out

    def score_utterance(self, text: str, *, bundle_name: str = "", bundle_version: int = 0) -> float:
        """P(help) of ``text`` under the server's (or the named) bundle."""
        with mapped_errors():
            resp = self.transport.ScoreUtterance(self.score_request(text, bundle_name, bundle_version),
                                                 metadata=self.metadata())
        return float(resp.p_help)

    def get_session_state(self, session_id: str, resume_token: str) -> pb.GetSessionStateResponse:
        with mapped_errors():
            return self.transport.GetSessionState(self.state_request(session_id, resume_token),
                                                  metadata=self.metadata())
