"""Sessions against a real server on port 0: OpenFace gaze + utterances, isolation,
decimation, resume, state, scoring, health, reflection and metrics."""

from __future__ import annotations

import math
import threading
import urllib.request
from collections.abc import Iterator

import grpc
import pytest
from grpc_health.v1 import health_pb2
from grpc_reflection.v1alpha import reflection_pb2
from helpcue.engine import NeedEngine
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.sources import merge, openface_gaze
from server_testing import (
    OPENFACE_V1,
    RunningServer,
    estimates_of,
    health_stub,
    offline_estimates,
    reflection_stub,
    run_session,
    same,
)


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def openface_inputs() -> list[pb.ClientMessage]:
    """The real OpenFace recording, three times over, plus three utterances, in time order.

    The file's timestamps are 1 ms apart (100 frames in 0.1 s); its frames are re-timed to
    30 fps so that the session spans 10 s of the engine's clock.
    """
    frames = openface_gaze(OPENFACE_V1)
    gaze = []
    for i in range(3 * len(frames)):
        g = pb.ClientMessage()
        g.CopyFrom(frames[i % len(frames)])
        g.gaze_sample.capture_time_s = i / 30
        gaze.append(g)
    utts = [m.utterance(0.4, 1.2, "where does this piece go"), m.utterance(2.0, 2.6, "ok I think I have it"),
            m.utterance(6.0, 7.1, "can you show me")]
    return list(merge(gaze, utts))


def test_openface_session_equals_the_offline_engine(server: RunningServer, engine: NeedEngine) -> None:
    inputs = openface_inputs()
    with server.client() as c:
        out = run_session(c, m.session_config(session_id="of-1"), inputs)
    kinds = [o.WhichOneof("kind") for o in out]
    assert kinds[0] == "started" and kinds[-1] == "ended"
    assert out[0].started.session_id == "of-1" and out[0].started.bundle_name == engine.name
    transcripts = [o.transcript for o in out if o.HasField("transcript")]
    assert [t.text for t in transcripts] == ["where does this piece go", "ok I think I have it", "can you show me"]
    assert transcripts[0].p_help == pytest.approx(float(engine.score_texts(["where does this piece go"])[0]))
    ests = estimates_of(out)
    assert len(ests) == math.floor(299 / 30 * engine.params.fusion.rate_hz + 1e-9) + 1  # a tick per period, 0 .. 9.97 s
    same(ests, offline_estimates(engine, inputs))
    assert out[-1].ended.reason == pb.END_REASON_CLIENT_END
    assert out[-1].ended.estimates_sent == len(ests)
    assert all(e.server_latency_s >= 0 for e in ests)
    assert {e.gaze_direction for e in ests} - {pb.GAZE_DIRECTION_UNSPECIFIED}
    assert server.wait_inactive() == 0


