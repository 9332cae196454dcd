"""A recorded session that migrated and resumed replays to the estimates the server sent.

One session on a real server, recorded: gaze, audio that lags the gaze, an utterance, and
``Migrate`` to a version with another window (a fresh window, the pending inputs carried
over). Its stream is cut off while the audio still holds the watermark back, and it
resumes with its token on a new, also recorded, stream, whose first utterance arrives
after gaze that is past it but before the audio is. Checked:

* the two streams' estimates are those of the same inputs in one unbroken session: the
  watermark (newest gaze and audio) came through the detach in the snapshot, so the
  utterance is on time, as it is without the break;
* each recording replays alone to exactly the estimates its stream sent: the first with
  the move to version 3 where the server applied it, the second from the snapshot the
  server resumed it from (its config holds that snapshot, not the token).
"""

from __future__ import annotations

import queue
import time
from dataclasses import replace
from pathlib import Path

import pytest
from helpcue.engine import NeedEngine
from helpcue.recordings.mcap import read_session_recording
from helpcue.scoring import ScoreOptions, parse_input, score_input
from helpcue_client import ModelAdminClient
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from models_testing import BUNDLE, gaze, repository_config, small_repository
from server_testing import RunningServer, estimates_of, same

#: 0.5 s of 16 kHz mono silence (the speech stage finds nothing in it; its chunks still
#: move the audio time the watermark waits for).
SILENCE = b"\0\0" * 8000
#: A stream that has not ended by then has hung: the test fails rather than waits.
CALL_TIMEOUT_S = 120.0


def gaze_between(a_s: float, b_s: float) -> list[pb.ClientMessage]:
    """Gaze samples at 30 Hz with ``a_s < t <= b_s``."""
    return [gaze(k / 30) for k in range(round(a_s * 30) + 1, round(b_s * 30) + 1)]


def audio_between(a_s: float, b_s: float) -> list[pb.ClientMessage]:
    """0.5 s chunks of silence covering ``[a_s, b_s)``."""
    return [m.audio_chunk(k / 2, SILENCE) for k in range(round(a_s * 2), round(b_s * 2))]


def first_part() -> list[pb.ClientMessage]:
    """0–4 s of gaze, audio to 3 s (1 s behind: the watermark follows it), an utterance,
    and Migrate to version 3 after the gaze at 2 s."""
    out = [gaze(0.0)]
    for k in range(1, 121):
        t = k / 30
        out.append(gaze(t))
        if k % 15 == 0 and t <= 3.0:  # each 0.5 s chunk once the gaze has passed its end
            out += audio_between(t - 0.5, t)
        if k == 54:
            out.append(m.utterance(1.0, 1.8, "where does this piece go"))
        if k == 60:
            out.append(m.migrate(3))
    return out


def second_part() -> list[pb.ClientMessage]:
    """The gaze to 5 s, then an utterance that ended at 4.2 s (the gaze is past it, the
    audio is not), the audio to 5 s, the gaze to 6 s."""
    return [*gaze_between(4.0, 5.0), m.utterance(4.0, 4.2, "i am stuck what do i do now"),
            *audio_between(3.0, 5.0), *gaze_between(5.0, 6.0)]


def resume(server: RunningServer, cfg: pb.ClientMessage, resent: list[pb.ClientMessage],
           inputs: list[pb.ClientMessage]) -> list[pb.ServerMessage]:
    """Resume as a client does: after ``SessionStarted``, the inputs of ``resent`` past its
    ``resumed_after_time_s`` (the cut may come before the server has taken the last ones),
    then ``inputs`` and End."""
    requests: queue.Queue[pb.ClientMessage | None] = queue.Queue()

    with server.client() as client:
        call = client.stub.Session(iter(requests.get, None), timeout=CALL_TIMEOUT_S)
        requests.put(cfg)
        out = [next(call)]
        after = out[0].started.resumed_after_time_s
        for msg in [*(g for g in resent if g.gaze_sample.capture_time_s > after), *inputs, m.end()]:
            requests.put(msg)
        requests.put(None)
        out += list(call)
    return out


