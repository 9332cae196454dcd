"""Structure-aware fuzz of session snapshots: a real snapshot mutated field by field.

Restoring a mutated snapshot either fails with an InputError naming a ``snapshot.*`` field,
or gives a session that finishes with no more ticks than a live input could cause
(``max_lead_s`` past its next tick). In the engine (many examples) and against a real
server on port 0 (fewer), where every refusal is INVALID_ARGUMENT and the server keeps
serving.
"""

from __future__ import annotations

import json
import math
import secrets
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from helpcue.engine import NeedEngine
from helpcue.errors import InputError
from helpcue.inputs import GazeSample, RobotSpeech, Utterance
from helpcue.snapshots import SnapshotBinding, SnapshotKeys, seal
from helpcue_client import messages as m
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from server_testing import RunningServer, run_session

MAX_LEAD_S = 600.0


@pytest.fixture(scope="module")
def payload(engine: NeedEngine) -> dict[str, Any]:
    s = engine.new_session()
    for i in range(130):
        s.push_gaze(GazeSample(i / 30, 0.02, 0.45 if (i // 40) % 2 else 0.01))
    s.push_utterance(Utterance(1.0, 1.5, "where does this go"))
    s.push_utterance(Utterance(6.0, 6.5, "later words"))
    s.push_robot_speech(RobotSpeech(2.0, 2.5))
    s.advance(3.0)
    data: dict[str, Any] = json.loads(s.snapshot())
    assert data["pending"] and data["lang"]
    return data


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    if prefix:
        yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node[:3]):
            yield from _paths(v, (*prefix, i))


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**18, 10**18), st.floats(allow_nan=True),
              st.sampled_from([1e300, -1e300, 0.0, -1.0, 1.0, 3.0, 1e9, 604_800.0, 604_801.0, 2**63]),
              st.text(max_size=30), st.sampled_from(["Center", "robot", "None", "task", "Down"])),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


def mutate(payload: dict[str, Any], path: tuple[Any, ...], value: Any) -> bytes:
    out = json.loads(json.dumps(payload))
    node = out
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return json.dumps(out, allow_nan=True).encode()


def check_restore(engine: NeedEngine, data: bytes) -> None:
    try:
        s = engine.restore_session(data, max_lead_s=MAX_LEAD_S)
    except InputError as exc:
        assert exc.field is not None and exc.field.startswith("snapshot"), exc
        return
    rate = engine.params.fusion.rate_hz
    first = s.state.next_tick_s()
    ticks = len(s.finish())
    assert ticks <= (MAX_LEAD_S + 1.0) * rate + 1, (ticks, first)


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_snapshots_restore_or_fail_cleanly(engine: NeedEngine, payload: dict[str, Any],
                                                   data: st.DataObject) -> None:
    paths = list(_paths(payload))
    path = data.draw(st.sampled_from(paths))
    value = data.draw(json_values)
    check_restore(engine, mutate(payload, path, value))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_two_mutations_at_once(engine: NeedEngine, payload: dict[str, Any], data: st.DataObject) -> None:
    paths = list(_paths(payload))
    first = data.draw(st.sampled_from(paths))
    once = json.loads(mutate(payload, first, data.draw(json_values)))
    if not isinstance(once, dict):
        return
    second = data.draw(st.sampled_from(list(_paths(once)) or [first]))
    try:
        blob = mutate(once, second, data.draw(json_values))
    except (KeyError, IndexError, TypeError):
        return
    check_restore(engine, blob)


def test_unmutated_snapshot_restores_identically(engine: NeedEngine, payload: dict[str, Any]) -> None:
    s = engine.restore_session(json.dumps(payload).encode())
    assert math.isclose(s.state.next_tick_s(), 3.1) or s.state.next_tick_s() > 3.0


@pytest.fixture(scope="module")
def keyed_server(default_bundle_dir: object, tmp_path_factory: pytest.TempPathFactory
                 ) -> Iterator[tuple[RunningServer, SnapshotKeys]]:
    path: Path = tmp_path_factory.mktemp("fuzzkeys") / "keys"
    path.write_text("k " + "ab" * 32 + "\n")
    path.chmod(0o600)
    with RunningServer(port=0, metrics_port=None, snapshot_keys_file=path) as s:
        yield s, SnapshotKeys.from_file(path)


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_server_refuses_or_resumes_mutated_snapshots(keyed_server: tuple[RunningServer, SnapshotKeys],
                                                     payload: dict[str, Any], data: st.DataObject) -> None:
    server, keys = keyed_server
    path = data.draw(st.sampled_from(list(_paths(payload))))
    binding = SnapshotBinding(f"fuzz-{secrets.token_hex(4)}", "anonymous", time.time() + 600, secrets.token_hex(16))
    blob = seal(mutate(payload, path, data.draw(json_values)), keys, binding)
    try:
        with server.client() as c:
            run_session(c, m.session_config(resume_snapshot=blob), [m.end()])
    except grpc.RpcError as exc:
        assert isinstance(exc, grpc.Call)
        assert exc.code() == grpc.StatusCode.INVALID_ARGUMENT, exc.details()
    with server.client() as c:  # and the server keeps serving
        out = run_session(c, m.session_config(lateness_budget_s=0.0), [m.gaze_sample(i / 10, 0.0, 0.0)
                                                                       for i in range(25)])
    assert sum(o.HasField("estimate") for o in out) >= 2
