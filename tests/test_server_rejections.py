"""A session whose inputs are all rejected in-band ends: after ``max_consecutive_rejections``
(default 100) input messages in a row are rejected, the call ends with the last
rejection's status (INVALID_ARGUMENT for bad input) and details naming its field; one
accepted message breaks the run, and 0 turns the rule off."""

from __future__ import annotations

import math
from collections.abc import Iterator

import grpc
import pytest
from helpcue.server.config import ServerConfig
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from models_testing import BUNDLE, repository_config, small_repository
from server_testing import RunningServer

LIMIT = ServerConfig().max_consecutive_rejections


@pytest.fixture(scope="module")
def server() -> Iterator[RunningServer]:
    with RunningServer(repository_config(small_repository())) as srv:
        yield srv


def outcome(srv: RunningServer, inputs: list[pb.ClientMessage]) -> tuple[list[pb.ServerMessage], grpc.Call | None]:
    """The messages a session got, and the call's error (None: it ended OK)."""
    out: list[pb.ServerMessage] = []
    with srv.client() as client:
        try:
            for msg in client.session(m.session_config(bundle_name=BUNDLE, lateness_budget_s=0.0,
                                                       backpressure=True), inputs):
                out.append(msg)
        except grpc.RpcError as exc:
            assert isinstance(exc, grpc.Call)
            return out, exc
    return out, None


def rejected(out: list[pb.ServerMessage]) -> list[pb.InputRejected]:
    return [o.input_rejected for o in out if o.HasField("input_rejected")]


def test_bad_input_all_the_way_ends_with_invalid_argument(server: RunningServer) -> None:
    assert LIMIT == 100
    bad = [m.gaze_sample(i / 30, math.nan, 0.0) for i in range(3 * LIMIT)]
    out, error = outcome(server, bad)
    assert error is not None and error.code() == grpc.StatusCode.INVALID_ARGUMENT
    details = error.details() or ""
    assert details.startswith(f"gaze_sample.gaze_angle_x_rad: {LIMIT} input messages in a row were rejected "
                              f"(max_consecutive_rejections), the last (message {LIMIT}, gaze_sample) with: "), details
    assert details.endswith("; the session ends")
    assert len(rejected(out)) == LIMIT and not any(o.HasField("ended") for o in out)
    assert server.wait_inactive() == 0


def test_inputs_the_engine_refuses_count_too(server: RunningServer) -> None:
    """Gaze that goes back in time is refused by the engine, not by the message checks."""
    inputs = [m.gaze_sample(5.0, 0.0, 0.0)] + [m.gaze_sample(1.0, 0.0, 0.0) for _ in range(2 * LIMIT)]
    out, error = outcome(server, inputs)
    assert error is not None and error.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "gaze_sample.capture_time_s" in (error.details() or "")
    assert len(rejected(out)) == LIMIT and rejected(out)[-1].message_index == LIMIT + 1


def test_one_accepted_message_breaks_the_run(server: RunningServer) -> None:
    inputs = []
    for k in range(3 * LIMIT):
        t = k / 30
        inputs.append(m.gaze_sample(t, 0.0, 0.0) if k % (LIMIT - 1) == 0 else m.gaze_sample(t, 0.0, 9.0))
    out, error = outcome(server, inputs)
    assert error is None, error
    assert len(rejected(out)) > 2 * LIMIT and out[-1].HasField("ended")
    assert out[-1].ended.inputs_rejected == len(rejected(out))


def test_zero_turns_the_rule_off() -> None:
    config = ServerConfig(port=0, metrics_port=None, models_dir=small_repository(), bundles=(f"{BUNDLE}:1",),
                          warm_up_perception=False, max_consecutive_rejections=0)
    with RunningServer(config) as srv:
        out, error = outcome(srv, [m.gaze_sample(i / 30, math.nan, 0.0) for i in range(2 * LIMIT)])
    assert error is None and len(rejected(out)) == 2 * LIMIT and out[-1].HasField("ended")
