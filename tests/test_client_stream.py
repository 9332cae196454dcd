"""The client against a real server: the ``helpcue-client`` command, the asyncio API, and
reconnect-with-resume through a TCP proxy that cuts the connection mid-session."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest
from helpcue.engine import NeedEngine
from helpcue_client import AsyncClient, Client
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.resume import ResumeTimeoutError
from helpcue_client.sources import merge, openface_gaze, utterances_tsv
from server_testing import OPENFACE_V1, REPO, RunningServer, estimates_of, offline_estimates, same


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def test_stream_command_writes_the_estimates(server: RunningServer, engine: NeedEngine, tmp_path: Path) -> None:
    tsv = tmp_path / "asr.tsv"
    tsv.write_text("0.4\t1.2\twhere does this piece go\n2.0\t2.6\tok I think I have it\n")
    out = tmp_path / "estimates.jsonl"
    proc = subprocess.run(
        [sys.executable, "-m", "helpcue_client.cli", "stream", "--target", server.target, "--openface",
         str(OPENFACE_V1), "--utterances", str(tsv), "--fast", "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=60, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    rows = [json.loads(line)["estimate"] for line in out.read_text().splitlines()]
    expected = offline_estimates(engine, list(merge(openface_gaze(OPENFACE_V1), utterances_tsv(tsv))))
    assert [r["t_s"] for r in rows] == [e.t_s for e in expected]
    assert [r["p_need"] for r in rows] == pytest.approx([e.p_need for e in expected], abs=1e-12)
    score = subprocess.run([sys.executable, "-m", "helpcue_client.cli", "score", "--target", server.target,
                            "where does this piece go"], capture_output=True, text=True, timeout=30, check=True)
    assert float(score.stdout) == pytest.approx(float(engine.score_texts(["where does this piece go"])[0]), abs=1e-6)


def test_asyncio_client(server: RunningServer, engine: NeedEngine) -> None:
    inputs = openface_gaze(OPENFACE_V1)

    async def run() -> list[pb.ServerMessage]:
        async with AsyncClient(server.target) as c:
            await c.wait_ready()
            assert 0 <= await c.score_utterance("help") <= 1
            return [o async for o in c.session(m.session_config(), inputs)]

    same(estimates_of(asyncio.run(run())), offline_estimates(engine, inputs))


class CuttingProxy:
    """A TCP forwarder to the server whose open connections :meth:`cut` drops (and then
    the next ``refuse`` new ones, as a server that is still away)."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream_port = upstream_port
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.conns: list[socket.socket] = []
        self.refuse = 0
        self.lock = threading.Lock()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                down, _ = self.listener.accept()
            except OSError:
                return
            with self.lock:
                refused = self.refuse > 0
                self.refuse -= refused
            if refused:
                down.close()
                continue
            up = socket.create_connection(("127.0.0.1", self.upstream_port))
            with self.lock:
                self.conns += [down, up]
            for a, b in ((down, up), (up, down)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(a: socket.socket, b: socket.socket) -> None:
        try:
            while data := a.recv(65536):
                b.sendall(data)
        except OSError:
            pass
        finally:
            for s in (a, b):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)

    def cut(self, refuse: int = 0) -> None:
        with self.lock:
            conns, self.conns = self.conns, []
            self.refuse = refuse
        for s in conns:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def close(self) -> None:
        self.listener.close()
        self.cut()


