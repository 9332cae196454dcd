"""Helpers of the server tests: a real server on port 0 in a thread, and the offline path.

:class:`RunningServer` runs :func:`helpcue.server.app.create_server` on its own event loop
in a background thread, so tests can talk to it through real channels with the blocking
client. :func:`offline_estimates` runs the same inputs through the engine directly (the
batch path) for comparison.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import Future
from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol, cast

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from helpcue.engine import NeedEngine
from helpcue.inputs import GazeSample, NeedEstimate, RobotSpeech, Utterance
from helpcue.proto import helpcue_pb2 as server_pb
from helpcue.proto_inputs import gaze_sample_of, robot_speech_of, utterance_of
from helpcue.server.app import HelpcueServer, create_server
from helpcue.server.config import ServerConfig
from helpcue_client import Client, ConnectOptions
from helpcue_client.proto import helpcue_pb2 as pb

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
OPENFACE_V1 = DATA / "openface" / "pyfeat_OpenFace_Test_v1format.csv"
VIDEO = DATA / "vision" / "pyfeat_WolfgangLanger_Pexels.mp4"


class HealthCalls(Protocol):
    """The unary call of ``grpc.health.v1.Health`` that a ``HealthStub`` has at run time."""

    Check: grpc.UnaryUnaryMultiCallable[health_pb2.HealthCheckRequest, health_pb2.HealthCheckResponse]


class ReflectionCalls(Protocol):
    """The stream call of ``grpc.reflection.v1alpha.ServerReflection`` of a ``ServerReflectionStub``."""

    ServerReflectionInfo: grpc.StreamStreamMultiCallable[
        reflection_pb2.ServerReflectionRequest, reflection_pb2.ServerReflectionResponse
    ]


def health_stub(channel: grpc.Channel) -> HealthCalls:
    """``HealthStub(channel)`` typed by its calls."""
    # cast: the types-grpcio-health-checking stubs declare HealthStub without its Check and
    # Watch attributes (the generated class sets them in __init__).
    return cast(HealthCalls, health_pb2_grpc.HealthStub(channel))


def reflection_stub(channel: grpc.Channel) -> ReflectionCalls:
    """``ServerReflectionStub(channel)`` typed by its calls."""
    # cast: the types-grpcio-reflection stubs type ServerReflectionInfo as binascii.Incomplete
    # (not callable).
    return cast(ReflectionCalls, reflection_pb2_grpc.ServerReflectionStub(channel))


class RunningServer:
    """A started server on 127.0.0.1:0 in a thread (use as a context manager)."""

    def __init__(self, config: ServerConfig | None = None, **overrides: Any) -> None:
        base = config or ServerConfig(port=0, metrics_port=0)
        self.config = replace(base, **overrides) if overrides else base
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True, name="test-server")
        self.server: HelpcueServer | None = None
        self.port = 0

    def call(self, coro: Any, timeout_s: float = 60.0) -> Any:
        fut: Future[Any] = asyncio.run_coroutine_threadsafe(coro, self.loop)
        return fut.result(timeout_s)

    def __enter__(self) -> RunningServer:
        self.thread.start()

        async def start() -> tuple[HelpcueServer, int]:
            server, port = await create_server(self.config)
            await server.start()
            return server, port

        self.server, self.port = self.call(start())
        return self

    def __exit__(self, *exc: object) -> None:
        if self.server is not None:
            self.call(self.server.stop(0.5))
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)
        self.loop.close()

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"

    def client(self, options: ConnectOptions | None = None) -> Client:
        return Client(self.target, options)

    def active(self) -> int:
        assert self.server is not None
        return len(self.server.registry.active)

    def wait_inactive(self, timeout_s: float = 5.0) -> int:
        """Active sessions once they reach 0 (or after ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        while self.active() and time.monotonic() < deadline:
            time.sleep(0.01)
        return self.active()


def estimates_of(outputs: Iterable[pb.ServerMessage]) -> list[pb.NeedEstimate]:
    return [o.estimate for o in outputs if o.HasField("estimate")]


def run_session(client: Client, config: pb.ClientMessage, inputs: Iterable[pb.ClientMessage]) -> list[pb.ServerMessage]:
    return list(client.session(config, inputs))


def status_of(fn: Any) -> tuple[grpc.StatusCode, str]:
    """Run ``fn()``; return the status code and details of the RpcError it raises."""
    try:
        fn()
    except grpc.RpcError as exc:
        assert isinstance(exc, grpc.Call)
        return exc.code(), exc.details() or ""
    raise AssertionError("expected the call to fail")


def to_engine_inputs(messages: Iterable[pb.ClientMessage]) -> Iterator[GazeSample | Utterance | RobotSpeech]:
    for msg in messages:
        kind = msg.WhichOneof("kind")
        if kind == "gaze_sample":
            # as the server reads it: the same bytes, parsed by the server's own proto module
            yield gaze_sample_of(server_pb.GazeSample.FromString(msg.gaze_sample.SerializeToString()))
        elif kind == "utterance":
            yield utterance_of(server_pb.Utterance.FromString(msg.utterance.SerializeToString()))
        elif kind == "robot_speech":
            yield robot_speech_of(server_pb.RobotSpeech.FromString(msg.robot_speech.SerializeToString()))


def offline_estimates(engine: NeedEngine, messages: Iterable[pb.ClientMessage]) -> list[NeedEstimate]:
    """The batch path: every input pushed first, then ``finish()`` (all utterances on time)."""
    s = engine.new_session()
    for x in to_engine_inputs(messages):
        if isinstance(x, GazeSample):
            s.push_gaze(x)
        elif isinstance(x, Utterance):
            s.push_utterance(x)
        else:
            s.push_robot_speech(x)
    return s.finish()


def same(server: list[pb.NeedEstimate], offline: list[NeedEstimate]) -> None:
    """Assert the server's estimates equal the engine's, field by field."""
    assert [round(e.time_s, 9) for e in server] == [round(e.t_s, 9) for e in offline]
    for a, b in zip(server, offline, strict=True):
        assert a.p_need == b.p_need
        assert a.needs_help == b.needs_help
        assert (a.mutual_gaze, a.confirmatory_gaze, a.language) == (b.mutual_gaze, b.confirmatory_gaze, b.language)
        assert a.last_utterance == b.last_utterance
        assert a.attribution.language == b.attribution["language"]
        assert a.bundle_name == b.bundle and a.bundle_version == b.bundle_version
