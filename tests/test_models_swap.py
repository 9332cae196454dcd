"""Live version swaps: sessions stream while versions are loaded, promoted, rolled back and
unloaded. Zero failed streams, zero gaps in estimates, old sessions keep their version,
new ones get the new default; migration at a window boundary (state restored or a
fresh window, equal to the offline engine); unload refused while in use; canary share."""

from __future__ import annotations

import math
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from helpcue.engine import NeedEngine, Session
from helpcue.inputs import GazeSample
from helpcue.server.models.registry import canary_bucket
from helpcue.session import SessionState
from helpcue_client import ModelAdminClient
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from models_testing import BUNDLE, RATE_HZ, Stream, gaze, repository_config, small_repository
from server_testing import RunningServer, status_of


@pytest.fixture(scope="module")
def repo() -> Path:
    return small_repository()


@pytest.fixture()
def server(repo: Path) -> Iterator[RunningServer]:
    with RunningServer(repository_config(repo)) as srv:
        yield srv


def assert_no_gaps(stream: Stream) -> None:
    """The stream ended cleanly, and its estimates are every tick from 0 to its end."""
    assert stream.error is None, stream.error
    assert stream.kinds()[0] == "started" and stream.kinds()[-1] == "ended"
    times = [e.time_s for e in stream.estimates()]
    assert times, "no estimates"
    ticks = [round(t * RATE_HZ) for t in times]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks))), "a gap or a repeat in the estimates"
    assert ticks[0] == 0 and all(abs(t * RATE_HZ - k) < 1e-6 for t, k in zip(times, ticks, strict=True))
    assert stream.outputs[-1].ended.estimates_sent == len(times)


def test_swap_while_sessions_stream(server: RunningServer) -> None:
    with ModelAdminClient(server.target) as admin, server.client() as client:
        old = [Stream(client, session_id=f"old-{i}", duration_s=5.0).start() for i in range(4)]
        for s in old:
            assert s.started.wait(10)
        time.sleep(0.5)
        admin.load(BUNDLE, 2)
        admin.load(BUNDLE, 3)
        for version in (2, 3, 1, 2):  # swaps while the old sessions stream
            admin.set_default(BUNDLE, version)
            time.sleep(0.1)
        new = [Stream(client, session_id=f"new-{i}", duration_s=2.0).start() for i in range(3)]
        for s in new:
            assert s.started.wait(10)
        listing = {v.bundle_version: v for v in admin.list()}
        assert listing[1].active_sessions == 4 and listing[2].active_sessions == 3
        for s in old + new:
            s.join()
            assert_no_gaps(s)
        assert all(e.bundle_version == 1 and e.bundle_name == BUNDLE for s in old for e in s.estimates())
        assert all(e.bundle_version == 2 for s in new for e in s.estimates())
        assert all(s.outputs[0].started.bundle_version == 2 for s in new)
        assert server.wait_inactive() == 0
        # Now nothing uses version 1 or 3: both can go.
        admin.unload(BUNDLE, 1)
        admin.unload(BUNDLE, 3)
        assert [(v.bundle_version, v.status) for v in admin.list()] == [(2, 2)]


def test_unload_refused_while_in_use_then_forced(server: RunningServer) -> None:
    with ModelAdminClient(server.target) as admin, server.client() as client:
        admin.load(BUNDLE, 2)
        stream = Stream(client, session_id="pinned", duration_s=4.0).start()
        assert stream.started.wait(10)
        admin.set_default(BUNDLE, 2)
        code, details = status_of(lambda: admin.unload(BUNDLE, 2))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "is the default of 'lab'" in details
        code, details = status_of(lambda: admin.unload(BUNDLE, 1))
        assert code == grpc.StatusCode.FAILED_PRECONDITION
        assert "version 1 is used by 1 session(s) (1 attached, 0 resumable)" in details
        time.sleep(1.0)
        assert admin.unload(BUNDLE, 1, force=True).sessions_migrated == 1
        assert [v.bundle_version for v in admin.list()] == [2]
        stream.join()
        assert_no_gaps(stream)
        migrated = [o.migrated for o in stream.outputs if o.HasField("migrated")]
        assert len(migrated) == 1
        mig = migrated[0]
        assert (mig.from_bundle_version, mig.bundle_version) == (1, 2)
        assert mig.mode == pb.MIGRATION_MODE_STATE_RESTORED and "version 1 was unloaded" in mig.message
        versions = [e.bundle_version for e in stream.estimates()]
        boundary = round(mig.boundary_time_s * RATE_HZ)
        assert versions == [1] * (boundary + 1) + [2] * (len(versions) - boundary - 1)


