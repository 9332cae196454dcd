"""``helpcue serve --workers 2``: two real worker processes behind one port.

* sessions spread over the workers (one connection each; the kernel picks the worker);
* model state is shared: a load and a new default through one connection are seen by
  both workers (``models list`` shows each worker's view, and that they agree), and new
  sessions on either worker get the new default; a failed load leaves both unchanged;
* one Prometheus endpoint carries both workers' series;
* health is SERVING only while every worker is: a worker killed makes it NOT_SERVING until
  the parent has started it again, with the state it had (versions, defaults).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from cluster_testing import ServeProcess, metric
from grpc_health.v1 import health_pb2
from helpcue_client import ModelAdminClient
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc
from helpcue_client.proto import model_admin_pb2 as apb
from models_testing import BUNDLE, copy_version, small_repository
from server_testing import REPO, health_stub

pytestmark = pytest.mark.slow


def held(config: pb.ClientMessage, stop: threading.Event) -> Iterator[pb.ClientMessage]:
    yield config
    yield m.gaze_sample(0.0, 0.0, 0.3)
    stop.wait(60)


def open_sessions(target: str, n: int, stop: threading.Event, prefix: str) -> list[int]:
    """``n`` sessions, each on a connection of its own (as robots in processes of their own:
    channels in one process share connections unless told not to), left open; their versions."""
    versions: list[int] = []
    for k in range(n):
        channel = grpc.insecure_channel(target, options=[("grpc.use_local_subchannel_pool", 1)])
        stub = pb_grpc.NeedServiceStub(channel)  # type: ignore[no-untyped-call]
        config = m.session_config(session_id=f"{prefix}-{k}", bundle_name=BUNDLE)
        stream = stub.Session(held(config, stop))
        versions.append(next(stream).started.bundle_version)
        threading.Thread(target=lambda s=stream, c=channel: ([None for _ in s], c), daemon=True).start()
    return versions


def views(target: str) -> apb.ListResponse:
    with ModelAdminClient(target) as admin:
        resp: apb.ListResponse = admin.stub.List(apb.ListRequest(), timeout=30)
        return resp


def registry_of(view: apb.WorkerView) -> list[tuple[str, int, int]]:
    return sorted((v.bundle_name, v.bundle_version, v.status) for v in view.versions)


def health(target: str) -> int:
    with grpc.insecure_channel(target) as channel:
        try:
            status: int = health_stub(channel).Check(health_pb2.HealthCheckRequest(service=""), timeout=2).status
        except grpc.RpcError:
            return -1
        return status


@pytest.fixture
def workers(tmp_path: Path) -> Iterator[ServeProcess]:
    models = tmp_path / "models"
    shutil.copytree(small_repository(), models)
    with ServeProcess(tmp_path, "--workers", "2", "--models-dir", str(models), "--bundles", f"{BUNDLE}:1",
                      name="workers") as server:
        yield server


def test_two_workers_share_one_port_and_their_model_state(workers: ServeProcess, tmp_path: Path) -> None:
    target = workers.target
    stop = threading.Event()
    try:
        assert set(open_sessions(target, 16, stop, "a")) == {1}
        text = workers.metrics_text()
        per_worker = [metric(text, "helpcue_active_sessions", worker=str(i)) for i in (0, 1)]
        assert sum(per_worker) == 16 and min(per_worker) >= 1  # spread (all 16 on one: p = 2 ** -15)
        assert [metric(text, "helpcue_worker_up", worker=str(i)) for i in (0, 1)] == [1, 1]
        listed = views(target)
        assert [w.worker for w in listed.workers] == [0, 1] and not listed.workers_differ
        assert sum(v.active_sessions for v in listed.versions) == 16  # the sessions of both

        with ModelAdminClient(target) as admin:  # through one connection: one worker takes it
            assert admin.load(BUNDLE, 2).version.bundle_version == 2
            admin.set_default(BUNDLE, 2)
        listed = views(target)
        assert not listed.workers_differ
        for w in listed.workers:
            assert registry_of(w) == [(BUNDLE, 1, apb.VERSION_STATUS_LOADED), (BUNDLE, 2, apb.VERSION_STATUS_DEFAULT)]
        # new sessions on either worker get the new default
        assert set(open_sessions(target, 12, stop, "b")) == {2}
        text = workers.metrics_text()
        assert all(metric(text, "helpcue_version_sessions_total", name=BUNDLE, version="2", worker=str(i)) >= 1
                   for i in (0, 1))

        # a load that fails (a changed file) changes neither worker
        bad = copy_version(workers.folder / "models" / BUNDLE / "1", workers.folder / "models", 4)
        (bad / "fusion.onnx").write_bytes(b"not a model")
        with ModelAdminClient(target) as admin:
            with pytest.raises(grpc.RpcError) as err:
                admin.load(BUNDLE, 4)
            assert err.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        after = views(target)
        assert not after.workers_differ
        assert [registry_of(w) for w in after.workers] == [registry_of(w) for w in listed.workers]

        command = subprocess.run([sys.executable, "-m", "helpcue.cli", "models", "list", "--target", target],
                                 cwd=REPO, capture_output=True, text=True, timeout=60, check=True)
        assert "workers: 2, their registries agree" in command.stdout
    finally:
        stop.set()


def test_health_is_serving_only_while_every_worker_is(workers: ServeProcess) -> None:
    target = workers.target
    with ModelAdminClient(target) as admin:
        admin.load(BUNDLE, 2)
        admin.set_default(BUNDLE, 2)
    deadline = time.monotonic() + 30  # each worker asks the other every 0.5 s
    while health(target) != health_pb2.HealthCheckResponse.SERVING:
        assert time.monotonic() < deadline, "never SERVING"
        time.sleep(0.05)
    pids = {w.worker: w.pid for w in views(target).workers}
    os.kill(pids[1], signal.SIGKILL)
    seen = set()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        status = health(target)  # a new connection each time: either worker (the dead one refuses)
        seen.add(status)
        if health_pb2.HealthCheckResponse.NOT_SERVING in seen and status == health_pb2.HealthCheckResponse.SERVING:
            break
        time.sleep(0.05)
    assert health_pb2.HealthCheckResponse.NOT_SERVING in seen  # while worker 1 was down
    listed = views(target)
    assert {w.worker: w.pid for w in listed.workers}[1] != pids[1]  # started again ...
    assert not listed.workers_differ  # ... with the state it had: lab 2 loaded and the default
    assert registry_of(listed.workers[1]) == [(BUNDLE, 1, apb.VERSION_STATUS_LOADED),
                                              (BUNDLE, 2, apb.VERSION_STATUS_DEFAULT)]


def test_a_session_detached_on_one_worker_resumes_on_either(workers: ServeProcess) -> None:
    """Each resume comes on a new connection, which the kernel may give to the other worker:
    that one gets the detached session handed over (8 sessions: all on their own worker
    again has p = 2 ** -8; without the hand-over about half were refused)."""
    tokens = {}
    for k in range(8):
        channel = grpc.insecure_channel(workers.target, options=[("grpc.use_local_subchannel_pool", 1)])
        stub = pb_grpc.NeedServiceStub(channel)  # type: ignore[no-untyped-call]
        config = m.session_config(session_id=f"moved-{k}", bundle_name=BUNDLE, lateness_budget_s=0)
        gaze = [m.gaze_sample(i / 30, 0.0, 0.3) for i in range(61)]
        stop = threading.Event()

        def inputs(c: pb.ClientMessage = config, g: list[pb.ClientMessage] = gaze,
                   s: threading.Event = stop) -> Iterator[pb.ClientMessage]:
            yield c
            yield from g
            s.wait(30)

        call = stub.Session(inputs())
        tokens[k] = next(call).started.resume_token
        for out in call:
            if out.HasField("estimate") and out.estimate.time_s == 2.0:
                break
        call.cancel()  # the stream breaks off: the session is kept for a resume
        stop.set()
        channel.close()
    time.sleep(0.5)  # the cancelled streams detach
    for k, token in tokens.items():
        channel = grpc.insecure_channel(workers.target, options=[("grpc.use_local_subchannel_pool", 1)])
        stub = pb_grpc.NeedServiceStub(channel)  # type: ignore[no-untyped-call]
        again = m.session_config(session_id=f"moved-{k}", bundle_name=BUNDLE, lateness_budget_s=0,
                                 resume_token=token)
        out = list(stub.Session(iter([again, m.gaze_sample(3.0, 0.0, 0.3), m.end()])))
        assert out[0].started.resumed and out[0].started.resumed_after_time_s == 2.0
        assert [o.estimate.time_s for o in out if o.HasField("estimate")] == [2.25, 2.5, 2.75, 3.0]  # at 4 Hz
        channel.close()