def config(session_id: str, **kw: object) -> pb.ClientMessage:
    return m.session_config(session_id=session_id, bundle_name=BUNDLE, lateness_budget_s=0.5, audio_stall_s=10.0,
                            outputs=("estimate", "transcript"), **kw)  # type: ignore[arg-type]


def run_until(server: RunningServer, cfg: pb.ClientMessage, inputs: list[pb.ClientMessage],
              last_estimate_s: float) -> list[pb.ServerMessage]:
    """Send ``cfg`` and ``inputs`` on a stream that stays open, read until the estimate at
    ``last_estimate_s``, then cancel the call (the session detaches, resumable)."""
    requests: queue.Queue[pb.ClientMessage | None] = queue.Queue()

    out: list[pb.ServerMessage] = []
    with server.client() as client:
        call = client.stub.Session(iter(requests.get, None), timeout=CALL_TIMEOUT_S)
        for msg in [cfg, *inputs]:
            requests.put(msg)
        for reply in call:
            out.append(reply)
            if reply.HasField("estimate") and reply.estimate.time_s >= last_estimate_s - 1e-9:
                break
        call.cancel()
        requests.put(None)
    assert out[-1].HasField("estimate") and out[-1].estimate.time_s >= last_estimate_s - 1e-9, kinds(out)
    deadline = time.monotonic() + 10
    while server.active() and time.monotonic() < deadline:
        time.sleep(0.01)
    return out


