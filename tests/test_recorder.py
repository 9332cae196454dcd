"""MCAP session recordings: written around a live session, read by the standard MCAP
reader, replayed by ``helpcue score`` to the very estimates the server sent."""

from __future__ import annotations

import asyncio
import math
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpcue.cli import main
from helpcue.engine import NeedEngine
from helpcue.openface import read_openface_csv
from helpcue.proto import helpcue_pb2 as pb
from helpcue.recordings.mcap import SessionRecorder, read_session_recording, topic_for
from helpcue.scoring import parse_input, score_input
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as cpb
from helpcue_client.sources import merge
from server_testing import OPENFACE_V1, RunningServer, estimates_of, run_session, same


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def gaze_inputs() -> list[cpb.ClientMessage]:
    """The real OpenFace clip stretched to 12 s (its 0.1 s would give one estimate)."""
    out = []
    for i, g in enumerate(read_openface_csv(OPENFACE_V1)):
        out.append(m.gaze_sample(i * 0.12, g.gaze_angle_x, g.gaze_angle_y, pose_rx_rad=g.pose_rx,
                                 pose_ry_rad=g.pose_ry, pose_rz_rad=g.pose_rz, confidence=g.confidence,
                                 success=g.face))
    return out


def recorded_session(server: RunningServer, folder: Path, config: cpb.ClientMessage,
                     inputs: list[cpb.ClientMessage], chunk_size_bytes: int = 256 * 1024,
                     ) -> tuple[Path, list[cpb.ServerMessage]]:
    """Run a live session and record it the way the servicer is to: the config, every
    input in arrival order, every output."""
    with server.client() as c:
        out = run_session(c, config, inputs)
    cfg = pb.SessionConfig.FromString(config.config.SerializeToString())
    rec = SessionRecorder(folder, out[0].started.session_id, cfg, chunk_size_bytes=chunk_size_bytes)
    for msg in [*inputs, m.end()]:
        kind = msg.WhichOneof("kind")
        rec.input(kind, getattr(pb.ClientMessage.FromString(msg.SerializeToString()), kind))
    for o in out:
        rec.output(pb.ServerMessage.FromString(o.SerializeToString()))
    rec.close()
    return rec.path, out


def test_replay_reproduces_the_recorded_estimates(server: RunningServer, engine: NeedEngine, tmp_path: Path) -> None:
    inputs = list(merge(gaze := gaze_inputs(), [m.utterance(2.0, 3.1, "where does this piece go"),
                                                       m.utterance(7.5, 8.0, "got it")],
                        [m.robot_speech(4.0, 5.5)]))
    assert len(inputs) == len(gaze) + 3
    path, out = recorded_session(server, tmp_path, m.session_config(session_id="rec-1", start_s=0.0), inputs)
    assert path == tmp_path / "rec-1.mcap"
    result = score_input(parse_input(str(path)), engine)
    online = estimates_of(out)
    assert len(online) >= 10
    same(online, result.estimates)
    assert result.replay is not None and result.replay["identical"] and result.replay["matched"] == len(online)
    assert [u.source for u in result.utterances] == ["client", "client"]
    assert result.replay["machine"]["same_kernels"] is True
    assert not any("another machine" in w for w in result.warnings)


