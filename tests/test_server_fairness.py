"""One session or client cannot hold the server's threads for the others.

Against a real server on port 0, an attacker floods one class of valid input while a
victim streams gaze in real time with a lateness budget of 0: gaze jumps of 599 s (599
ticks each at the default bundle's 1 Hz), late utterances of 128 tokens (~0.1 s of text
model each), ScoreUtterance from eight threads. The victim's worst wait
(``server_latency_s``: from the input that made an estimate due to its sending) must be a
small part of the attack's own duration; it used to be most of it (the attacker's ops
ran in one engine batch, or its texts were scored on the engine thread). The estimates
of both stay equal to the offline engine's: work split across batches changes when
estimates come, not what they are. How small the wait is, is measured in
``benchmarks/attacks.py``, not here.

The split itself is checked on the engine side too (pure): a session applies at most
``max_ops`` ops and collects at most ``max_ticks`` ticks per batch, and the rest,
collected over later batches, equals the offline path.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import grpc
import pytest
from helpcue.driver import BatchLimits
from helpcue.engine import NeedEngine
from helpcue.inputs import GazeSample
from helpcue.ops import GazeOp, Op, Origin, UtteranceOp
from helpcue.server.config import ServerConfig
from helpcue.server.sessions.batcher import run_batch
from helpcue.server.sessions.session_core import SessionCore
from helpcue_client import Client
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import RunningServer, estimates_of, offline_estimates, run_session, same

C = grpc.StatusCode
LONG_TEXT = " ".join(f"word{i}" for i in range(200))  # truncated to the model's 128 tokens
assert len(LONG_TEXT) <= 2000


def gaze(t_s: float) -> pb.ClientMessage:
    return m.gaze_sample(t_s, 0.02, 0.45 if int(t_s / 2.0) % 2 == 0 else 0.0)


class Victim:
    """A session that streams 30 Hz gaze in real time for ``duration_s`` (budget 0)."""

    def __init__(self, client: Client, duration_s: float) -> None:
        self.client = client
        self.inputs = [gaze(i / 30) for i in range(int(duration_s * 30))]
        self.outputs: list[pb.ServerMessage] = []
        self.started = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _paced(self) -> Iterator[pb.ClientMessage]:
        t0 = time.monotonic()
        for i, msg in enumerate(self.inputs):
            time.sleep(max(0.0, t0 + i / 30 - time.monotonic()))
            yield msg

    def _run(self) -> None:
        try:
            for out in self.client.session(m.session_config(lateness_budget_s=0.0), self._paced()):
                self.started.set()
                self.outputs.append(out)
        except BaseException as exc:  # recorded for the test
            self.error = exc
            self.started.set()

    def join(self) -> list[pb.NeedEstimate]:
        self.thread.join(120)
        assert self.error is None, self.error
        return estimates_of(self.outputs)


def worst_wait_s(estimates: list[pb.NeedEstimate]) -> float:
    return max(e.server_latency_s for e in estimates)


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer(metrics_port=None, warm_up_perception=False) as s:
        yield s


def attack(server: RunningServer, run: Any) -> tuple[float, list[pb.NeedEstimate]]:
    """Run ``run(client)`` while a victim streams; the attack's duration and the victim's estimates."""
    with server.client() as vc, server.client() as ac:
        victim = Victim(vc, duration_s=4.0)
        assert victim.started.wait(10)
        time.sleep(0.5)
        t0 = time.monotonic()
        run(ac)
        took = time.monotonic() - t0
        return took, victim.join()


def test_gaze_jumps_do_not_hold_the_engine(server: RunningServer, engine: NeedEngine) -> None:
    jumps = [gaze(0.0)] + [gaze(599.0 * k) for k in range(1, 101)]  # 59 900 ticks
    outputs: list[pb.ServerMessage] = []

    def run(client: Client) -> None:
        cfg = m.session_config(lateness_budget_s=0.0, estimate_decimation=100, backpressure=True)
        outputs.extend(client.session(cfg, jumps))

    took, victim = attack(server, run)
    assert took > 1.0  # enough engine work to matter
    assert worst_wait_s(victim) < took / 5, (worst_wait_s(victim), took)
    same(victim, offline_estimates(engine, [gaze(i / 30) for i in range(120)]))
    kept = [e for e in offline_estimates(engine, jumps) if round(e.t_s) % 100 == 0]
    same(estimates_of(outputs), kept)


def test_a_backlog_with_no_op_behind_it_is_still_collected(server: RunningServer, engine: NeedEngine) -> None:
    """An utterance ending 599.9 s in, then End: the 600 ticks are more than one batch's
    share, and no later op comes to wake the session. The stream used to stop after the
    first batch's ticks and hang until the client's deadline (found by the raw fuzz)."""
    inputs = [m.utterance(0.0, 599.9, "00000000")]
    out: list[pb.ServerMessage] = []
    with server.client() as c:
        done = threading.Thread(target=lambda: out.extend(run_session(c, m.session_config(lateness_budget_s=0.0),
                                                                      inputs)), daemon=True)
        done.start()
        done.join(20.0)
        assert not done.is_alive(), f"the session stopped after {len(estimates_of(out))} estimates"
    assert out[-1].HasField("ended")
    got = estimates_of(out)
    assert len(got) == 600
    same(got, offline_estimates(engine, inputs))


def test_late_utterances_do_not_hold_the_engine(server: RunningServer, engine: NeedEngine) -> None:
    """Each utterance ends before the last estimate (late), so none counted toward the
    1000 pending ones, and each took ~0.1 s of the engine thread to score."""
    flood = [gaze(i / 10) for i in range(31)] + [m.utterance(0.1, 0.2 + k * 1e-4, LONG_TEXT) for k in range(40)]
    outputs: list[pb.ServerMessage] = []

    def run(client: Client) -> None:
        outputs.extend(client.session(m.session_config(lateness_budget_s=0.0, backpressure=True), flood))

    took, victim = attack(server, run)
    assert took > 1.0
    assert worst_wait_s(victim) < took / 5, (worst_wait_s(victim), took)
    warnings = [o.warning for o in outputs if o.HasField("warning")]
    assert len(warnings) == 40 and {w.kind for w in warnings} == {pb.WARNING_KIND_LATE_UTTERANCE}
    assert outputs[-1].ended.late_utterances == 40


def test_score_utterance_from_eight_threads(server: RunningServer, engine: NeedEngine) -> None:
    codes: list[grpc.StatusCode] = []

    def run(client: Client) -> None:
        def hammer() -> None:
            for _ in range(6):
                try:
                    client.score_utterance(LONG_TEXT)
                    codes.append(C.OK)
                except grpc.RpcError as exc:
                    assert isinstance(exc, grpc.Call)
                    codes.append(exc.code())
                    assert exc.code() == C.RESOURCE_EXHAUSTED and "max_unary_calls_per_client" in (exc.details() or "")
                    time.sleep(0.05)

        threads = [threading.Thread(target=hammer) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)

    took, victim = attack(server, run)
    assert codes.count(C.OK) >= 6 and C.RESOURCE_EXHAUSTED in codes
    assert worst_wait_s(victim) < took / 5, (worst_wait_s(victim), took)


def test_unary_calls_are_bounded_per_client(default_bundle_dir: object) -> None:
    with RunningServer(metrics_port=None, warm_up_perception=False, max_unary_calls=2,
                       max_unary_calls_per_client=1) as s, s.client() as c:
        results: list[Any] = []
        barrier = threading.Barrier(3)

        def one() -> None:
            barrier.wait()
            try:
                results.append(c.score_utterance(LONG_TEXT))
            except grpc.RpcError as exc:
                results.append(exc)

        threads = [threading.Thread(target=one) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        refused = [r for r in results if isinstance(r, grpc.Call)]
        assert len(results) == 3 and 1 <= len(refused) <= 2
        assert all(r.code() == C.RESOURCE_EXHAUSTED for r in refused)
        assert all("max_unary_calls_per_client: already 1" in (r.details() or "") for r in refused)
        assert c.score_utterance("where does this go") > 0  # and the next one is served


def test_an_audio_chunk_longer_than_the_limit_is_rejected(server: RunningServer) -> None:
    chunk = b"\0\0" * 16000 * 11  # 11 s at 16 kHz
    with server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.0),
                          [m.audio_chunk(0.0, chunk), *[gaze(i / 30) for i in range(40)]])
    rejected = [o.input_rejected for o in out if o.HasField("input_rejected")]
    assert len(rejected) == 1 and rejected[0].status_code == 8 and rejected[0].field == "audio_chunk.pcm16"
    assert "at most max_audio_chunk_s=10 s" in rejected[0].message
    assert len(estimates_of(out)) == 2


# ------------------------------------------------------------------ the engine side (pure)
def ops_of(samples: list[GazeSample]) -> list[Op]:
    return [GazeOp(s, "gaze_sample", Origin(0.0, i, "gaze_sample")) for i, s in enumerate(samples)]


def drain(core: SessionCore, ops: list[Op], limits: BatchLimits) -> tuple[list[Any], list[int], list[int]]:
    """Batches until every op is applied and no tick is due: estimates, ops and ticks per batch."""
    estimates: list[Any] = []
    applied, ticks = [], []
    while ops or core.backlogged:
        ((events, done),) = run_batch([(core, ops)], limits)
        ops = ops[done:]
        applied.append(done)
        made = [e.estimate for e in events if hasattr(e, "estimate")]
        ticks.append(len(made))
        estimates.extend(made)
    return estimates, applied, ticks


def test_a_batch_carries_over_what_exceeds_its_limits(engine: NeedEngine) -> None:
    samples = [GazeSample(0.0, 0.0, 0.3), GazeSample(599.0, 0.0, 0.3), GazeSample(1198.0, 0.02, 0.45),
               *[GazeSample(1198.0 + k / 30, 0.0, 0.0) for k in range(1, 60)]]
    core = SessionCore(engine.new_session(), lateness_budget_s=0.0, decimation=1, want_estimates=True,
                       want_transcripts=False, max_input_gap_s=ServerConfig().max_input_gap_s)
    estimates, applied, ticks = drain(core, ops_of(samples), BatchLimits(max_ops=8, max_ticks=100))
    assert max(ticks) == 100 and len(ticks) > 12  # 1199 ticks, never more than 100 at once
    assert max(applied) <= 8 and sum(applied) == len(samples)
    offline = engine.new_session()
    for s in samples:
        offline.push_gaze(s)
    want = offline.advance(samples[-1].t_s)
    assert [e.t_s for e in estimates] == [e.t_s for e in want]
    assert [e.p_need for e in estimates] == [e.p_need for e in want]
    assert [e.gaze_direction for e in estimates] == [e.gaze_direction for e in want]


def test_utterances_scored_before_a_migration_are_scored_again(engine: NeedEngine) -> None:
    """A P(help) given by another version's text model is not trusted as it is."""
    from helpcue.inputs import Utterance

    core = SessionCore(engine.new_session(), lateness_budget_s=0.0, decimation=1, want_estimates=True,
                       want_transcripts=True, max_input_gap_s=ServerConfig().max_input_gap_s)
    other = NeedEngine(engine.ref, engine.text, engine.fusion)  # same models, another engine object
    utt = Utterance(0.1, 0.5, "where does this piece go")
    ((events, _),) = run_batch([(core, [UtteranceOp(utt, "client", 0.123, other, Origin(0.0, 1, "utterance"))])])
    want = float(engine.score_texts([utt.text])[0])
    assert [e.p_help for e in events if hasattr(e, "p_help")] == [want]
