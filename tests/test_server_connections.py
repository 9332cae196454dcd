"""Connection limits of a real ``helpcue serve`` process whose file-descriptor limit is
1024 (soft and hard), as on the machine where 1024 idle HTTP/2 connections (preface and
SETTINGS, then nothing) once used up the descriptors: health hit DEADLINE_EXCEEDED, every
new client got UNAVAILABLE, and the connections were still open 35 s later.

Now gRPC takes at most ``max_connections`` (here what the descriptor limit leaves: 704)
and closes the rest as they come, the
connection guard closes a peer's excess over ``max_connections_per_peer`` and every
connection that makes no call within ``first_request_timeout_s``; the ops port answers
health and ModelAdmin whatever the main port's state, and a new robot session works.
"""

from __future__ import annotations

import contextlib
import os
import re
import resource
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from grpc_health.v1 import health_pb2
from helpcue_client import ModelAdminClient
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc
from server_testing import REPO, health_stub

#: The HTTP/2 client preface and an empty SETTINGS frame: a handshake, then nothing.
PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
IDLE = 1024


def _limit_fds() -> None:  # in the server's process, before it starts
    resource.setrlimit(resource.RLIMIT_NOFILE, (1024, 1024))


@pytest.fixture
def serve(tmp_path: Path, default_bundle_dir: object) -> Iterator[tuple[int, int, int, Path]]:
    port_file, log = tmp_path / "ports", tmp_path / "server.log"
    with log.open("wb") as log_fh:
        proc = subprocess.Popen(
            [sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "0", "--ops-port", "0",
             "--port-file", str(port_file), "--first-request-timeout-s", "3", "--no-warm-up-perception"],
            cwd=REPO, env=dict(os.environ), stdout=subprocess.DEVNULL, stderr=log_fh, preexec_fn=_limit_fds,
        )
        try:
            deadline = time.monotonic() + 120
            while not port_file.exists():
                assert proc.poll() is None, log.read_text()
                assert time.monotonic() < deadline, "server did not start"
                time.sleep(0.05)
            port, metrics_port, ops_port = (int(x) for x in port_file.read_text().split())
            yield port, metrics_port, ops_port, log
        finally:
            proc.terminate()
            proc.wait(30)


def health(port: int, timeout_s: float) -> int:
    with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
        reply = health_stub(channel).Check(health_pb2.HealthCheckRequest(service=""), timeout=timeout_s,
                                           wait_for_ready=True)
    return int(reply.status)


def robot_session(port: int) -> list[pb.ServerMessage]:
    inputs = [m.session_config(lateness_budget_s=0.0)] + [m.gaze_sample(i / 30, 0.02, 0.4) for i in range(61)]
    inputs.append(m.end())
    with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
        stub = pb_grpc.NeedServiceStub(channel)  # type: ignore[no-untyped-call]
        return list(stub.Session(iter(inputs), timeout=30, wait_for_ready=True))


def closed_by_server(sock: socket.socket, deadline: float) -> bool:
    sock.settimeout(max(0.05, deadline - time.monotonic()))
    try:
        while sock.recv(65536):  # the server's SETTINGS and pings, then the end
            pass
    except (ConnectionResetError, BrokenPipeError):
        return True
    except TimeoutError:
        return False
    return True


@pytest.mark.slow
def test_idle_connections_leave_health_serving_and_a_new_robot_session_working(
        serve: tuple[int, int, int, Path]) -> None:
    port, metrics_port, ops_port, log = serve
    idle = []
    for _ in range(IDLE):
        s = socket.create_connection(("127.0.0.1", port), timeout=10)
        with contextlib.suppress(OSError):  # refused at once: beyond max_connections
            s.sendall(PREFACE)
        idle.append(s)
    try:
        assert health(ops_port, 10.0) == health_pb2.HealthCheckResponse.SERVING
        with ModelAdminClient(f"127.0.0.1:{ops_port}") as admin:
            assert [v.bundle_version for v in admin.list()] == [1]
        assert health(port, 30.0) == health_pb2.HealthCheckResponse.SERVING
        out = robot_session(port)
        assert out[0].HasField("started") and out[-1].HasField("ended")
        assert [o.estimate.time_s for o in out if o.HasField("estimate")] == [0.0, 1.0, 2.0]
        deadline = time.monotonic() + 30
        still_open = sum(not closed_by_server(s, deadline) for s in idle)
        assert still_open == 0, f"{still_open} of {IDLE} idle connections still open"
    finally:
        for s in idle:
            s.close()
    text = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=10).read().decode()
    closed = {reason: float(n) for reason, n in
              re.findall(r'helpcue_connections_closed_total\{reason="(\w+)"\} (\S+)', text)}
    assert closed.get("per_peer", 0) > 0 and closed.get("first_request_timeout", 0) > 0, closed
    assert closed["per_peer"] + closed["first_request_timeout"] <= IDLE
    assert " ERROR " not in log.read_text() and "Traceback" not in log.read_text()


def test_the_ops_port_serves_health_and_admin_only(serve: tuple[int, int, int, Path]) -> None:
    _port, _metrics_port, ops_port, _log = serve
    assert health(ops_port, 10.0) == health_pb2.HealthCheckResponse.SERVING
    with grpc.insecure_channel(f"127.0.0.1:{ops_port}") as channel:
        stub = pb_grpc.NeedServiceStub(channel)  # type: ignore[no-untyped-call]
        with pytest.raises(grpc.RpcError) as info:
            stub.ScoreUtterance(pb.ScoreUtteranceRequest(text="help"), timeout=10)
    assert isinstance(info.value, grpc.Call) and info.value.code() == grpc.StatusCode.UNIMPLEMENTED