@pytest.mark.parametrize("refused", [0, 1])
def test_reconnect_resumes_the_session(server: RunningServer, engine: NeedEngine, refused: int) -> None:
    """A cut stream resumes; so it does when the first reconnects fail (``refused``)."""
    inputs = [m.gaze_sample(i / 30, 0.01, 0.44 if (i // 55) % 2 == 0 else 0.02) for i in range(300)]
    inputs.insert(35, m.utterance(0.5, 1.3, "which piece is next"))  # before the gaze at 1.3 s
    inputs.insert(235, m.utterance(7.0, 8.0, "I am stuck"))  # before the gaze at 8.0 s
    proxy = CuttingProxy(server.port)
    reached = threading.Event()

    def source() -> Iterator[pb.ClientMessage]:
        for i, msg in enumerate(inputs):
            if i == 152:  # gaze up to 5.0 s sent: wait until the server has used it all, then cut
                assert reached.wait(20)
                proxy.cut(refuse=refused)
            yield msg

    got: list[pb.ServerMessage] = []
    try:
        with Client(f"127.0.0.1:{proxy.port}") as c:
            config = m.session_config(session_id=f"cut-{refused}", lateness_budget_s=0.0)
            # gRPC itself waits about 1 s before it reconnects after a refused connection.
            for out in c.session_with_resume(config, source(), backoff_s=0.1 if refused == 0 else 0.6):
                got.append(out)
                if out.HasField("estimate") and out.estimate.time_s >= 5.0:
                    reached.set()
    finally:
        proxy.close()
    starts = [o.started for o in got if o.HasField("started")]
    assert len(starts) == 2 and starts[1].resumed and starts[1].resumed_after_time_s == pytest.approx(5.0)
    same(estimates_of(got), offline_estimates(engine, inputs))
    assert server.wait_inactive() == 0


def test_asyncio_reconnect_resumes_the_session(server: RunningServer, engine: NeedEngine) -> None:
    inputs = [m.gaze_sample(i / 30, 0.01, 0.44 if (i // 55) % 2 == 0 else 0.02) for i in range(300)]
    inputs.insert(35, m.utterance(0.5, 1.3, "which piece is next"))
    inputs.insert(235, m.utterance(7.0, 8.0, "I am stuck"))
    proxy = CuttingProxy(server.port)

    async def run() -> list[pb.ServerMessage]:
        reached = asyncio.Event()

        async def source() -> AsyncIterator[pb.ClientMessage]:
            for i, msg in enumerate(inputs):
                if i == 152:  # gaze up to 5.0 s sent: wait until the server has used it all, then cut
                    await asyncio.wait_for(reached.wait(), 20)
                    proxy.cut()
                yield msg

        got: list[pb.ServerMessage] = []
        async with AsyncClient(f"127.0.0.1:{proxy.port}") as c:
            config = m.session_config(session_id="cut-aio", lateness_budget_s=0.0)
            async for out in c.session_with_resume(config, source(), backoff_s=0.1):
                got.append(out)
                if out.HasField("estimate") and out.estimate.time_s >= 5.0:
                    reached.set()
        return got

    try:
        got = asyncio.run(run())
    finally:
        proxy.close()
    starts = [o.started for o in got if o.HasField("started")]
    assert len(starts) == 2 and starts[1].resumed and starts[1].resumed_after_time_s == pytest.approx(5.0)
    assert got[-1].HasField("ended")
    same(estimates_of(got), offline_estimates(engine, inputs))
    assert server.wait_inactive() == 0


@pytest.mark.parametrize("client", ["sync", "asyncio"])
def test_a_resumed_stream_without_its_session_started_is_cancelled_not_ended(server: RunningServer,
                                                                            client: str) -> None:
    """The reconnect reaches a server that is busy (its event loop held for 3 s), so no
    ``SessionStarted`` comes: after ``started_timeout_s`` the stream is cancelled and
    ResumeTimeoutError raised. No ``End`` went out, so the server keeps the session (it
    used to end it)."""
    inputs = [m.gaze_sample(i / 30, 0.01, 0.44) for i in range(300)]
    proxy = CuttingProxy(server.port)
    reached = threading.Event()
    sid = f"held-{client}"

    def cut_at(i: int) -> None:
        if i == 152:  # gaze up to 5.0 s sent: wait until the server has used it all, then cut
            assert reached.wait(20)
            server.loop.call_soon_threadsafe(time.sleep, 3.0)  # the server answers nothing for 3 s
            proxy.cut()

    def source() -> Iterator[pb.ClientMessage]:
        for i, msg in enumerate(inputs):
            cut_at(i)
            yield msg

    async def asource() -> AsyncIterator[pb.ClientMessage]:
        for i, msg in enumerate(inputs):
            await asyncio.get_running_loop().run_in_executor(None, cut_at, i)
            yield msg

    def seen(out: pb.ServerMessage) -> None:
        if out.HasField("estimate") and out.estimate.time_s >= 5.0:
            reached.set()

    config = m.session_config(session_id=sid, lateness_budget_s=0.0)
    try:
        with pytest.raises(ResumeTimeoutError, match=f"session '{sid}': no SessionStarted within 1 s"):
            if client == "sync":
                with Client(f"127.0.0.1:{proxy.port}") as c:
                    for out in c.session_with_resume(config, source(), backoff_s=0.1, started_timeout_s=1.0):
                        seen(out)
            else:
                async def run() -> None:
                    async with AsyncClient(f"127.0.0.1:{proxy.port}") as c:
                        async for out in c.session_with_resume(config, asource(), backoff_s=0.1,
                                                               started_timeout_s=1.0):
                            seen(out)
                asyncio.run(run())
    finally:
        proxy.close()
    assert server.wait_inactive(10.0) == 0
    assert server.server is not None and ("anonymous", sid) in server.server.registry.resumable  # detached, not ended
