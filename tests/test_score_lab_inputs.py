"""helpcue score on what labs have besides videos: an audio file alone, a recording folder's
speech.wav, names per recording, and streams of one recording that end apart (gaze that
stops early is a face that left, not a direction held to the end)."""

from __future__ import annotations

import json
import wave
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from helpcue.cli import main
from helpcue.engine import NeedEngine
from helpcue.errors import InputError
from helpcue.gaze_analyzer import NO_FACE
from helpcue.openface import read_openface_csv
from helpcue.recordings.folders import write_transcript_csv
from helpcue.scoring import ScoreOptions, parse_input, score_input
from helpcue.scoring.stages import GazeArrays, transcribe_folder_audio
from helpcue.scoring.stream_ends import STREAM_END_TOLERANCE_S, StreamEnds, continue_gaze
from helpcue_client import messages as m
from helpcue_client.sources import merge, wav_audio
from lab_media import needs_speech_tools, openface_over, speech_wav
from server_testing import RunningServer, estimates_of, run_session, same

pytestmark = needs_speech_tools

SPEECH = [(1.0, "can you help me with this please"), (5.0, "okay I think I have it now")]
LENGTH_S = 8.0


@pytest.fixture(scope="module")
def talk(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return speech_wav(tmp_path_factory.mktemp("talk") / "talk.wav", SPEECH, LENGTH_S)


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


# ---------------------------------------------------------------------------- audio alone


def test_an_audio_file_alone_equals_a_live_audio_only_session(server: RunningServer, engine: NeedEngine,
                                                              talk: Path) -> None:
    offline = score_input(parse_input(str(talk)), engine)
    assert offline.kind == "audio" and offline.name == "talk"
    assert [u.source for u in offline.utterances] == ["asr", "asr"]
    assert "help" in offline.utterances[0].text.lower()
    assert offline.estimates and all(e.gaze_direction == NO_FACE and e.mutual_gaze == 0.0 for e in offline.estimates)
    assert offline.estimates[-1].t_s >= LENGTH_S - 1.5
    with server.client() as c:
        out = run_session(c, m.session_config(session_id="audio-only"), list(wav_audio(talk)))
    assert not [o for o in out if o.HasField("input_rejected")]
    same(estimates_of(out), offline.estimates)


def test_the_command_line_scores_an_audio_file(default_bundle_dir: Path, talk: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["score", str(talk), "--out", str(out), "--no-plot"]) == 0
    summary = json.loads((out / "talk" / "summary.json").read_text())
    assert summary["kind"] == "audio" and summary["counts"]["utterances"] == 2 and summary["warnings"] == []


# ---------------------------------------------------------------------------- names


def test_name_names_each_recording(default_bundle_dir: Path, talk: Path, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    gaze = openface_over(tmp_path / "gaze.csv", LENGTH_S)
    transcript = tmp_path / "t.csv"
    write_transcript_csv([], transcript)
    out = tmp_path / "out"
    code = main(["score", f"{gaze}+{talk}", f"{gaze}+{transcript}", f"{tmp_path / 'missing.csv'}",
                 "--name", "p01", "--name", "p02", "--name", "p03", "--out", str(out), "--no-plot"])
    assert code == 1  # the third does not exist, and is reported under its name
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["p01", "p02"]
    doc = json.loads((out / "summary.json").read_text())
    assert [r["name"] for r in doc["recordings"]] == ["p01", "p02"] and doc["failed"][0]["name"] == "p03"
    assert "helpcue score: p03: error: " in capsys.readouterr().err
    for names, message in ((["a"], "--name: got 1 --name for 2 recordings"),
                           (["a", "a"], "--name: the same name for two recordings: a"),
                           (["a", "x/y"], "--name: expected a folder name")):
        flags = [f for n in names for f in ("--name", n)]
        assert main(["score", str(gaze), str(talk), *flags, "--out", str(tmp_path / "bad"), "--no-plot"]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())


# ---------------------------------------------------------------------------- a folder's audio


def _folder(tmp_path: Path, talk: Path, name: str = "p01") -> Path:
    folder = tmp_path / name
    folder.mkdir()
    openface_over(folder / "gaze.csv", LENGTH_S)
    (folder / "speech.wav").write_bytes(talk.read_bytes())
    return folder


def test_a_folders_speech_wav_is_heard_as_the_server_hears_it(engine: NeedEngine, talk: Path, tmp_path: Path) -> None:
    folder = _folder(tmp_path, talk)
    scored = score_input(parse_input(str(folder)), engine)
    assert [u.source for u in scored.utterances] == ["asr", "asr"] and scored.warnings == []
    # the folder scores as its gaze.csv and speech.wav given as a + group
    group = score_input(parse_input(f"{folder / 'gaze.csv'}+{folder / 'speech.wav'}"), engine)
    assert scored.estimates == group.estimates and scored.utterances == group.utterances
    # the seam for training gives the same utterances
    heard = transcribe_folder_audio(folder, vocabulary=engine.vocabulary)  # the bundle's, as scoring uses
    assert heard is not None and heard.path == folder / "speech.wav" and heard.warnings == ()
    assert [(u.start_s, u.end_s, u.text) for u in heard.utterances] == \
        [(u.start_s, u.end_s, u.text) for u in scored.utterances]
    assert transcribe_folder_audio(tmp_path) is None


def test_a_folder_with_a_transcript_and_audio(engine: NeedEngine, talk: Path, tmp_path: Path) -> None:
    folder = _folder(tmp_path, talk)
    write_transcript_csv([], folder / "transcript.csv")
    (folder / "transcript.csv").write_text("start_s,end_s,text\n1.0,2.5,where does this go\n")
    by_audio = score_input(parse_input(str(folder)), engine)
    assert [u.source for u in by_audio.utterances] == ["asr", "asr"]
    assert by_audio.warnings == ["transcript.csv is not scored: the folder's speech.wav is, through speech "
                                 "recognition, as the server would hear it (--folder-speech transcript scores the "
                                 "transcript)"]
    by_text = score_input(parse_input(str(folder)), engine, ScoreOptions(folder_speech="transcript"))
    assert [(u.text, u.source) for u in by_text.utterances] == [("where does this go", "transcript")]
    assert by_text.warnings[0].startswith("speech.wav is not scored")


def test_a_folders_audio_start(engine: NeedEngine, talk: Path, tmp_path: Path) -> None:
    folder = _folder(tmp_path, talk)
    at_zero = transcribe_folder_audio(folder)
    (folder / "recording.json").write_text(json.dumps({"audio_start_s": 2.0}))
    later = transcribe_folder_audio(folder)
    assert at_zero is not None and later is not None
    assert [u.text for u in later.utterances] == [u.text for u in at_zero.utterances]
    for a, b in zip(at_zero.utterances, later.utterances, strict=True):
        assert b.start_s == pytest.approx(a.start_s + 2.0, abs=1e-9)
    (folder / "recording.json").write_text(json.dumps({"audio_start_s": "soon"}))
    with pytest.raises(InputError, match="audio_start_s: expected seconds"):
        transcribe_folder_audio(folder)
    (folder / "recording.json").unlink()
    (folder / "speech.flac").write_bytes(b"")
    with pytest.raises(InputError, match=r"two audio files: speech\.wav and speech\.flac"):
        score_input(parse_input(str(folder)), engine)


# ---------------------------------------------------------------------------- streams that end apart


def test_gaze_that_ends_early_is_a_face_that_left(server: RunningServer, engine: NeedEngine, talk: Path,
                                                 tmp_path: Path) -> None:
    """2.4 s of gaze with 8 s of audio: a warning, and after the dropout hold the direction is
    None, as in a live session whose client sends face-absent samples after its camera stops."""
    gaze = openface_over(tmp_path / "short.csv", 2.4)
    result = score_input(parse_input(f"{gaze}+{talk}"), engine)
    hold = engine.params.gaze_analyzer.dropout_hold_s
    assert result.warnings == [
        "streams differ in length: gaze ends at 2.4 s, audio at 8.0 s (5.6 s later, tolerance 1 s): after 2.4 s "
        f"the face is scored as absent (direction None after the {hold:g} s dropout hold)"]
    last = read_openface_csv(gaze)[-1].t_s
    assert any(e.gaze_direction != NO_FACE for e in result.estimates if e.t_s <= last)
    after = [e for e in result.estimates if e.t_s > last + hold]
    assert after and all(e.gaze_direction == NO_FACE and e.mutual_gaze == 0.0 for e in after)
    assert result.estimates[-1].t_s >= LENGTH_S - 1.5
    assert result.counts["gaze_samples"] == 100 and result.counts["face_absent_samples_added"] > 0
    # the same inputs streamed live: the CSV's samples, then face-absent ones, and the audio
    samples = read_openface_csv(gaze)
    padded = continue_gaze(GazeArrays.of(samples), StreamEnds(gaze_s=last, audio_s=LENGTH_S))
    messages = [m.gaze_sample(s.t_s, s.gaze_angle_x, s.gaze_angle_y, pose_rx_rad=s.pose_rx, pose_ry_rad=s.pose_ry,
                              pose_rz_rad=s.pose_rz, confidence=s.confidence, success=s.face) for s in samples]
    messages += [m.gaze_sample(float(t), 0.0, 0.0, confidence=0.0, success=False) for t in padded.t_s[len(samples):]]
    with server.client() as c:
        out = run_session(c, m.session_config(session_id="short-gaze"), list(merge(messages, wav_audio(talk))))
    same(estimates_of(out), result.estimates)


def test_audio_that_ends_early_warns(engine: NeedEngine, talk: Path, tmp_path: Path) -> None:
    short = tmp_path / "short.wav"
    with wave.open(str(talk), "rb") as w:
        params, frames = w.getparams(), w.readframes(2 * w.getframerate())
    with wave.open(str(short), "wb") as w:
        w.setparams(params)
        w.writeframes(frames)
    result = score_input(parse_input(f"{openface_over(tmp_path / 'gaze.csv', LENGTH_S)}+{short}"), engine)
    assert result.warnings == ["streams differ in length: audio ends at 2.0 s, gaze at 7.9 s (5.9 s later, "
                               "tolerance 1 s): nothing is heard after 2.0 s"]
    assert result.counts["face_absent_samples_added"] == 0


def test_streams_within_the_tolerance_are_left_alone(engine: NeedEngine, talk: Path, tmp_path: Path) -> None:
    gaze = openface_over(tmp_path / "gaze.csv", LENGTH_S - STREAM_END_TOLERANCE_S + 0.2)
    result = score_input(parse_input(f"{gaze}+{talk}"), engine)
    assert result.warnings == [] and result.counts["face_absent_samples_added"] == 0


def test_face_absent_samples_follow_the_frame_interval() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.3])
    ones = np.ones(4)
    gaze = GazeArrays(t, 0.1 * ones, 0.2 * ones, 0.9 * ones, np.ones(4, dtype=bool))
    out = continue_gaze(gaze, StreamEnds(gaze_s=0.3, transcript_s=2.0))
    assert out.t_s[4:].tolist() == [0.3 + 0.1 * k for k in range(1, 18)]  # 0.1 s apart, up to 2.0 s
    assert not out.face[4:].any() and (out.confidence[4:] == 0).all() and out.face[:4].all()
    assert out.t_s[:4].tolist() == t.tolist()
    assert continue_gaze(gaze, StreamEnds(gaze_s=0.3, audio_s=1.2)) is gaze  # within the 1 s tolerance
    assert continue_gaze(gaze, StreamEnds(gaze_s=0.3)) is gaze  # nothing else to follow
