"""Session ids, resume tokens and snapshots belong to the principal that made them.

A real server on port 0 with two robot tokens (``robot-a``, ``robot-b``): another principal
can neither take nor block a session id (ids are a principal's own), nor use a resume
token or a snapshot it got hold of; a snapshot resumes once, before it expires, and not
after its session ended; and one principal's churn of detached sessions evicts its own,
never another's (with the eviction counted in a metric).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import grpc
import pytest
from helpcue_client import Client, ConnectOptions
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import RunningServer, estimates_of, run_session, status_of

C = grpc.StatusCode
A_TOKEN, B_TOKEN = "robot-a-token-0123456789", "robot-b-token-0123456789"
GAZE = [m.gaze_sample(i / 30, 0.02, 0.45 if (i // 60) % 2 == 0 else 0.0) for i in range(150)]


@pytest.fixture(scope="module")
def tokens(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("owners") / "tokens"
    path.write_text(f"{A_TOKEN} robot robot-a\n{B_TOKEN} robot robot-b\n")
    path.chmod(0o600)
    return path


@pytest.fixture(scope="module")
def server(default_bundle_dir: object, tokens: Path) -> Iterator[RunningServer]:
    with RunningServer(metrics_port=None, warm_up_perception=False, tokens_file=tokens,
                       max_resumable_sessions=16) as s:
        yield s


def client(server: RunningServer, token: str) -> Client:
    return server.client(ConnectOptions(token=token))


def detach(c: Client, sid: str, inputs: list[pb.ClientMessage] = GAZE[:60], **config: Any) -> str:
    """Open ``sid``, wait for its first estimate, then break the stream off (the session is
    kept for a resume); its resume token."""
    hold = threading.Event()

    def held_open() -> Iterator[pb.ClientMessage]:
        yield from inputs
        hold.wait(30)

    stream = c.session(m.session_config(session_id=sid, lateness_budget_s=0.0, **config), held_open(),
                       send_end=False)
    token = next(stream).started.resume_token
    for out in stream:
        if out.HasField("estimate"):
            break
    stream.close()
    hold.set()
    return str(token)


def wait_detached(server: RunningServer) -> None:
    assert server.wait_inactive() == 0


def test_another_principal_can_neither_take_nor_block_a_session_id(server: RunningServer) -> None:
    """robot-b took 'robot-1' first and keeps it detached (it once kept the victim's id
    refused for as long as it renewed it). Now robot-a's 'robot-1' is robot-a's own: it
    opens, detaches and resumes with its token, and robot-b can use neither that token nor
    GetSessionState on it."""
    with client(server, B_TOKEN) as b:
        b_token = detach(b, "robot-1")
        wait_detached(server)
        with client(server, A_TOKEN) as a:
            a_token = detach(a, "robot-1")
            wait_detached(server)
            code, details = status_of(lambda: run_session(
                b, m.session_config(session_id="robot-1", resume_token=a_token), GAZE[60:]))
            assert code == C.INVALID_ARGUMENT and details.startswith("config.resume_token: no resumable session")
            code, _ = status_of(lambda: b.get_session_state("robot-1", a_token))
            assert code == C.INVALID_ARGUMENT
            resumed = run_session(a, m.session_config(session_id="robot-1", resume_token=a_token,
                                                      lateness_budget_s=0.0), GAZE[60:])
            assert resumed[0].started.resumed and resumed[-1].HasField("ended")
            assert [e.time_s for e in estimates_of(resumed)][-1] == 4.0
        # robot-b's own 'robot-1' was untouched all along.
        again = run_session(b, m.session_config(session_id="robot-1", resume_token=b_token,
                                                lateness_budget_s=0.0), GAZE[60:])
        assert again[0].started.resumed


def test_a_snapshot_resumes_for_its_principal_only(server: RunningServer) -> None:
    with client(server, A_TOKEN) as a, client(server, B_TOKEN) as b:
        token = detach(a, "snap-owner")
        snapshot = bytes(a.get_session_state("snap-owner", token).snapshot)
        wait_detached(server)
        code, details = status_of(lambda: run_session(b, m.session_config(resume_snapshot=snapshot), [m.end()]))
        assert code == C.PERMISSION_DENIED
        assert details.startswith("config.resume_snapshot: the snapshot was issued to another principal")
        out = run_session(a, m.session_config(resume_snapshot=snapshot, lateness_budget_s=0.0), GAZE[60:])
        assert out[0].started.resumed and out[0].started.session_id == "snap-owner"


def test_a_snapshot_is_refused_after_end_and_on_second_use(server: RunningServer) -> None:
    """One snapshot once resumed 3 times at once under 3 new ids after its session had
    ended. Now: one of three concurrent resumes gets it (under the snapshot's own id), a
    later one is refused as used, and a snapshot of a session that then ended with End is
    refused."""
    with client(server, A_TOKEN) as a:
        token = detach(a, "single")
        snapshot = bytes(a.get_session_state("single", token).snapshot)
        wait_detached(server)

        def resume(_k: int) -> tuple[C, str]:
            try:
                out = run_session(a, m.session_config(resume_snapshot=snapshot, lateness_budget_s=0.0), GAZE[60:90])
            except grpc.RpcError as exc:
                assert isinstance(exc, grpc.Call)
                return exc.code(), exc.details() or ""
            assert out[0].started.session_id == "single"
            return C.OK, ""

        with ThreadPoolExecutor(3) as pool:
            results = list(pool.map(resume, range(3)))
        assert sorted(code.name for code, _ in results) == ["INVALID_ARGUMENT", "INVALID_ARGUMENT", "OK"]
        assert all("already resumed from" in d or "already attached" in d for code, d in results if code != C.OK)
        code, details = status_of(lambda: run_session(a, m.session_config(resume_snapshot=snapshot), [m.end()]))
        assert code == C.INVALID_ARGUMENT and "the snapshot was already resumed from" in details

        token = detach(a, "ends")
        snapshot = bytes(a.get_session_state("ends", token).snapshot)
        wait_detached(server)
        ended = run_session(a, m.session_config(session_id="ends", resume_token=token), GAZE[60:90])
        assert ended[-1].HasField("ended")
        code, details = status_of(lambda: run_session(a, m.session_config(resume_snapshot=snapshot), [m.end()]))
        assert code == C.INVALID_ARGUMENT
        assert details.startswith("config.resume_snapshot: session 'ends' ended (End) after the snapshot was taken")


def test_a_snapshot_expires(default_bundle_dir: object) -> None:
    with RunningServer(metrics_port=None, warm_up_perception=False, snapshot_ttl_s=1.0) as s, s.client() as c:
        token = detach(c, "brief")
        state = c.get_session_state("brief", token)
        assert state.snapshot_valid_for_s == 1.0
        wait_detached(s)
        time.sleep(1.5)
        code, details = status_of(lambda: run_session(c, m.session_config(resume_snapshot=state.snapshot), [m.end()]))
    assert code == C.INVALID_ARGUMENT
    assert details.startswith("config.resume_snapshot: the snapshot expired"), details


def test_churn_by_one_principal_does_not_evict_anothers_detached_session(server: RunningServer) -> None:
    """The store holds 16 detached sessions. robot-b breaks off 40 sessions in a row (it
    once evicted the oldest entry whoever it was, so robot-a's valid token was refused);
    robot-a's detached session is still there and resumes, and the evictions were
    robot-b's own, counted in helpcue_resumable_evicted_total."""
    assert server.server is not None
    metrics = server.server.metrics.registry

    def evicted() -> float:
        return sum(metrics.get_sample_value("helpcue_resumable_evicted_total", {"reason": r}) or 0.0
                   for r in ("principal_quota", "server_limit"))

    before = evicted()
    with client(server, A_TOKEN) as a, client(server, B_TOKEN) as b:
        token = detach(a, "keep-me")
        for k in range(40):
            detach(b, f"churn-{k}", GAZE[:31])
        wait_detached(server)
        out = run_session(a, m.session_config(session_id="keep-me", resume_token=token, lateness_budget_s=0.0),
                          GAZE[60:])
    assert out[0].started.resumed and out[-1].HasField("ended")
    assert evicted() - before >= 40 - 15