@pytest.fixture(scope="module")
def sessions(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    repo = small_repository()
    folder = tmp_path_factory.mktemp("recordings")
    with RunningServer(replace(repository_config(repo), record_dir=folder, metrics_port=None)) as srv, \
            ModelAdminClient(srv.target) as admin:
        admin.load(BUNDLE, 3)
        # Cut off where the audio (3 s) holds the watermark (minus the 0.5 s budget) back.
        first = run_until(srv, config("mover", record=True), first_part(), last_estimate_s=2.5)
        token = first[0].started.resume_token
        second = resume(srv, config("mover", record=True, resume_token=token), gaze_between(2.9, 4.0),
                        second_part())
        with srv.client() as client:
            straight = list(client.session(config("straight"), [*first_part(), *second_part()]))
    return {"repo": repo, "folder": folder, "first": first, "second": second, "straight": straight}


def kinds(outputs: object) -> list[str]:
    return [o.WhichOneof("kind") for o in outputs]  # type: ignore[attr-defined]


def test_a_migrated_and_resumed_session_gives_the_unbroken_sessions_estimates(sessions: dict[str, object]) -> None:
    first, second, straight = (sessions[k] for k in ("first", "second", "straight"))
    assert "migrated" in kinds(first) and "migrated" in kinds(straight)
    moved = next(o.migrated for o in first if o.HasField("migrated"))  # type: ignore[attr-defined]
    assert moved.mode == pb.MIGRATION_MODE_FRESH_WINDOW and (moved.from_bundle_version, moved.bundle_version) == (1, 3)
    assert second[0].started.resumed and second[0].started.bundle_version == 3  # type: ignore[index]
    assert not any(o.HasField("warning") for o in second)  # type: ignore[attr-defined]
    broken = estimates_of(first) + estimates_of(second)  # type: ignore[arg-type]
    unbroken = estimates_of(straight)  # type: ignore[arg-type]
    assert {e.bundle_version for e in broken} == {1, 3}
    assert [(e.time_s, e.p_need, e.language, e.bundle_version) for e in broken] == \
        [(e.time_s, e.p_need, e.language, e.bundle_version) for e in unbroken]
    # The second utterance counted from its end (4.2 s) on: it was on time.
    first_after = next(e for e in estimates_of(second) if e.time_s >= 4.25)  # type: ignore[arg-type]
    assert first_after.last_utterance == "i am stuck what do i do now"


def test_each_recording_replays_alone_to_what_its_stream_sent(sessions: dict[str, object]) -> None:
    repo, folder = sessions["repo"], sessions["folder"]
    assert isinstance(repo, Path) and isinstance(folder, Path)
    engine = NeedEngine.load(repo / BUNDLE / "1")
    before, after = folder / "mover.mcap", folder / "mover.1.mcap"
    rec = read_session_recording(before)
    assert [msg.bundle_version for _s, k, msg in rec.inputs if k == "migrate"] == [3]
    resumed = read_session_recording(after)
    assert not resumed.config.resume_token and resumed.config.resume_snapshot
    for path, sent in ((before, sessions["first"]), (after, sessions["second"])):
        result = score_input(parse_input(str(path)), engine, ScoreOptions(models_dir=repo))
        assert result.replay is not None and result.replay["identical"], result.replay
        same(estimates_of(sent), result.estimates)  # type: ignore[arg-type]


def test_a_session_moved_by_an_unload_replays(tmp_path: Path) -> None:
    """An operator's forced unload moves a recorded session (sending gaze_samples messages)
    at a place of the server's choosing; the recording holds it there, and replays."""
    repo = small_repository()
    with RunningServer(replace(repository_config(repo), record_dir=tmp_path, metrics_port=None)) as srv, \
            ModelAdminClient(srv.target) as admin:
        admin.load(BUNDLE, 2)
        requests: queue.Queue[pb.ClientMessage | None] = queue.Queue()

        batches = [m.gaze_samples(gaze_between(k / 2, (k + 1) / 2)) for k in range(12)]  # 0.5 s each
        with srv.client() as client:
            call = client.stub.Session(iter(requests.get, None), timeout=CALL_TIMEOUT_S)
            requests.put(config("unloaded", record=True))
            out = [next(call)]
            for msg in batches[:6]:
                requests.put(msg)
            while not (out[-1].HasField("estimate") and out[-1].estimate.time_s >= 2.0):
                out.append(next(call))
            admin.set_default(BUNDLE, 2)
            assert admin.unload(BUNDLE, 1, force=True).sessions_migrated == 1
            for msg in [*batches[6:], m.end()]:
                requests.put(msg)
            requests.put(None)
            out += list(call)
    moved = [o.migrated for o in out if o.HasField("migrated")]
    assert len(moved) == 1 and moved[0].bundle_version == 2 and "version 1 was unloaded" in moved[0].message
    assert {e.bundle_version for e in estimates_of(out)} == {1, 2}
    rec = read_session_recording(tmp_path / "unloaded.mcap")
    assert [msg.bundle_version for _s, k, msg in rec.inputs if k == "migrate"] == [2]
    result = score_input(parse_input(str(rec.path)), NeedEngine.load(repo / BUNDLE / "1"),
                         ScoreOptions(models_dir=repo))
    assert result.replay is not None and result.replay["identical"], result.replay
    same(estimates_of(out), result.estimates)


def test_a_session_detached_before_its_first_estimate_resumes(tmp_path: Path) -> None:
    """Detached within its lateness budget of the start (its watermark still before the
    session start), a session resumes and gives the unbroken session's estimates."""
    with RunningServer(replace(repository_config(small_repository()), metrics_port=None)) as srv:
        requests: queue.Queue[pb.ClientMessage | None] = queue.Queue()

        with srv.client() as client:
            call = client.stub.Session(iter(requests.get, None), timeout=CALL_TIMEOUT_S)
            for msg in (config("early"), gaze(0.0), gaze(1 / 30), gaze(2 / 30)):
                requests.put(msg)
            token = next(call).started.resume_token
            time.sleep(0.3)  # the samples reach the engine (any that do not are sent again on resume)
            call.cancel()
            requests.put(None)
        deadline = time.monotonic() + 10
        while srv.active() and time.monotonic() < deadline:
            time.sleep(0.01)
        rest = gaze_between(2 / 30, 3.0)
        resumed = resume(srv, config("early", resume_token=token), [gaze(1 / 30), gaze(2 / 30)], rest)
        with srv.client() as client:
            straight = list(client.session(config("straight"), [gaze(0.0), gaze(1 / 30), gaze(2 / 30), *rest]))
    assert resumed[0].started.resumed
    assert [(e.time_s, e.p_need) for e in estimates_of(resumed)] == \
        [(e.time_s, e.p_need) for e in estimates_of(straight)]
