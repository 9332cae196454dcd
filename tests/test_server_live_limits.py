"""Every live queue of a session is bounded in count and in bytes, and within the snapshot
limits, so a session at its live limits can still be snapshotted and resumed.

Against a real server on port 0: 2 M gaze samples 1e-7 s apart (they all fit in the
lateness window, which was the only bound: +1 GB once) are refused at the count limit
with the process's memory growth under a stated bound; a session at every live limit
(pending gaze, pending utterances of the longest text, robot speech) is snapshotted and
resumed. Then the pure parts: the config refuses live limits beyond the snapshot limits,
the snapshot bound holds for the longest rows, the input queue waits on bytes.
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpcue.engine import NeedEngine
from helpcue.errors import ParameterError
from helpcue.inputs import MAX_TEXT_CHARS, GazeSample, RobotSpeech, Utterance
from helpcue.server.config import ServerConfig
from helpcue.server.sessions.queues import InputQueue, Item
from helpcue.session import MAX_PENDING_UTTERANCES, MAX_ROBOT_SPEECH, MAX_SNAPSHOT_PENDING_GAZE
from helpcue.snapshots import SnapshotKeys, unseal
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import RunningServer, estimates_of

#: Growth of the test process's peak resident memory allowed while 2.2 M samples are refused
#: (the engine holds at most max_pending_gaze_samples = 10 000 of them, ~2 MB; the rest is
#: the client's messages, the queue, a message in flight and the allocator's slack).
DENSE_RSS_BOUND_MB = 100
KEY_HEX = "5a" * 32


def _status_kb(name: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(name + ":"):
            return int(line.split()[1])
    raise AssertionError(name)


def rejected(out: list[pb.ServerMessage]) -> list[pb.InputRejected]:
    return [o.input_rejected for o in out if o.HasField("input_rejected")]


def _dense(first: int, n: int) -> pb.ClientMessage:
    """A gaze_samples message of ``n`` samples 1e-7 s apart, from sample number ``first`` on."""
    msg = pb.ClientMessage()
    add = msg.gaze_samples.samples.add
    for i in range(first, first + n):
        add(capture_time_s=1e-7 * i, gaze_angle_x_rad=0.01, gaze_angle_y_rad=0.3)
    return msg


@pytest.mark.slow
def test_two_million_dense_gaze_samples_are_refused_at_the_count_limit(default_bundle_dir: object) -> None:
    """The attack of issue 25: 2 M samples 1e-7 s apart in 20 messages of 100 000 (they all
    fit in the lateness window, so nothing bounded them: +1 GB). Each message is refused
    whole, in-band, naming max_gaze_samples_per_message, before any op is made of it. Then
    200 000 more in messages of 1000: the engine takes 10 000 (max_pending_gaze_samples) and
    each later message is refused once, naming that limit. Peak memory grows by less than
    DENSE_RSS_BOUND_MB and the session ends normally."""
    big, per_message, messages = 100_000, 1000, 200
    def inputs() -> Iterator[pb.ClientMessage]:
        for k in range(20):
            yield _dense(1 + k * big, big)
        for k in range(messages):
            yield _dense(1 + 20 * big + k * per_message, per_message)
        yield m.end()

    with (RunningServer(metrics_port=None, warm_up_perception=False, max_consecutive_rejections=0) as server,
          server.client() as c):
        out = list(c.session(m.session_config(lateness_budget_s=0.5), iter([m.gaze_sample(0.0, 0.0, 0.3)])))
        assert out[-1].HasField("ended")
        Path("/proc/self/clear_refs").write_text("5")  # peak RSS := RSS now
        before = _status_kb("VmHWM")
        out = list(c.session(m.session_config(lateness_budget_s=0.5), inputs(), send_end=False))
        peak = _status_kb("VmHWM")
    got = rejected(out)
    whole = [r for r in got if r.field == "gaze_samples.samples"]
    assert [r.message_index for r in whole] == list(range(1, 21))
    assert {r.status_code for r in whole} == {8}
    assert whole[0].message.startswith(f"max_gaze_samples_per_message: {big} samples in one message, at most 1000")
    counted = [r for r in got if r.field != "gaze_samples.samples"]
    limit = ServerConfig().max_pending_gaze_samples
    taken = limit // per_message  # messages the engine took whole
    assert [r.message_index for r in counted] == list(range(21 + taken, 21 + messages))
    assert {(r.status_code, r.input_kind) for r in counted} == {(8, "gaze_samples")}
    assert counted[0].field == "gaze_samples.samples[0].capture_time_s"
    assert counted[0].message.startswith(f"max_pending_gaze_samples: already {limit} gaze samples wait")
    assert out[-1].HasField("ended") and out[-1].ended.inputs_rejected == len(got)
    assert [e.time_s for e in estimates_of(out)] == [0.0]
    grown_mb = (peak - before) / 1024
    assert grown_mb < DENSE_RSS_BOUND_MB, f"peak RSS grew by {grown_mb:.0f} MB"


@pytest.fixture
def keyed_server(default_bundle_dir: object, tmp_path: Path) -> Iterator[tuple[RunningServer, SnapshotKeys]]:
    path = tmp_path / "keys"
    path.write_text(f"k {KEY_HEX}\n")
    path.chmod(0o600)
    with RunningServer(metrics_port=None, warm_up_perception=False, snapshot_keys_file=path) as s:
        yield s, SnapshotKeys.from_file(path)


def test_a_session_at_every_live_limit_is_snapshotted_and_resumed(
        keyed_server: tuple[RunningServer, SnapshotKeys]) -> None:
    """A session holding max_pending_gaze_samples gaze samples, max_pending_utterances
    utterances of 2000 characters outside the BMP (12 bytes each in JSON) and the 1000
    robot-speech intervals the engine keeps: one more sample and one more utterance are
    refused in-band naming their limits; its snapshot fits in a message (it once broke
    GetSessionState) and resumes, and the session ends with its estimates."""
    server, keys = keyed_server
    cfg = server.config
    n_gaze, n_utt = cfg.max_pending_gaze_samples, cfg.max_pending_utterances
    gaze = [m.gaze_sample(0.0004 * (i + 1), 0.01, 0.3) for i in range(n_gaze)]
    inputs = [m.gaze_samples(gaze[k:k + 1000]) for k in range(0, n_gaze, 1000)]
    inputs += [m.robot_speech(0.001 * k, 0.001 * k + 0.0005) for k in range(MAX_ROBOT_SPEECH)]
    inputs += [m.utterance(4.5 + 0.001 * k, 4.6 + 0.001 * k, "\U0001f600" * MAX_TEXT_CHARS) for k in range(n_utt)]
    over = [m.gaze_sample(4.0005, 0.01, 0.3), m.utterance(4.9, 5.0, "one more")]
    hold = threading.Event()

    def held_open() -> Iterator[pb.ClientMessage]:  # a stream that ends without End counts as End
        yield from [*inputs, *over]
        hold.wait(60)

    with server.client() as c:
        stream = c.session(m.session_config(session_id="full", lateness_budget_s=10.0, outputs=["estimate"]),
                           held_open(), send_end=False)
        started = next(stream).started
        assert (started.max_pending_gaze_samples, started.max_pending_utterances) == (n_gaze, n_utt)
        refused = [next(stream).input_rejected for _ in range(2)]
        assert [(r.field, r.status_code) for r in refused] == [("gaze_sample.capture_time_s", 8),
                                                               ("utterance.end_s", 8)]
        assert refused[0].message.startswith(f"max_pending_gaze_samples: already {n_gaze} gaze samples wait")
        assert refused[1].message.startswith(f"max_pending_utterances: already {n_utt} utterances")
        state = c.get_session_state("full", started.resume_token)
        stream.close()
        hold.set()
    sealed = bytes(state.snapshot)
    assert len(sealed) <= cfg.snapshot_room_bytes
    payload = json.loads(unseal(sealed, keys)[1])
    assert (len(payload["pending"]), len(payload["lang"]), len(payload["robot"])) == (n_gaze, n_utt,
                                                                                     MAX_ROBOT_SPEECH)
    assert server.wait_inactive() == 0
    with server.client() as c:
        out = list(c.session(m.session_config(resume_snapshot=sealed, lateness_budget_s=10.0,
                                              outputs=["estimate"]), iter([m.end()])))
    assert out[0].started.resumed and out[0].started.session_id == "full"
    assert out[-1].HasField("ended")
    assert [e.time_s for e in estimates_of(out)] == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_the_config_keeps_the_live_limits_within_the_snapshot_limits() -> None:
    cfg = ServerConfig()
    assert cfg.snapshot_bound_bytes <= cfg.snapshot_room_bytes
    assert cfg.max_pending_gaze_samples <= MAX_SNAPSHOT_PENDING_GAZE
    assert cfg.max_pending_utterances <= MAX_PENDING_UTTERANCES
    for kw, field in [({"max_pending_gaze_samples": MAX_SNAPSHOT_PENDING_GAZE + 1}, "max_pending_gaze_samples"),
                      ({"max_pending_utterances": MAX_PENDING_UTTERANCES + 1}, "max_pending_utterances"),
                      ({"max_message_bytes": 1024 * 1024}, "max_pending_gaze_samples"),
                      ({"max_queued_input_bytes": 1024}, "max_queued_input_bytes")]:
        with pytest.raises(ParameterError) as info:
            ServerConfig(**kw)  # type: ignore[arg-type]
        assert info.value.field == field, kw
    with pytest.raises(ParameterError, match=r"may have a snapshot of \d+ bytes, but one must fit in"):
        ServerConfig(max_message_bytes=1024 * 1024)
    small = ServerConfig(max_message_bytes=1024 * 1024, max_queued_input_bytes=1024 * 1024,
                         max_pending_gaze_samples=2000, max_pending_utterances=16)
    assert small.snapshot_bound_bytes <= small.snapshot_room_bytes


def test_the_snapshot_bound_holds_for_the_longest_rows(engine: NeedEngine) -> None:
    """A session filled to the default live limits with values whose JSON is as long as
    it gets (numbers of 22-23 characters, texts of characters outside the BMP) has a
    snapshot within ServerConfig.snapshot_bound_bytes (the sizes the config reasons with)."""
    cfg = ServerConfig()
    s = engine.new_session()
    for k in range(MAX_ROBOT_SPEECH):
        s.push_robot_speech(RobotSpeech(1.2345678901234567e-05 * (k + 1), 1.2345678901234567e-05 * (k + 1.5)))
    for i in range(cfg.max_pending_gaze_samples):
        s.push_gaze(GazeSample(1.0000000000000001e-05 * (i + 1.123456789), -1.2345678901234567e-05,
                               -3.2345678901234567e-05, confidence=1.2345678901234567e-05))
    s.push_utterances([Utterance(0.5 + k * 1.2345678901234567e-05, 0.6 + k * 1.2345678901234567e-05,
                                 "\U0001f600" * MAX_TEXT_CHARS) for k in range(cfg.max_pending_utterances)])
    assert s.state.pending_gaze_samples == cfg.max_pending_gaze_samples
    assert s.state.pending_utterances == cfg.max_pending_utterances
    assert len(s.snapshot()) <= cfg.snapshot_bound_bytes


def test_the_input_queue_counts_samples_and_bytes() -> None:
    """A queue of 512 inputs and 1 MiB takes one message of any size when empty; beyond
    that an item waits while the samples or the bytes would pass the limits."""

    async def run() -> list[str]:
        q = InputQueue(lossless=True, max_items=512, max_frames=2, max_audio_s=10.0, max_bytes=1024 * 1024)
        log: list[str] = []
        await q.put(Item("gaze_samples", (), 0.0, 1, weight=1000, size_bytes=30_000))  # alone: fits
        waiting = asyncio.ensure_future(q.put(Item("gaze", None, 0.0, 2, size_bytes=72)))
        await asyncio.sleep(0.01)
        log.append(f"second waits: {not waiting.done()}")
        await q.get()
        await waiting
        await q.put(Item("utterance", None, 0.0, 3, size_bytes=1024 * 1024 - 72))
        big = asyncio.ensure_future(q.put(Item("utterance", None, 0.0, 4, size_bytes=1)))
        await asyncio.sleep(0.01)
        log.append(f"bytes full: {not big.done()} ({q.inputs_queued} inputs, {q.bytes_queued} bytes)")
        await q.get()
        await big
        log.append(f"then: {q.inputs_queued} inputs, {q.bytes_queued} bytes")
        return log

    assert asyncio.run(run()) == ["second waits: True", "bytes full: True (2 inputs, 1048576 bytes)",
                                  "then: 2 inputs, 1048505 bytes"]
