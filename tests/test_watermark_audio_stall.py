"""Audio that stops does not stop the estimates: the watermark waits for audio only while it
is live (at most ``audio_stall_s`` behind the gaze), on a real server with the real speech
recogniser, and the rule gives the same estimates sent in real time or as fast as possible."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from helpcue.engine import NeedEngine
from helpcue.scoring import parse_input, score_input
from helpcue.watermark import audio_stalled, watermark_s
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.sources import merge, wav_audio
from server_testing import DATA, RunningServer, estimates_of, status_of

WAV = DATA / "speech" / "arctic_a0024.wav"  # 16 kHz speech, about 4 s
GAZE_S = 10.0
AUDIO_S = 3.0
BUDGET_S = 0.5


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def inputs() -> list[pb.ClientMessage]:
    """10 s of 30 Hz gaze and the first 3 s of a speech recording, merged by time."""
    gaze = [m.gaze_sample(i / 30, 0.01, 0.42 if (i // 45) % 2 == 0 else 0.02) for i in range(int(GAZE_S * 30))]
    audio = [a for a in wav_audio(WAV, chunk_s=0.1) if a.audio_chunk.capture_time_s < AUDIO_S - 1e-9]
    return list(merge(gaze, audio))


def config(*, backpressure: bool = True, **kw: float) -> pb.ClientMessage:
    msg = m.session_config(lateness_budget_s=BUDGET_S, backpressure=backpressure)
    for k, v in kw.items():
        setattr(msg.config, k, v)
    return msg


def run(server: RunningServer, msgs: list[pb.ClientMessage], cfg: pb.ClientMessage, *, paced: bool,
        wait_for_s: float, timeout_s: float = 30.0) -> tuple[list[pb.ServerMessage], bool]:
    """Send ``msgs`` (in real time when ``paced``), then wait until an estimate at or past
    ``wait_for_s`` has arrived (at most ``timeout_s``) before sending End. Returns the outputs and
    whether that estimate came before End."""
    seen = threading.Event()
    came_before_end: list[bool] = []

    def send() -> Iterator[pb.ClientMessage]:
        t0 = time.monotonic()
        for msg in msgs:
            if paced:
                wait = t0 + (m.input_time(msg) or 0.0) - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            yield msg
        came_before_end.append(seen.wait(timeout_s))
        yield m.end()

    out = []
    with server.client() as c:
        for o in c.session(cfg, send()):
            out.append(o)
            if o.HasField("estimate") and o.estimate.time_s >= wait_for_s - 1e-9:
                seen.set()
    return out, came_before_end[0]


def warnings_of(out: list[pb.ServerMessage], kind: int) -> list[pb.Warning]:
    return [o.warning for o in out if o.HasField("warning") and o.warning.kind == kind]


def test_the_rule() -> None:
    w = watermark_s
    assert w(None, None, lateness_budget_s=0.5, audio_stall_s=2.0) is None
    assert w(None, 3.0, lateness_budget_s=0.5, audio_stall_s=2.0) == 2.5
    assert w(10.0, None, lateness_budget_s=0.5, audio_stall_s=2.0) == 9.5
    assert w(4.0, 3.0, lateness_budget_s=0.5, audio_stall_s=2.0) == 2.5  # live audio holds it back
    assert w(5.0, 3.0, lateness_budget_s=0.5, audio_stall_s=2.0) == 2.5  # exactly audio_stall_s behind: live
    assert w(5.5, 3.0, lateness_budget_s=0.5, audio_stall_s=2.0) == 5.0  # stalled: the gaze alone
    assert w(5.5, 3.0, lateness_budget_s=0.5, audio_stall_s=0.0) == 5.0  # 0: never wait
    assert w(5.5, 3.0, lateness_budget_s=0.5, audio_stall_s=float("inf")) == 2.5  # wait for ever
    assert not audio_stalled(5.5, None, 2.0) and audio_stalled(5.5, 3.0, 2.0)


def test_estimates_for_the_whole_gaze_span_arrive_before_end(server: RunningServer) -> None:
    last_tick = 9.0  # 10 s of gaze (last sample 9.967 s) minus the 0.5 s budget
    out, before_end = run(server, inputs(), config(), paced=False, wait_for_s=last_tick)
    assert out[0].started.audio_stall_s == 2.0  # the documented default
    assert before_end, "estimates stopped at the end of the audio until End"
    assert [e.time_s for e in estimates_of(out)] == [float(t) for t in range(int(GAZE_S))]
    stalls = warnings_of(out, pb.WARNING_KIND_AUDIO_STALLED)
    assert len(stalls) == 1 and stalls[0].count == 1
    assert stalls[0].time_s == pytest.approx(AUDIO_S, abs=0.01)  # the newest audio time
    assert [o for o in out if o.HasField("transcript")], "the recogniser still heard the speech"
    assert out[-1].HasField("ended")


@pytest.mark.slow
def test_real_time_equals_as_fast_as_possible(server: RunningServer) -> None:
    msgs = inputs()
    fast, fast_before_end = run(server, msgs, config(), paced=False, wait_for_s=9.0)
    live, live_before_end = run(server, msgs, config(backpressure=False), paced=True, wait_for_s=9.0)
    assert fast_before_end and live_before_end
    a, b = estimates_of(fast), estimates_of(live)
    assert len(a) == int(GAZE_S)
    for x, y in zip(a, b, strict=True):
        x.server_latency_s = y.server_latency_s = 0.0
        assert x == y
    for kind in (pb.WARNING_KIND_AUDIO_STALLED, pb.WARNING_KIND_LATE_UTTERANCE):
        assert [(w.time_s, w.count) for w in warnings_of(fast, kind)] == [
            (w.time_s, w.count) for w in warnings_of(live, kind)]
    texts = [(o.transcript.end_s, o.transcript.text) for o in fast if o.HasField("transcript")]
    assert texts == [(o.transcript.end_s, o.transcript.text) for o in live if o.HasField("transcript")]


def test_a_long_stall_setting_waits_for_the_audio(server: RunningServer) -> None:
    """With audio_stall_s beyond the gaze span the old rule holds: ticks past the audio
    wait for End, and no stall is reported."""
    # Tick 3 can only come from End here, so waiting longer could not change the outcome.
    out, before_end = run(server, inputs(), config(audio_stall_s=60.0), paced=False, wait_for_s=AUDIO_S,
                          timeout_s=3.0)
    assert not before_end
    assert not warnings_of(out, pb.WARNING_KIND_AUDIO_STALLED)
    assert [e.time_s for e in estimates_of(out)] == [float(t) for t in range(int(GAZE_S))]  # End emits the rest


@pytest.mark.parametrize("value", [-1.0, 61.0, float("nan")])
def test_a_bad_audio_stall_s_is_refused(server: RunningServer, value: float) -> None:
    with server.client() as c:
        code, details = status_of(lambda: list(c.session(config(audio_stall_s=value), iter([m.end()]))))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and details.startswith("config.audio_stall_s:")


def test_the_batch_scorer_replays_a_stalled_session_identically(engine: NeedEngine, tmp_path: Path) -> None:
    """The scorer's driver applies the same rule: a live session whose audio stops, recorded
    by the server, replays to the same estimates (the stall included)."""
    with RunningServer(record_dir=tmp_path) as s:
        cfg = config()
        cfg.config.session_id = "stall-rec"
        cfg.config.record = True
        out, _ = run(s, inputs(), cfg, paced=False, wait_for_s=GAZE_S - 2.0)
    assert warnings_of(out, pb.WARNING_KIND_AUDIO_STALLED)
    online = estimates_of(out)
    assert online[-1].time_s >= GAZE_S - 1.0
    (path,) = tmp_path.glob("stall-rec*.mcap")
    result = score_input(parse_input(str(path)), engine)
    assert result.replay is not None and result.replay["identical"], result.replay
    assert [e.t_s for e in result.estimates] == [e.time_s for e in online]
