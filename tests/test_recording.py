"""Recording folders, label/transcript/robot-speech CSVs, and label look-ups."""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpcue.errors import InputError
from helpcue.inputs import GazeSample, RobotSpeech, Utterance
from helpcue.recordings.folders import (
    Recording,
    read_recording_dir,
    read_robot_speech_csv,
    read_transcript_csv,
    write_recording_dir,
)
from helpcue.recordings.labels import (
    LEVELS,
    LabelSpan,
    level_at,
    level_indices_at,
    levels_at,
    read_labels_csv,
    write_labels_csv,
)

OPENFACE_V1 = Path(__file__).parent / "data" / "openface" / "pyfeat_OpenFace_Test_v1format.csv"


def _recording() -> Recording:
    seen = [GazeSample(i / 30, 0.01 * i, -0.02 * i, 0.1, -0.1, 0.05, 0.9) for i in range(90)]
    lost = GazeSample(0.0, confidence=0.1, face=False)  # lost-face samples have zeroed angles
    gaze = tuple(s if i % 7 else GazeSample(s.t_s, confidence=lost.confidence, face=False) for i, s in enumerate(seen))
    utterances = (
        Utterance(0.2, 1.1, "where does this go?"),
        Utterance(1.5, 2.0, 'he said "okay, right", then left'),
    )
    return Recording(
        name="unit",
        gaze=gaze,
        utterances=utterances,
        robot_speech=(RobotSpeech(2.1, 2.9),),
        labels=(LabelSpan(0.0, 1.0, "flow"), LabelSpan(1.0, 2.0, "3"), LabelSpan(2.5, 3.0, "1")),
        duration_s=3.0,
        metadata={"participant": 4, "effects": {"bias_x_rad": 0.0123456789}},
    )


def test_round_trip_identical(tmp_path: Path) -> None:
    rec = _recording()
    write_recording_dir(rec, tmp_path / "r")
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == [
        "gaze.csv",
        "labels.csv",
        "recording.json",
        "robot_speech.csv",
        "transcript.csv",
    ]
    back = read_recording_dir(tmp_path / "r")
    assert back == rec
    # writing what was read gives the same bytes
    write_recording_dir(back, tmp_path / "again")
    for name in ("gaze.csv", "labels.csv", "recording.json", "robot_speech.csv", "transcript.csv"):
        assert (tmp_path / "r" / name).read_bytes() == (tmp_path / "again" / name).read_bytes()


def test_unlabelled_recording_drops_stale_labels(tmp_path: Path) -> None:
    rec = _recording()
    write_recording_dir(rec, tmp_path)
    unlabelled = Recording(rec.name, rec.gaze, rec.utterances, rec.robot_speech, (), rec.duration_s)
    write_recording_dir(unlabelled, tmp_path)
    assert not (tmp_path / "labels.csv").exists()
    assert read_recording_dir(tmp_path).labels == ()


def test_minimal_folder_with_real_openface_output(tmp_path: Path) -> None:
    """A lab's folder: raw OpenFace output and a transcript, no sidecar: name and duration inferred."""
    folder = tmp_path / "p07"
    folder.mkdir()
    shutil.copy(OPENFACE_V1, folder / "gaze.csv")
    (folder / "transcript.csv").write_text("start_s,end_s,text\n0.05,0.2,can you help me\n0.01,0.02,hmm\n")
    rec = read_recording_dir(folder)
    assert rec.name == "p07"
    assert len(rec.gaze) == 100
    assert rec.duration_s == 0.2  # latest time in any file
    assert [u.text for u in rec.utterances] == ["hmm", "can you help me"]  # sorted by end
    assert rec.robot_speech == () and rec.labels == ()


def test_labels_csv_accepts_level_spellings(tmp_path: Path) -> None:
    p = tmp_path / "labels.csv"
    p.write_text("start_s,end_s,level,note\n5,9, Flow ,x\n0,2,FLOW,\n2,5,3,asked\n10,11.5,0,\n")
    spans = read_labels_csv(p)
    assert spans == (
        LabelSpan(0.0, 2.0, "flow"),
        LabelSpan(2.0, 5.0, "3"),
        LabelSpan(5.0, 9.0, "flow"),
        LabelSpan(10.0, 11.5, "0"),
    )
    write_labels_csv(spans, tmp_path / "out.csv")
    assert read_labels_csv(tmp_path / "out.csv") == spans
    assert spans[1].needs_help and not spans[0].needs_help