def _offline(v_from: NeedEngine, v_to: NeedEngine, n: int, at: int, mode: str) -> list[tuple[float, float, int]]:
    """The same session run by the engines directly: samples before ``at`` on ``v_from``
    (advanced to the last of them, as a lateness budget of 0 does), the rest on ``v_to``."""
    s = v_from.new_session()
    samples = [GazeSample(t_s=i / 30.0, gaze_angle_x=gaze(i / 30.0).gaze_sample.gaze_angle_x_rad,
                          gaze_angle_y=gaze(i / 30.0).gaze_sample.gaze_angle_y_rad) for i in range(n)]
    for x in samples[:at]:
        s.push_gaze(x)
    ests = s.advance(samples[at - 1].t_s)
    if mode == "restored":
        s2 = Session(v_to, SessionState.restore(v_to.params, s.snapshot()))
    else:
        s2 = v_to.new_session(start_s=ests[-1].t_s + 1e-6)
    for x in samples[at:]:
        s2.push_gaze(x)
    ests += s2.finish()
    return [(e.t_s, e.p_need, e.bundle_version) for e in ests]


@pytest.mark.parametrize(("to", "mode"), [(2, pb.MIGRATION_MODE_STATE_RESTORED), (3, pb.MIGRATION_MODE_FRESH_WINDOW)])
def test_migrate_at_a_window_boundary(server: RunningServer, repo: Path, to: int, mode: int) -> None:
    n, at = 150, 75  # 5 s of samples; Migrate sent before the sample at 2.5 s
    with ModelAdminClient(server.target) as admin, server.client() as client:
        admin.load(BUNDLE, to)
        stream = Stream(client, session_id=f"migrating-{to}", duration_s=n / 30, step_s=0.0,
                        migrate_at_s=at / 30, migrate_to=to).start().join()
    assert_no_gaps(stream)
    kinds = stream.kinds()
    migrated = stream.outputs[kinds.index("migrated")].migrated
    assert kinds.count("migrated") == 1 and migrated.mode == mode
    assert (migrated.from_bundle_version, migrated.bundle_version) == (1, to)
    assert migrated.window_len == (12 if to == 3 else 20) and migrated.message == "requested by the client"
    before = [o.estimate for o in stream.outputs[: kinds.index("migrated")] if o.HasField("estimate")]
    after = [o.estimate for o in stream.outputs[kinds.index("migrated"):] if o.HasField("estimate")]
    assert {e.bundle_version for e in before} == {1} and {e.bundle_version for e in after} == {to}
    assert before[-1].time_s == migrated.boundary_time_s
    offline = _offline(NeedEngine.load(repo / BUNDLE / "1"), NeedEngine.load(repo / BUNDLE / str(to)), n, at,
                       "restored" if to == 2 else "fresh")
    assert [(e.time_s, e.p_need, e.bundle_version) for e in stream.estimates()] == offline


def test_migrate_to_a_version_not_loaded_is_rejected_in_band(server: RunningServer) -> None:
    with server.client() as client:
        stream = Stream(client, session_id="no-such", duration_s=1.0, step_s=0.0, migrate_at_s=0.5,
                        migrate_to=5).start().join()
    assert_no_gaps(stream)
    rejected = [o.input_rejected for o in stream.outputs if o.HasField("input_rejected")]
    assert len(rejected) == 1 and rejected[0].field == "migrate.bundle_version"
    assert "version 5 is not loaded" in rejected[0].message and rejected[0].status_code == 3