def test_two_sessions_at_once_stay_isolated(server: RunningServer, engine: NeedEngine) -> None:
    a = openface_inputs()
    # The second robot sees a user who looks at the task, then at the robot, and asks.
    b = [m.gaze_sample(i / 30, 0.0, 0.45 if (i // 40) % 2 == 0 else 0.0) for i in range(240)]
    b.insert(120, m.utterance(3.0, 3.9, "can you help me with this"))
    results: dict[str, list[pb.ServerMessage]] = {}

    def run(name: str, inputs: list[pb.ClientMessage]) -> None:
        with server.client() as c:
            results[name] = run_session(c, m.session_config(session_id=f"iso-{name}"), inputs)

    threads = [threading.Thread(target=run, args=(n, x)) for n, x in (("a", a), ("b", b))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    same(estimates_of(results["a"]), offline_estimates(engine, a))
    same(estimates_of(results["b"]), offline_estimates(engine, b))
    assert estimates_of(results["a"]) != estimates_of(results["b"])


def test_batched_gaze_samples_equal_single_ones(server: RunningServer, engine: NeedEngine) -> None:
    inputs = openface_inputs()
    batched = list(m.batched_gaze(inputs, 3))
    assert len(batched) < len(inputs) / 2
    run = [pb.ClientMessage(gaze_sample=g) for g in batched.pop().gaze_samples.samples]
    batched.append(m.gaze_samples([*run, m.gaze_sample(99.0, 5.0, 0.0)]))  # a bad sample at the end
    with server.client() as c:
        out = run_session(c, m.session_config(), batched)
    rejected = [o.input_rejected for o in out if o.HasField("input_rejected")]
    assert [r.field for r in rejected] == [f"gaze_samples.samples[{len(run)}].gaze_angle_x_rad"]
    same(estimates_of(out), offline_estimates(engine, inputs))


def test_decimation_and_outputs(server: RunningServer, engine: NeedEngine) -> None:
    inputs = [m.gaze_sample(i / 30, 0.0, 0.45 if (i // 50) % 2 == 0 else 0.0) for i in range(600)]
    cfg = m.session_config(estimate_decimation=5, outputs=["estimate"])
    with server.client() as c:
        out = run_session(c, cfg, inputs)
    assert out[0].started.estimate_rate_hz == pytest.approx(out[0].started.fusion_rate_hz / 5)
    assert not any(o.HasField("transcript") for o in out)
    full = offline_estimates(engine, inputs)
    rate = engine.params.fusion.rate_hz
    same(estimates_of(out), [e for e in full if round(e.t_s * rate) % 5 == 0])


def test_resume_after_cancel_continues_the_session(server: RunningServer, engine: NeedEngine) -> None:
    inputs = [m.gaze_sample(i / 30, 0.0, 0.45 if (i // 50) % 2 == 0 else 0.0) for i in range(300)]
    inputs.insert(190, m.utterance(5.5, 6.4, "I am stuck"))  # before the gaze sample at 6.4 s
    first, rest = inputs[:121], inputs[121:]  # gaze up to t = 4.0 s
    cfg = m.session_config(session_id="resume-1", lateness_budget_s=0.0)
    got: list[pb.NeedEstimate] = []
    with server.client() as c:
        stream = c.session(cfg, iter(first), send_end=False)
        started = next(stream).started
        for o in stream:  # the estimate at 4.0 s proves every input sent so far reached the engine
            if o.HasField("estimate"):
                got.append(o.estimate)
                if o.estimate.time_s >= 4.0 - 1e-9:
                    break
        stream.close()  # cancels the call
        assert server.wait_inactive() == 0
        state = c.get_session_state("resume-1", started.resume_token)
        assert not state.attached and state.resumable_for_s > 0 and state.snapshot
        cfg2 = m.session_config(session_id="resume-1", resume_token=started.resume_token, lateness_budget_s=0.0)
        out = run_session(c, cfg2, rest)
    assert out[0].started.resumed and out[0].started.resumed_after_time_s == pytest.approx(4.0)
    same(got + estimates_of(out), offline_estimates(engine, inputs))
    with server.client() as c, pytest.raises(grpc.RpcError) as info:
        run_session(c, cfg2, [])  # the token was used up by the resume
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT


def test_resume_from_a_snapshot(server: RunningServer, engine: NeedEngine) -> None:
    inputs = [m.gaze_sample(i / 30, 0.02, 0.45 if (i // 70) % 2 == 0 else 0.01) for i in range(240)]
    inputs.insert(60, m.utterance(1.2, 1.9, "which one is next"))
    half = 92  # up to the gaze sample at 3.0 s
    cfg = m.session_config(session_id="snap-1", lateness_budget_s=0.0)
    with server.client() as c:
        stream = c.session(cfg, iter(inputs[:half]), send_end=False)
        started = next(stream).started
        got = []
        for o in stream:  # the estimate at 3.0 s proves every input sent so far reached the engine
            if o.HasField("estimate"):
                got.append(o.estimate)
                if o.estimate.time_s >= 3.0 - 1e-9:
                    break
        state = c.get_session_state("snap-1", started.resume_token)
        assert state.attached
        stream.close()
        out = run_session(c, m.session_config(resume_snapshot=state.snapshot, lateness_budget_s=0.0), inputs[half:])
    assert out[0].started.resumed
    same(got + estimates_of(out), offline_estimates(engine, inputs))


def test_score_utterance(server: RunningServer, engine: NeedEngine) -> None:
    with server.client() as c:
        for text in ("where does this piece go", "this is fun"):
            assert c.score_utterance(text) == pytest.approx(float(engine.score_texts([text])[0]), abs=1e-7)


def test_health_reflection_and_metrics(server: RunningServer) -> None:
    with grpc.insecure_channel(server.target) as ch:
        health = health_stub(ch)
        for service in ("", "helpcue.v1.NeedService"):
            resp = health.Check(health_pb2.HealthCheckRequest(service=service))
            assert resp.status == health_pb2.HealthCheckResponse.SERVING
        refl = reflection_stub(ch)
        answers = list(refl.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")])))
        names = {s.name for s in answers[0].list_services_response.service}
        assert {"helpcue.v1.NeedService", "grpc.health.v1.Health"} <= names
    assert server.server is not None and server.server.metrics_port
    body = urllib.request.urlopen(f"http://127.0.0.1:{server.server.metrics_port}/metrics", timeout=5).read().decode()
    for name in ("helpcue_active_sessions", "helpcue_inputs_total", "helpcue_estimates_total",
                 "helpcue_stage_seconds_bucket", "helpcue_estimate_lag_seconds_bucket", "helpcue_batch_sessions",
                 'helpcue_bundle_info{name="default"'):
        assert name in body