@pytest.mark.parametrize(
    ("text", "field", "message"),
    [
        ("start_s,end_s,level\n0,1,flow\n1,2,4\n", "labels.csv:3:level", "expected a level"),
        ("start_s,end_s,level\n0,1,flow\n2,1,2\n", "labels.csv:3:end_s", "end_s >= start_s"),
        ("start_s,end_s,level\n0,1,flow\n1,1,2\n", "labels.csv:3:end_s", "empty span"),
        ("start_s,end_s,level\n0,1,flow\nx,2,2\n", "labels.csv:3:start_s", "got 'x'"),
        ("start_s,end_s,level\n0,1,flow\n1,nan,2\n", "labels.csv:3:end_s", "finite"),
        ("start_s,end_s,level\n0,-1,flow\n", "labels.csv:2:end_s", "finite seconds"),
        ("start_s,end_s,level\n0,10,flow\n\n4,12,2\n", "labels.csv:4:start_s", "overlaps [0.0, 10.0) of line 2"),
        ("start_s,end_s,level\n0,1\n", "labels.csv:2", "row has 2 values"),
        ("start_s,stop_s,level\n0,1,2\n", "labels.csv:1:end_s", "missing column 'end_s'"),
        ("", "labels.csv:1", "empty file"),
    ],
)
def test_bad_labels_name_line_and_column(tmp_path: Path, text: str, field: str, message: str) -> None:
    p = tmp_path / "labels.csv"
    p.write_text(text)
    with pytest.raises(InputError) as err:
        read_labels_csv(p)
    assert err.value.field == f"{tmp_path}/{field}"
    assert message in err.value.detail


def test_transcript_and_robot_speech_errors(tmp_path: Path) -> None:
    t = tmp_path / "transcript.csv"
    t.write_text("start_s,end_s,text\n0,1,hello\n1,2,   \n")
    with pytest.raises(InputError) as err:
        read_transcript_csv(t)
    assert err.value.field == f"{t}:3:text"
    r = tmp_path / "robot_speech.csv"
    r.write_text("start_s,end_s,text\n3,2,yes you are on the right track\n")
    with pytest.raises(InputError) as err:
        read_robot_speech_csv(r)
    assert err.value.field == f"{r}:2:end_s"
    r.write_text("start_s,end_s,text\n3,4,yes\n1,2,\n")
    assert read_robot_speech_csv(r) == (RobotSpeech(1.0, 2.0), RobotSpeech(3.0, 4.0))


def test_folder_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(InputError) as err:
        read_recording_dir(tmp_path / "missing")
    assert err.value.field == str(tmp_path / "missing")
    write_recording_dir(_recording(), tmp_path)
    (tmp_path / "recording.json").write_text(json.dumps({"name": "x", "face_id": "zero"}))
    with pytest.raises(InputError) as err:
        read_recording_dir(tmp_path)
    assert err.value.field == f"{tmp_path / 'recording.json'}:face_id"
    (tmp_path / "recording.json").write_text("{")
    with pytest.raises(InputError, match="cannot read JSON"):
        read_recording_dir(tmp_path)
    (tmp_path / "recording.json").unlink()
    (tmp_path / "gaze.csv").unlink()
    with pytest.raises(InputError) as err:
        read_recording_dir(tmp_path)
    assert err.value.field == str(tmp_path / "gaze.csv")


def test_recording_checks_order_and_overlaps() -> None:
    with pytest.raises(InputError) as err:
        Recording("x", (GazeSample(1.0), GazeSample(0.5)), (), (), (), 2.0)
    assert err.value.field == "recording.gaze[1]"
    with pytest.raises(InputError) as err:
        Recording("x", (), (), (), (LabelSpan(0.0, 2.0, "0"), LabelSpan(1.0, 3.0, "1")), 3.0)
    assert err.value.field == "recording.labels[1].start_s"
    with pytest.raises(InputError) as err:
        LabelSpan(0.0, 1.0, "Flow")
    assert err.value.field == "label.level"


def test_level_look_ups() -> None:
    spans = (LabelSpan(0.0, 1.0, "flow"), LabelSpan(1.0, 2.0, "3"), LabelSpan(2.5, 3.0, "1"))
    times = np.array([-0.1, 0.0, 0.999, 1.0, 1.5, 2.0, 2.2, 2.5, 2.99, 3.0, 10.0])
    expected = [None, "flow", "flow", "3", "3", None, None, "1", "1", None, None]
    assert [level_at(spans, float(t)) for t in times] == expected
    assert levels_at(spans, times) == expected
    codes = level_indices_at(spans, times)
    assert codes.dtype == np.int8
    assert codes.tolist() == [LEVELS.index(e) if e else -1 for e in expected]
    assert level_indices_at((), times).tolist() == [-1] * len(times)
    # many queries against many spans agree with the scalar look-up
    rng = np.random.default_rng(3)
    edges = np.cumsum(rng.integers(1, 5, 400)).astype(float)
    many = tuple(LabelSpan(a, b, LEVELS[i % 5]) for i, (a, b) in enumerate(itertools.pairwise(edges)))
    q = rng.uniform(0.0, edges[-1] + 5, 2000)
    assert levels_at(many, q) == [level_at(many, float(t)) for t in q]


def test_numpy_numbers_are_shown_plainly_in_errors() -> None:
    """Spans and durations computed with numpy report their values as plain numbers."""
    with pytest.raises(InputError) as err:
        LabelSpan(np.float64("nan"), 1.0, "0")
    assert err.value.detail == "expected a finite number of seconds, got nan"
    with pytest.raises(InputError) as err:
        LabelSpan(np.float64(2.5), np.float64(1.25), "0")
    assert err.value.detail == "expected end_s > start_s, got start_s=2.5 end_s=1.25"
    with pytest.raises(InputError) as err:
        Recording("x", (), (), (), (), np.float64(-1.5))
    assert err.value.detail == "expected seconds in [0, 604800], got -1.5"
