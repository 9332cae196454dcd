"""SIGTERM drain of a real ``helpcue serve`` process: open sessions get their last
estimates and a clean end, new calls are refused, the process exits 0."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from helpcue_client import Client
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import REPO, status_of


def held(msgs: list[pb.ClientMessage], stop: threading.Event) -> Iterator[pb.ClientMessage]:
    yield from msgs
    stop.wait(60)


@pytest.fixture
def serve_process(tmp_path: Path, default_bundle_dir: object) -> Iterator[tuple[subprocess.Popen[bytes], int, Path]]:
    port_file = tmp_path / "ports"
    log = tmp_path / "server.log"
    env = dict(os.environ, HELPCUE_DRAIN_GRACE_S="10")
    log_fh = log.open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "off", "--port-file",
         str(port_file), "--log-format", "json"],
        cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=log_fh,
    )
    deadline = time.monotonic() + 120
    while not port_file.exists():
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, "server did not start"
        time.sleep(0.05)
    port = int(port_file.read_text().split()[0])
    yield proc, port, log
    if proc.poll() is None:
        proc.kill()
    proc.wait(10)
    log_fh.close()


def test_sigterm_drains_open_sessions(serve_process: tuple[subprocess.Popen[bytes], int, Path]) -> None:
    proc, port, log_file = serve_process
    stop = threading.Event()
    inputs = [m.gaze_sample(i / 30, 0.0, 0.4 if i < 60 else 0.0) for i in range(151)]  # 0 .. 5.0 s
    got: list[pb.ServerMessage] = []
    with Client(f"127.0.0.1:{port}") as c:
        stream = c.session(m.session_config(session_id="drain-1", lateness_budget_s=1.0), held(inputs, stop),
                           send_end=False)
        for out in stream:
            got.append(out)
            # The estimate at 4.0 s (5.0 s of gaze - the 1 s budget) shows every input reached
            # the engine; the one at 5.0 s waits for the budget, or for the end.
            if out.HasField("estimate") and out.estimate.time_s >= 4.0:
                break
        proc.send_signal(signal.SIGTERM)
        got.extend(stream)  # the rest, until the server ends the call with OK
        stop.set()
        code, _ = status_of(lambda: list(c.session(m.session_config(), [])))
        assert code == grpc.StatusCode.UNAVAILABLE
    ended = got[-1]
    assert ended.HasField("ended") and ended.ended.reason == pb.END_REASON_SERVER_DRAINING
    times = [o.estimate.time_s for o in got if o.HasField("estimate")]
    assert times[-1] == pytest.approx(5.0)  # the last estimates: up to the newest input, past the budget
    assert ended.ended.estimates_sent == len(times)
    assert proc.wait(30) == 0
    log = log_file.read_text()
    assert '"message": "draining"' in log and '"message": "stopped"' in log
