"""The resume rules both Python clients follow (helpcue_client.resume), on their own: what
a stream starts with, what a resumed stream resends, which errors are retried and after
how long. The clients against a real server that goes away: tests/test_client_stream.py."""

from __future__ import annotations

import grpc
import pytest
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.resume import LOCAL_WRITE_FAILURE, STARTED_TIMEOUT_S, ResendPoint, ResumeState, is_broken_stream

C = grpc.StatusCode


def _started(session_id: str = "s-1", token: str = "tok", after_s: float = 0.0) -> pb.SessionStarted:
    return pb.SessionStarted(session_id=session_id, resume_token=token, resumed_after_time_s=after_s)


def test_the_first_stream_sends_the_config_as_given_and_later_ones_resume_it() -> None:
    config = m.session_config(session_id="")
    state = ResumeState(config)
    assert state.first_message() is config
    assert state.on_started(_started("server-chosen", "t1")) is None  # the first stream sends everything
    assert state.on_break(C.UNAVAILABLE, "connection reset") == pytest.approx(0.5)
    again = state.first_message()
    assert (again.config.session_id, again.config.resume_token) == ("server-chosen", "t1")
    assert config.config.resume_token == ""  # the caller's config is left as it was
    assert state.on_started(_started("server-chosen", "t2", after_s=1.25)) == ResendPoint(1.25)
    assert state.first_message().config.resume_token == "t2"


def test_a_resumed_stream_resends_the_inputs_after_the_servers_newest() -> None:
    inputs = [m.gaze_sample(t, 0.0, 0.3) for t in (0.0, 1.0, 1.25, 2.0)] + [m.utterance(0.5, 1.5, "help")]
    got = [msg for msg in inputs if ResumeState.resend(msg, 1.25)]
    assert got == [inputs[3], inputs[4]]
    assert all(ResumeState.resend(msg, None) for msg in inputs)


def test_each_stream_is_resent_after_its_own_point_of_the_servers_state() -> None:
    audio = m.audio_chunk(5.5, b"\0\0" * 1600)  # 5.5 .. 5.6 s
    inputs = [m.gaze_sample(8.0, 0.0, 0.3), m.gaze_sample(8.1, 0.0, 0.3), audio, m.audio_chunk(5.0, b"\0\0" * 1600),
              m.utterance(6.0, 7.5, "help"), m.migrate(2), m.robot_speech(6.5, 7.0), m.migrate(3),
              pb.ClientMessage(gaze_samples=pb.GazeSamples(samples=[m.gaze_sample(t, 0.0, 0.3).gaze_sample
                                                                    for t in (7.9, 8.2)]))]
    point = ResendPoint(8.0, pb.ResumePoint(gaze_time_s=8.0, audio_time_s=5.55, utterance_time_s=7.0,
                                            robot_speech_time_s=7.0, migrations=1))
    migrations, got = 0, []
    for msg in inputs:
        migrations += msg.HasField("migrate")
        got.append(ResumeState.resend(msg, point, migrations))
    # Gaze after 8.0 s; audio that ends after 5.55 s, though older than the gaze (the single
    # resumed_after_time_s = 8.0 dropped it, and its speech with it); the utterance ending
    # after 7.0 s; the second migration, the first having been applied; the later sample
    # of a gaze_samples message.
    assert got[:5] == [None, inputs[1], audio, None, inputs[4]]
    assert got[5:8] == [None, None, inputs[7]]
    last = got[8]
    assert last is not None and [g.capture_time_s for g in last.gaze_samples.samples] == [pytest.approx(8.2)]
    # from a server without resume_point: everything after resumed_after_time_s, as before
    assert [ResumeState.resend(msg, ResendPoint(8.0)) is not None for msg in inputs[:3]] == [False, True, False]


def test_estimates_made_again_after_a_resume_are_not_yielded_twice() -> None:
    state = ResumeState(m.session_config(session_id="s"))
    est = [pb.ServerMessage(estimate=pb.NeedEstimate(time_s=t)) for t in (1.0, 2.0, 3.0, 2.0, 3.0, 4.0)]
    assert [state.fresh(o) for o in est] == [True, True, True, False, False, True]
    assert state.fresh(pb.ServerMessage(started=pb.SessionStarted()))


@pytest.mark.parametrize(("code", "details", "broken"), [
    (C.UNAVAILABLE, "Socket closed", True),
    (C.INTERNAL, LOCAL_WRITE_FAILURE, True),   # grpc's own status for a write on a dropped connection
    (C.INTERNAL, "our bug", False),            # a server's INTERNAL is not retried
    (C.INVALID_ARGUMENT, "config.bundle_name", False),
    (C.FAILED_PRECONDITION, "resume token unknown", False),
    (None, None, False),                       # not a call error
])
def test_only_a_broken_stream_is_resumed(code: grpc.StatusCode | None, details: str | None, broken: bool) -> None:
    assert is_broken_stream(code, details) is broken
    state = ResumeState(m.session_config())
    state.on_started(_started())
    assert (state.on_break(code, details) is not None) is broken


def test_no_resume_before_a_session_started_and_at_most_max_attempts_streams() -> None:
    state = ResumeState(m.session_config(), max_attempts=3, backoff_s=0.2)
    assert state.on_break(C.UNAVAILABLE, "") is None  # no session to resume yet
    state = ResumeState(m.session_config(), max_attempts=3, backoff_s=0.2)
    state.on_started(_started())
    assert state.on_break(C.UNAVAILABLE, "") == pytest.approx(0.2)
    # the reconnect breaks before its own SessionStarted: still resumed (the first one's is kept)
    assert state.on_break(C.UNAVAILABLE, "") == pytest.approx(0.4)
    assert state.on_break(C.UNAVAILABLE, "") is None  # the third stream was the last
    assert state.attempt == 3


def test_bad_settings_are_refused_and_the_started_wait_is_bounded() -> None:
    with pytest.raises(ValueError, match="max_attempts"):
        ResumeState(m.session_config(), max_attempts=0)
    with pytest.raises(ValueError, match="backoff_s"):
        ResumeState(m.session_config(), backoff_s=-1.0)
    for bad in (0.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="started_timeout_s"):
            ResumeState(m.session_config(), started_timeout_s=bad)
    assert 0 < STARTED_TIMEOUT_S < float("inf")
