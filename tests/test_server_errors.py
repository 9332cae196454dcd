"""Every error path of the server, with its status code, against real servers on port 0."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import grpc
import pytest
from helpcue.engine import NeedEngine
from helpcue.errors import (
    AccessError,
    BackendError,
    BundleError,
    DrainingError,
    InputError,
    LimitError,
    OrderError,
    ParameterError,
    ProtocolError,
)
from helpcue.server.status import status_for
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import RunningServer, estimates_of, offline_estimates, run_session, same, status_of

C = grpc.StatusCode


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def gaze(n: int, start_s: float = 0.0) -> list[pb.ClientMessage]:
    return [m.gaze_sample(start_s + i / 30, 0.0, 0.3) for i in range(n)]


def open_stream(msgs: list[pb.ClientMessage], stop: threading.Event) -> Iterator[pb.ClientMessage]:
    """``msgs``, then keep the stream open (no End, no half-close) until ``stop``."""
    yield from msgs
    stop.wait(30)


def test_status_mapping_is_the_documented_one() -> None:
    assert status_for(InputError("x", field="f")) == C.INVALID_ARGUMENT
    assert status_for(OrderError("x", field="f")) == C.INVALID_ARGUMENT
    assert status_for(LimitError("x")) == C.RESOURCE_EXHAUSTED
    assert status_for(ProtocolError("x")) == C.FAILED_PRECONDITION
    assert status_for(BackendError("x")) == C.UNIMPLEMENTED
    assert status_for(BundleError("x")) == C.FAILED_PRECONDITION
    assert status_for(ParameterError("x")) == C.FAILED_PRECONDITION
    assert status_for(DrainingError("x")) == C.UNAVAILABLE
    assert status_for(AccessError("x")) == C.PERMISSION_DENIED
    assert status_for(RuntimeError("bug")) == C.INTERNAL


def test_the_error_tree_is_the_one_drawn_in_errors_py() -> None:
    """Each error's base is the one ``helpcue.errors``'s docstring draws: DrainingError
    inside the tree, ParameterError a branch of its own (not a BundleError)."""
    import helpcue.errors as errors

    bases = {name: [b.__name__ for b in getattr(errors, name).__bases__] for name in errors.__all__}
    assert bases == {"HelpcueError": ["Exception"], "InputError": ["HelpcueError", "ValueError"],
                     "OrderError": ["InputError"], "BundleError": ["HelpcueError"],
                     "ParameterError": ["HelpcueError", "ValueError"], "ProtocolError": ["HelpcueError"],
                     "LimitError": ["HelpcueError"], "BackendError": ["HelpcueError"],
                     "DrainingError": ["HelpcueError"], "AccessError": ["HelpcueError"]}
    doc = errors.__doc__ or ""
    for name in errors.__all__:
        assert name in doc, name
    # the modules the docstring names exist
    import importlib
    import re

    for module in re.findall(r":mod:`([\w.]+)`", doc):
        importlib.import_module(module)


def test_first_message_must_be_a_config(server: RunningServer) -> None:
    with server.client() as c:
        code, details = status_of(lambda: run_session(c, m.gaze_sample(0.0, 0.0, 0.0), []))
        assert code == C.FAILED_PRECONDITION and "config" in details
        call = c.stub.Session(iter([]))
        code, details = status_of(lambda: list(call))
        assert code == C.FAILED_PRECONDITION and "SessionConfig" in details
    assert server.wait_inactive() == 0


@pytest.mark.parametrize(
    ("config", "code", "field"),
    [
        (m.session_config(session_id="bad id!"), C.INVALID_ARGUMENT, "config.session_id"),
        (m.session_config(bundle_name="nope"), C.INVALID_ARGUMENT, "config.bundle_name"),
        (m.session_config(bundle_version=99), C.INVALID_ARGUMENT, "config.bundle_version"),
        (m.session_config(lateness_budget_s=1e6), C.INVALID_ARGUMENT, "config.lateness_budget_s"),
        (m.session_config(estimate_decimation=10_000), C.INVALID_ARGUMENT, "config.estimate_decimation"),
        (m.session_config(center_offset_x_rad=2.0), C.INVALID_ARGUMENT, "config.calibration.center_offset_x_rad"),
        (m.session_config(camera_px=(-1.0, 500.0, 320.0, 240.0)), C.INVALID_ARGUMENT, "config.camera.fx_px"),
        (m.session_config(session_id="x", resume_token="never-issued"), C.INVALID_ARGUMENT, "config.resume_token"),
        (m.session_config(resume_snapshot=b"{not json"), C.INVALID_ARGUMENT, "config.resume_snapshot"),
        (pb.ClientMessage(config=pb.SessionConfig(record=True)), C.UNIMPLEMENTED, "config.record"),
    ],
)
def test_bad_configs(server: RunningServer, config: pb.ClientMessage, code: grpc.StatusCode, field: str) -> None:
    with server.client() as c:
        got, details = status_of(lambda: run_session(c, config, gaze(3)))
    assert got == code
    assert details.startswith(field + ":"), details


def test_bad_inputs_are_rejected_in_band_and_the_session_goes_on(server: RunningServer, engine: NeedEngine) -> None:
    good = gaze(100)
    bad = [
        m.gaze_sample(0.1, 9.0, 0.0),  # angle out of range
        m.gaze_sample(0.05, 0.0, 0.0),  # back in time
        m.gaze_sample(0.35, 0.0, 0.0, confidence=2.0),
        m.utterance(0.5, 0.2, "ends before it starts"),
        m.utterance(0.5, 0.6, "   "),
        pb.ClientMessage(),  # empty oneof
        m.robot_speech(float("nan"), 1.0),
        m.audio_chunk(0.0, b"\x00" * 320, sample_rate_hz=12345),
        m.video_frame(0.5, b"not a jpeg"),
    ]
    inputs = good[:10] + bad + good[10:]
    with server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.0), inputs)
    rejected = {(r.input_rejected.field, r.input_rejected.status_code) for r in out if r.HasField("input_rejected")}
    assert rejected == {
        ("gaze_sample.gaze_angle_x_rad", 3),
        ("gaze_sample.capture_time_s", 3),
        ("gaze_sample.confidence", 3),
        ("utterance.end_s", 3),
        ("utterance.text", 3),
        ("kind", 3),
        ("robot_speech.start_s", 3),
        ("audio_chunk.sample_rate_hz", 3),
        ("video_frame.data", 3),
    }
    assert out[-1].ended.inputs_rejected == len(bad)
    # The bad inputs did not end the session, nor change what the good ones give.
    same(estimates_of(out), offline_estimates(engine, good))


def test_a_second_config_ends_the_session(server: RunningServer) -> None:
    with server.client() as c:
        code, details = status_of(lambda: run_session(c, m.session_config(), [*gaze(3), m.session_config()]))
    assert code == C.FAILED_PRECONDITION and details.startswith("config:")
    assert server.wait_inactive() == 0


def test_duplicate_session_id(server: RunningServer) -> None:
    with server.client() as c:
        stop = threading.Event()
        first = c.session(m.session_config(session_id="dup"), open_stream(gaze(3), stop), send_end=False)
        assert next(first).HasField("started")
        code, details = status_of(lambda: run_session(c, m.session_config(session_id="dup"), []))
        assert code == C.FAILED_PRECONDITION and "already attached" in details
        first.close()
        stop.set()
    assert server.wait_inactive() == 0


def test_cancel_mid_stream_frees_the_session_at_once(server: RunningServer) -> None:
    with server.client() as c:
        stop = threading.Event()
        stream = c.session(m.session_config(), open_stream(gaze(60), stop), send_end=False)
        assert next(stream).HasField("started")
        deadline = time.monotonic() + 5
        while server.active() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.active() == 1
        stream.close()
        assert server.wait_inactive() == 0
        stop.set()
    assert server.server is not None
    assert server.server.metrics.active_sessions._value.get() == 0


def test_score_and_state_errors(server: RunningServer) -> None:
    with server.client() as c:
        code, details = status_of(lambda: c.score_utterance(""))
        assert code == C.INVALID_ARGUMENT and details.startswith("text:")
        code, details = status_of(lambda: c.score_utterance("hi", bundle_name="nope"))
        assert code == C.INVALID_ARGUMENT and details.startswith("bundle_name:")
        code, details = status_of(lambda: c.get_session_state("nobody", "token"))
        assert code == C.INVALID_ARGUMENT and details.startswith("resume_token:")


def test_limits(default_bundle_dir: object) -> None:
    # A message limit of 512 KiB needs smaller live limits, so that any session's snapshot fits in a message.
    with RunningServer(max_sessions=1, idle_timeout_s=0.5, max_message_bytes=512 * 1024,
                       max_queued_input_bytes=512 * 1024, max_pending_gaze_samples=1000,
                       max_pending_utterances=8) as s, s.client() as c:
        stop = threading.Event()
        held = c.session(m.session_config(), open_stream(gaze(3), stop), send_end=False)
        assert next(held).HasField("started")
        code, details = status_of(lambda: run_session(c, m.session_config(), gaze(3)))
        assert code == C.RESOURCE_EXHAUSTED and details.startswith("max_sessions:")
        # The held session sends nothing more: the idle timeout ends it.
        code, details = status_of(lambda: list(held))
        assert code == C.RESOURCE_EXHAUSTED and details.startswith("idle_timeout_s:")
        stop.set()
        assert s.wait_inactive() == 0
        big = m.video_frame(0.0, b"\xff" * (1024 * 1024))
        code, _details = status_of(lambda: run_session(c, m.session_config(), [big]))
        assert code == C.RESOURCE_EXHAUSTED
        assert s.wait_inactive() == 0


def test_a_clock_far_from_the_session_start_needs_start_s(server: RunningServer) -> None:
    far = [m.gaze_sample(5000.0 + i / 30, 0.0, 0.3) for i in range(40)]
    with server.client() as c:
        out = run_session(c, m.session_config(), far)
        rejected = [o.input_rejected for o in out if o.HasField("input_rejected")]
        assert rejected and rejected[0].field == "gaze_sample.capture_time_s" and "start_s" in rejected[0].message
        out = run_session(c, m.session_config(start_s=5000.0), far)
    assert not [o for o in out if o.HasField("input_rejected")]
    assert estimates_of(out) and estimates_of(out)[0].time_s == 5000.0