def _with_metadata(src: Path, dst: Path, name: str, changes: dict[str, str]) -> None:
    """A copy of an MCAP file with the metadata record ``name`` changed."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as f_in, dst.open("wb") as f_out:
        reader = make_reader(f_in)
        writer = Writer(f_out)
        writer.start(profile="", library="test")
        for m_ in reader.iter_metadata():
            writer.add_metadata(m_.name, {**m_.metadata, **changes} if m_.name == name else dict(m_.metadata))
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas.get(channel.schema_id, 0), channel.metadata)
            writer.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        writer.finish()  # type: ignore[no-untyped-call]  # mcap 1.6 leaves Writer.finish unannotated


def test_replay_on_another_machine_says_so(server: RunningServer, engine: NeedEngine, tmp_path: Path) -> None:
    """A recording made on a CPU with other kernels (AVX-512 here) replays with a warning, and
    the check in summary.json names both machines."""
    import json

    path, _out = recorded_session(server, tmp_path, m.session_config(session_id="far", start_s=0.0), gaze_inputs())
    other = {"cpu_model": "Some Xeon", "machine": "x86_64", "isa": ["avx", "avx2", "avx512f", "fma"],
             "cpu_count": 64, "libraries": {"onnxruntime": "1.0"}}
    moved = tmp_path / "moved.mcap"
    _with_metadata(path, moved, "helpcue", {"machine": json.dumps(other)})
    result = score_input(parse_input(str(moved)), engine)
    assert result.replay is not None and result.replay["identical"]  # same kernels here, in fact
    assert result.replay["machine"]["same_kernels"] is False
    assert result.replay["machine"]["recorded"]["cpu_model"] == "Some Xeon"
    assert any("recorded on another machine (Some Xeon; avx avx2 avx512f fma; onnxruntime 1.0)" in w
               and "may differ in the last bits" in w for w in result.warnings)


def test_replay_keeps_arrival_order_for_late_utterances(server: RunningServer, engine: NeedEngine,
                                                        tmp_path: Path) -> None:
    """Sent after all the gaze, the utterance is late live; the replay follows the arrival order."""
    inputs = [*gaze_inputs(), m.utterance(2.0, 3.1, "can you help me with this")]
    path, out = recorded_session(server, tmp_path, m.session_config(session_id="late"), inputs)
    assert any(o.HasField("warning") and o.warning.kind == cpb.WARNING_KIND_LATE_UTTERANCE for o in out)
    result = score_input(parse_input(str(path)), engine)
    same(estimates_of(out), result.estimates)
    assert result.counts["late_utterances"] == 1 and result.replay is not None and result.replay["identical"]


def test_batched_gaze_messages_replay_like_single_ones(server: RunningServer, engine: NeedEngine,
                                                       tmp_path: Path) -> None:
    single = gaze_inputs()
    batched = [cpb.ClientMessage(gaze_samples=cpb.GazeSamples(samples=[g.gaze_sample for g in single[i:i + 3]]))
               for i in range(0, len(single), 3)]
    path, out = recorded_session(server, tmp_path, m.session_config(session_id="batched"), batched)
    result = score_input(parse_input(str(path)), engine)
    same(estimates_of(out), result.estimates)
    assert result.replay is not None and result.replay["identical"] and result.counts["gaze_samples"] == len(single)


def test_decimated_recording_is_checked_on_the_sent_ticks(server: RunningServer, engine: NeedEngine,
                                                           tmp_path: Path) -> None:
    cfg = m.session_config(session_id="dec", estimate_decimation=3, lateness_budget_s=0.0)
    path, out = recorded_session(server, tmp_path, cfg, gaze_inputs())
    result = score_input(parse_input(str(path)), engine)
    online = estimates_of(out)
    assert result.replay is not None and result.replay["identical"]
    assert result.replay["matched"] == len(online) < len(result.estimates)


def test_files_open_in_the_standard_mcap_reader(server: RunningServer, tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    inputs = list(merge(gaze_inputs(), [m.utterance(2.0, 3.1, "where does this piece go")]))
    path, out = recorded_session(server, tmp_path, m.session_config(session_id="std"), inputs)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics[topic_for("gaze_sample")] == "helpcue.v1.GazeSample"
        assert topics[topic_for("estimate")] == "helpcue.v1.NeedEstimate"
        assert topics[topic_for("config")] == "helpcue.v1.SessionConfig"
        decoded = list(reader.iter_decoded_messages(topics=[topic_for("gaze_sample"), topic_for("estimate")]))
        meta = {md.name: md.metadata for md in reader.iter_metadata()}
    gaze = [(msg, obj) for _s, ch, msg, obj in decoded if ch.topic == topic_for("gaze_sample")]
    ests = [(msg, obj) for _s, ch, msg, obj in decoded if ch.topic == topic_for("estimate")]
    assert len(gaze) == len(gaze_inputs()) and len(ests) == len(estimates_of(out))
    # log time = originating time; sequence = arrival index
    assert all(msg.log_time == round(obj.capture_time_s * 1e9) for msg, obj in gaze)
    assert all(msg.log_time == round(obj.time_s * 1e9) for msg, obj in ests)
    assert sorted(msg.sequence for msg, _ in gaze) == [msg.sequence for msg, _ in gaze]
    assert meta["helpcue"]["session_id"] == "std" and meta["helpcue"]["format"] == "helpcue.session.v1"


def test_a_cut_off_recording_is_read_up_to_the_cut(server: RunningServer, tmp_path: Path) -> None:
    path, _out = recorded_session(server, tmp_path, m.session_config(session_id="cut"), gaze_inputs(),
                                  chunk_size_bytes=1024)
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 3
    fourth = sorted(c.chunk_start_offset for c in summary.chunk_indexes)[3]
    cut = tmp_path / "cut-short.mcap"
    cut.write_bytes(path.read_bytes()[: fourth + 20])  # three whole chunks and a piece of the fourth
    whole, rec = read_session_recording(path), read_session_recording(cut)
    assert rec.truncated and not whole.truncated and rec.config.session_id == "cut"
    assert 0 < len(rec.inputs) < len(whole.inputs)
    assert rec.inputs == whole.inputs[: len(rec.inputs)]
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    assert main(["score", str(tmp_path / "junk.mcap"), "--out", str(tmp_path / "o"), "--no-plot"]) == 1


def test_two_recordings_of_one_id_get_two_files(tmp_path: Path) -> None:
    cfg = pb.SessionConfig(session_id="same:id")
    with SessionRecorder(tmp_path, "same:id", cfg) as a, SessionRecorder(tmp_path, "same:id", cfg) as b:
        assert a.path != b.path
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same_id.1.mcap", "same_id.mcap"]
    assert read_session_recording(b.path).inputs == []


def test_a_live_server_recording_replays_to_its_estimates(engine: NeedEngine, tmp_path: Path) -> None:
    inputs = list(merge(gaze_inputs(), [m.utterance(2.0, 3.1, "where does this piece go")]))
    with RunningServer(record_dir=tmp_path) as s, s.client() as c:
        cfg = m.session_config(session_id="live-rec")
        cfg.config.record = True
        out = run_session(c, cfg, inputs)
    files = list(tmp_path.glob("live-rec*.mcap"))
    assert len(files) == 1
    result = score_input(parse_input(str(files[0])), engine)
    same(estimates_of(out), result.estimates)
    assert result.replay is not None and result.replay["identical"]


@pytest.mark.parametrize("how", ["half_close", "drain"])
def test_a_session_its_client_did_not_end_replays_to_its_last_estimates(how: str, engine: NeedEngine,
                                                                       tmp_path: Path) -> None:
    """A half-close, or the server draining, ends a session that sent no ``End``; the
    recording holds the end where the server applied it, so the replay also gives the
    last estimates, those the lateness budget held back until the end."""
    inputs = gaze_inputs()
    cfg = m.session_config(session_id=how, lateness_budget_s=1.0)
    cfg.config.record = True
    last_gaze_s = inputs[-1].gaze_sample.capture_time_s
    held = threading.Event()

    def requests() -> Iterator[cpb.ClientMessage]:
        yield cfg
        yield from inputs
        if how == "drain":  # the stream stays open: the server ends it
            held.wait(60)

    with RunningServer(record_dir=tmp_path) as s, s.client() as c:
        call = c.stub.Session(requests(), timeout=120)
        out = []
        if how == "drain":
            for reply in call:
                out.append(reply)
                # Every input has reached the engine: the last tick before the newest gaze,
                # less the budget.
                rate = out[0].started.estimate_rate_hz
                last_tick_s = math.floor((last_gaze_s - 1.0) * rate) / rate
                if reply.HasField("estimate") and reply.estimate.time_s >= last_tick_s:
                    break
            assert s.server is not None
            drained = asyncio.run_coroutine_threadsafe(s.server.registry.drain(10.0), s.loop)
        out += list(call)
        held.set()
        if how == "drain":
            drained.result(30)
    assert out[-1].HasField("ended")
    assert out[-1].ended.reason == (pb.END_REASON_SERVER_DRAINING if how == "drain" else pb.END_REASON_CLIENT_END)
    sent = estimates_of(out)
    assert sent[-1].time_s > last_gaze_s - 1.0  # estimates only the end released
    rec = read_session_recording(tmp_path / f"{how}.mcap")
    assert [k for _s, k, _m in rec.inputs][-1] == "end"
    result = score_input(parse_input(str(rec.path)), engine)
    same(sent, result.estimates)
    assert result.replay is not None and result.replay["identical"] and result.replay["matched"] == len(sent)