def test_rollback(server: RunningServer) -> None:
    def started_version(client: object, sid: str) -> int:
        out = list(client.session(m.session_config(session_id=sid, bundle_name=BUNDLE),  # type: ignore[attr-defined]
                                  [m.gaze_sample(0.1, 0.0, 0.0)]))
        return int(out[0].started.bundle_version)

    with ModelAdminClient(server.target) as admin, server.client() as client:
        code, details = status_of(lambda: admin.rollback(BUNDLE))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "no earlier default" in details
        admin.load(BUNDLE, 2)
        admin.load(BUNDLE, 3)
        admin.set_default(BUNDLE, 2)
        admin.set_default(BUNDLE, 3)
        assert started_version(client, "r1") == 3
        assert (admin.rollback(BUNDLE).from_version, started_version(client, "r2")) == (3, 2)
        assert (admin.rollback(BUNDLE).to_version, started_version(client, "r3")) == (1, 1)
        assert status_of(lambda: admin.rollback(BUNDLE))[0] == grpc.StatusCode.FAILED_PRECONDITION
        # A rollback ends a canary.
        admin.set_canary(BUNDLE, 2, 100.0)
        assert started_version(client, "r4") == 2
        admin.set_default(BUNDLE, 3)
        admin.rollback(BUNDLE)
        assert started_version(client, "r5") == 1
        assert all(v.canary_percent == 0 for v in admin.list())


def test_canary_share_of_new_sessions(server: RunningServer) -> None:
    n, percent = 400, 25.0
    with ModelAdminClient(server.target) as admin, server.client() as client:
        admin.load(BUNDLE, 2)
        code, details = status_of(lambda: admin.set_canary(BUNDLE, 1, 10.0))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "is the default" in details
        assert "sha256" in admin.set_canary(BUNDLE, 2, percent).assignment_rule
        got = {}
        for i in range(n):
            sid = f"robot-{i}"
            out = list(client.session(m.session_config(session_id=sid, bundle_name=BUNDLE), []))
            got[sid] = out[0].started.bundle_version
        # Pinned by session: a client asking for a version gets it, never the canary.
        out = list(client.session(m.session_config(bundle_name=BUNDLE, bundle_version=1), []))
        assert out[0].started.bundle_version == 1
        listing = {v.bundle_version: v for v in admin.list()}
        assert server.server is not None
        metrics = urllib.request.urlopen(f"http://127.0.0.1:{server.server.metrics_port}/metrics").read().decode()
    # Exact: the documented bucket rule decides every session ...
    assert all(v == (2 if canary_bucket(sid) < percent * 100 else 1) for sid, v in got.items())
    # ... and the share is within a binomial tolerance (4 sigma) of the percentage.
    canary = sum(v == 2 for v in got.values())
    sigma = math.sqrt(n * percent / 100 * (1 - percent / 100))
    assert abs(canary - n * percent / 100) <= 4 * sigma
    assert listing[2].sessions_canary == canary and listing[1].sessions_default == n - canary
    assert listing[2].canary_percent == percent and listing[2].status == 3  # CANARY
    assert f'helpcue_version_sessions_total{{assignment="canary",name="lab",version="2"}} {float(canary)}' in metrics
    assert 'helpcue_canary_percent{name="lab",version="2"} 25.0' in metrics
    with ModelAdminClient(server.target) as admin:
        admin.set_default(BUNDLE, 2)  # promotion ends the canary
        assert {v.bundle_version: v.status for v in admin.list()} == {1: 1, 2: 2}


def test_resume_keeps_the_version_after_a_swap(server: RunningServer) -> None:
    with ModelAdminClient(server.target) as admin, server.client() as client:
        call = client.stub.Session(iter([m.session_config(session_id="resumer", bundle_name=BUNDLE,
                                                          lateness_budget_s=0.0),
                                         *[gaze(i / 30) for i in range(30)]]))
        first = next(call)
        assert first.started.bundle_version == 1
        for _ in range(3):
            next(call)
        call.cancel()
        deadline = time.monotonic() + 5
        while server.active() and time.monotonic() < deadline:
            time.sleep(0.01)
        admin.load(BUNDLE, 2)
        admin.set_default(BUNDLE, 2)
        assert {v.bundle_version: v.resumable_sessions for v in admin.list()}[1] == 1
        cfg = m.session_config(session_id="resumer", bundle_name=BUNDLE, lateness_budget_s=0.0,
                               resume_token=first.started.resume_token)
        out = list(client.session(cfg, [gaze(i / 30) for i in range(30, 60)]))
    assert out[0].started.resumed and out[0].started.bundle_version == 1
    assert {o.estimate.bundle_version for o in out if o.HasField("estimate")} == {1}
