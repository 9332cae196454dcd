"""Failover through a real Redis: real ``helpcue serve`` processes with ``--state-store``,
a real ``redis-server`` on a free port.

* SIGKILL of the server holding a session: the client (over both servers, ring hash)
  resumes it on the other from the last checkpoint, and every estimate it gets equals an
  unbroken run's (those after the resume too, from the first full window on).
* Redis killed mid-session: the session goes on without checkpoints and says so (a
  warning on the stream, ``helpcue_checkpoints_total{outcome="store_down"}``,
  ``helpcue_state_store_up`` 0), then checkpoints again once Redis is back.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from cluster_testing import RedisServer, ServeProcess, metric, write_snapshot_keys
from helpcue.engine import NeedEngine
from helpcue_client import Client
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import estimates_of, offline_estimates, same

pytestmark = pytest.mark.slow


def gaze(n: int) -> list[pb.ClientMessage]:
    """``n`` samples at 30 Hz: the user looks at the task, then at the robot, then back."""
    return [m.gaze_sample(i / 30, 0.0, 0.4 if (i // 90) % 2 == 0 else 0.0) for i in range(n)]


def paced(msgs: list[pb.ClientMessage], per_s: float) -> Iterator[pb.ClientMessage]:
    """``msgs`` at ``per_s`` a second."""
    for msg in msgs:
        time.sleep(1 / per_s)
        yield msg


def holding(servers: list[ServeProcess]) -> ServeProcess:
    """The server with the (one) attached session."""
    for _ in range(200):
        for s in servers:
            if metric(s.metrics_text(), "helpcue_active_sessions") == 1:
                return s
        time.sleep(0.05)
    raise AssertionError("no server holds the session")


def test_sigkill_of_the_server_holding_a_session_resumes_it_on_another(tmp_path: Path, engine: NeedEngine) -> None:
    keys = write_snapshot_keys(tmp_path / "keys")
    with RedisServer(tmp_path / "redis") as redis:
        common = ("--state-store", redis.url, "--snapshot-keys-file", str(keys))
        with ServeProcess(tmp_path, *common, name="a") as a, ServeProcess(tmp_path, *common, name="b") as b:
            inputs = gaze(300)  # 10 s
            got: list[pb.ServerMessage] = []
            killed: list[ServeProcess] = []
            with Client([a.target, b.target]) as client:
                config = m.session_config(session_id="failover-1", lateness_budget_s=0)
                for out in client.session_with_resume(config, paced(inputs, 120.0), backoff_s=0.2):
                    got.append(out)
                    if not killed and out.HasField("estimate") and out.estimate.time_s >= 3.0:
                        victim = holding([a, b])
                        victim.sigkill()
                        killed.append(victim)
            survivor = b if killed[0] is a else a
            text = survivor.metrics_text()
            assert metric(text, "helpcue_store_resumes_total", how="claimed") == 1
            assert metric(text, "helpcue_checkpoints_total", outcome="written") >= 1
    starts = [o.started for o in got if o.HasField("started")]
    assert len(starts) == 2 and starts[1].resumed and starts[1].HasField("resume_point")
    assert starts[1].resume_point.gaze_time_s >= 2.0  # a checkpoint after the estimate at 2 s at least
    assert got[-1].HasField("ended") and got[-1].ended.reason == pb.END_REASON_CLIENT_END
    # Every estimate, before the kill and after the resume, equals the unbroken run's.
    same(estimates_of(got), offline_estimates(engine, inputs))


def test_redis_killed_mid_session_stops_checkpoints_then_they_resume(tmp_path: Path, engine: NeedEngine) -> None:
    keys = write_snapshot_keys(tmp_path / "keys")
    redis = RedisServer(tmp_path / "redis").start()
    try:
        with ServeProcess(tmp_path, "--state-store", redis.url, "--snapshot-keys-file", str(keys)) as server:
            inputs = gaze(360)  # 12 s
            down, back = threading.Event(), threading.Event()
            got: list[pb.ServerMessage] = []
            seen: dict[str, float] = {}
            with Client(server.target) as client:
                config = m.session_config(session_id="store-down", lateness_budget_s=0)
                for out in client.session(config, _two_gates(inputs, down, back)):
                    got.append(out)
                    if out.HasField("estimate") and out.estimate.time_s == 3.0 and not down.is_set():
                        redis.kill()
                        down.set()
                    if out.HasField("warning") and out.warning.kind == pb.WARNING_KIND_CHECKPOINTS_STOPPED:
                        text = server.metrics_text()
                        seen["down"] = metric(text, "helpcue_checkpoints_total", outcome="store_down")
                        seen["up_gauge"] = metric(text, "helpcue_state_store_up")
                        redis.start()
                        back.set()
                    if out.HasField("warning") and out.warning.kind == pb.WARNING_KIND_CHECKPOINTS_RESUMED:
                        seen["resumed_at"] = out.warning.time_s
            text = server.metrics_text()
    finally:
        redis.kill()
    kinds = [o.warning.kind for o in got if o.HasField("warning")]
    assert kinds == [pb.WARNING_KIND_CHECKPOINTS_STOPPED, pb.WARNING_KIND_CHECKPOINTS_RESUMED]
    assert seen["down"] >= 1 and seen["up_gauge"] == 0
    assert metric(text, "helpcue_state_store_up") == 1
    assert metric(text, "helpcue_checkpoints_total", outcome="written") >= 4  # before, and again after
    assert got[-1].HasField("ended")
    same(estimates_of(got), offline_estimates(engine, inputs))  # the session itself never noticed


def _two_gates(msgs: list[pb.ClientMessage], down: threading.Event,
               back: threading.Event) -> Iterator[pb.ClientMessage]:
    """Up to 4 s; after Redis is down, up to 8 s; after it is back, the rest."""
    for k, msg in enumerate(msgs):
        if k == 120:
            assert down.wait(60)
        if k == 240:
            assert back.wait(60)
        time.sleep(1 / 150)
        yield msg


def _detach(client: Client, config: pb.ClientMessage, gaze_to_s: float, after_s: float) -> pb.SessionStarted:
    """A stream with ``config`` and gaze after ``after_s`` up to ``gaze_to_s``, cancelled once
    the estimate at ``gaze_to_s`` is in (the session detaches); its SessionStarted."""
    stop = threading.Event()

    def inputs() -> Iterator[pb.ClientMessage]:
        yield from (m.gaze_sample(i / 30, 0.0, 0.3) for i in range(round(gaze_to_s * 30) + 1) if i / 30 > after_s)
        stop.wait(30)

    stream = client.session(config, inputs(), send_end=False)
    started = next(stream).started
    for out in stream:
        if out.HasField("estimate") and out.estimate.time_s >= gaze_to_s:
            break
    stream.close()  # cancels the call
    stop.set()
    return started


def test_a_session_resumed_elsewhere_is_not_resumed_from_a_stale_copy(tmp_path: Path) -> None:
    """Detached on A, resumed on B and detached there, then back on A with A's old token: A
    drops its own (older) copy and continues from B's checkpoint."""
    from dataclasses import replace

    from helpcue.server.config import ServerConfig
    from server_testing import RunningServer

    keys = write_snapshot_keys(tmp_path / "keys")
    with RedisServer(tmp_path / "redis") as redis:
        config = ServerConfig(port=0, metrics_port=None, warm_up_perception=False, state_store=redis.url,
                              snapshot_keys_file=keys)
        with RunningServer(config) as a, RunningServer(replace(config)) as b:
            base = m.session_config(session_id="wanders", lateness_budget_s=0)
            with a.client() as ca, b.client() as cb:
                first = _detach(ca, base, 2.0, -1.0)
                time.sleep(0.3)  # A writes the state it detached with to the store
                again = m.session_config(session_id="wanders", lateness_budget_s=0, resume_token=first.resume_token)
                on_b = _detach(cb, again, 4.0, 2.0)
                assert on_b.resumed and on_b.resumed_after_time_s == pytest.approx(2.0)
                time.sleep(0.3)  # and so does B
                # back to A, with the token A gave (the one B was resumed with: still good once more)
                out = list(ca.session(again, [m.gaze_sample(4.5, 0.0, 0.3)]))
    assert out[0].started.resumed and out[0].started.resumed_after_time_s == pytest.approx(4.0)  # B's state
    assert out[-1].HasField("ended")
