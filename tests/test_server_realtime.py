"""The originating-time rule: the same inputs sent in real time or as fast as possible give
the same estimates, within the lateness budget."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
from helpcue.engine import NeedEngine
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import RunningServer, estimates_of, offline_estimates, run_session, same

ASR_DELAY_S = 0.3  # the robot's recogniser reports an utterance this long after it ended


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def recording() -> list[tuple[float, pb.ClientMessage]]:
    """(send time, message): 4.5 s of gaze at 30 Hz; utterances sent ASR_DELAY_S after they end."""
    out = [(i / 30, m.gaze_sample(i / 30, 0.01, 0.42 if (i // 45) % 2 == 0 else 0.02)) for i in range(136)]
    for start, end, text in ((0.6, 1.9, "where does the red one go"), (2.4, 3.1, "I don't know")):
        out.append((end + ASR_DELAY_S, m.utterance(start, end, text)))
    return sorted(out, key=lambda x: x[0])


def in_real_time(items: list[tuple[float, pb.ClientMessage]]) -> Iterator[pb.ClientMessage]:
    t0 = time.monotonic()
    for t, msg in items:
        wait = t0 + t - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        yield msg


def by_originating_time(items: list[tuple[float, pb.ClientMessage]]) -> list[pb.ClientMessage]:
    return sorted((msg for _t, msg in items), key=lambda x: m.input_time(x) or 0.0)


def test_real_time_equals_as_fast_as_possible(server: RunningServer, engine: NeedEngine) -> None:
    items = recording()
    with server.client() as c:
        fast = run_session(c, m.session_config(lateness_budget_s=0.5, backpressure=True), by_originating_time(items))
        live = run_session(c, m.session_config(lateness_budget_s=0.5), in_real_time(items))
    assert not [o for o in live if o.HasField("warning")]
    same(estimates_of(live), offline_estimates(engine, by_originating_time(items)))
    assert len(estimates_of(fast)) >= 4
    for a, b in zip(estimates_of(live), estimates_of(fast), strict=True):
        a.server_latency_s = b.server_latency_s = 0.0
        assert a == b


def test_without_a_budget_a_delayed_utterance_is_late(server: RunningServer) -> None:
    items = recording()
    with server.client() as c:
        live = run_session(c, m.session_config(lateness_budget_s=0.0), in_real_time(items))
    warnings = [o.warning for o in live if o.HasField("warning")]
    assert warnings and warnings[0].kind == pb.WARNING_KIND_LATE_UTTERANCE
    assert warnings[0].time_s == pytest.approx(1.9)
