"""The task vocabulary reaches the speech recogniser: in a live session (real server, port 0),
in ``helpcue score`` and in training (a recording folder's audio), on espeak-ng speech made
here. "gizmotron" is a part name tiny.en has never heard: without the vocabulary it is
spelt some other way, with it, it is recognised."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from helpcue.cli import main
from helpcue.engine import NeedEngine
from helpcue.recordings.labels import LabelSpan, write_labels_csv
from helpcue.scoring import ScoreOptions, parse_input, score_input
from helpcue.vocabulary import Vocabulary
from helpcue_client import messages as m
from helpcue_client.cli import main as client_main
from helpcue_client.sources import wav_audio
from helpcue_export.build_bundle import BuildSpec, build_bundle
from helpcue_export.text_models import TextModelSpec
from helpcue_export.train_fusion import read_ds1
from helpcue_export.training_sets import read_training_recording
from lab_media import needs_speech_tools, openface_over, speech_wav
from server_testing import RunningServer, run_session

pytestmark = needs_speech_tools

WORD = "gizmotron"
SPEECH = [(1.0, f"where does the {WORD} go")]
LENGTH_S = 6.0


def _heard(texts: list[str]) -> bool:
    return any(WORD in t.lower() for t in texts)


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return speech_wav(tmp_path_factory.mktemp("vocab") / "talk.wav", SPEECH, LENGTH_S)


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def _folder(root: Path, clip: Path, name: str, *, words: bool) -> Path:
    folder = root / name
    folder.mkdir(parents=True)
    openface_over(folder / "gaze.csv", LENGTH_S)
    (folder / "speech.wav").write_bytes(clip.read_bytes())
    write_labels_csv([LabelSpan(0.0, 1.0, "flow"), LabelSpan(1.0, LENGTH_S, "3")], folder / "labels.csv")
    if words:
        (folder / "vocabulary.txt").write_text(f"# part names\n{WORD}\n", encoding="utf-8")
    return folder


def test_a_sessions_vocabulary_reaches_the_recogniser(server: RunningServer, clip: Path) -> None:
    def transcripts(words: list[str]) -> list[str]:
        with server.client() as c:
            out = run_session(c, m.session_config(vocabulary=words), list(wav_audio(clip)))
        assert not [o for o in out if o.HasField("input_rejected")]
        return [o.transcript.text for o in out if o.HasField("transcript")]

    plain = transcripts([])
    assert plain and not _heard(plain), plain  # the word is not in the default decoding
    assert _heard(transcripts([WORD, "axle"])), "the session's word was not used"


def test_the_client_sends_a_vocabulary_file(server: RunningServer, clip: Path, tmp_path: Path) -> None:
    words = tmp_path / "words.txt"
    words.write_text(f"# this task's parts\n{WORD}\n", encoding="utf-8")
    out = tmp_path / "out.jsonl"
    gaze = openface_over(tmp_path / "gaze.csv", LENGTH_S)
    args = ["stream", "--target", server.target, "--openface", str(gaze), "--audio", str(clip), "--fast", "--all",
            "--out", str(out)]
    assert client_main([*args, "--vocabulary", str(words)]) == 0
    texts = [json.loads(line)["transcript"]["text"] for line in out.read_text().splitlines() if '"transcript"' in line]
    assert _heard(texts), texts
    words.write_text("brick\naxle;pin\n", encoding="utf-8")
    assert client_main([*args, "--vocabulary", str(words)]) == 1  # the server refuses the config


def test_scoring_uses_the_folders_and_the_command_lines_vocabulary(engine: NeedEngine, clip: Path,
                                                                   tmp_path: Path) -> None:
    plain = score_input(parse_input(str(_folder(tmp_path, clip, "plain", words=False))), engine)
    assert not _heard([u.text for u in plain.utterances])
    own = score_input(parse_input(str(_folder(tmp_path, clip, "own", words=True))), engine)
    assert _heard([u.text for u in own.utterances]) and [u.source for u in own.utterances] == ["asr"]
    given = score_input(parse_input(str(tmp_path / "plain")), engine, ScoreOptions(vocabulary=Vocabulary((WORD,))))
    assert _heard([u.text for u in given.utterances])
    # the command line: --vocabulary FILE, and a bad file named with its line
    words = tmp_path / "words.txt"
    words.write_text(f"{WORD}\n", encoding="utf-8")
    out = tmp_path / "out"
    assert main(["score", str(clip), "--vocabulary", str(words), "--out", str(out), "--no-plot"]) == 0
    lines = (out / "talk" / "utterances.csv").read_text()
    assert WORD in lines.lower()
    words.write_text("brick\nsnake_case\n", encoding="utf-8")
    assert main(["score", str(clip), "--vocabulary", str(words), "--out", str(tmp_path / "o2"), "--no-plot"]) == 2


def test_training_hears_a_folders_audio_with_the_vocabulary(clip: Path, tmp_path: Path) -> None:
    folder = _folder(tmp_path, clip, "p01", words=False)
    plain, how = read_training_recording(folder)
    assert how == "asr" and plain.utterances and not _heard([u.text for u in plain.utterances])
    heard, how = read_training_recording(folder, vocabulary=Vocabulary((WORD,)))
    assert how == "asr" and _heard([u.text for u in heard.utterances])
    (folder / "transcript.csv").write_text("start_s,end_s,text\n1.0,2.5,where does the gizmo go\n")
    clean, how = read_training_recording(folder, folder_speech="transcript")
    assert how == "transcript" and [u.text for u in clean.utterances] == ["where does the gizmo go"]


def test_a_recording_folder_with_audio_trains_a_bundle_whose_ds1_comes_from_asr(
        default_bundle_dir: Path, clip: Path, tmp_path: Path) -> None:
    root = tmp_path / "recordings"
    folders = [_folder(root, clip, f"p{i:02d}", words=False) for i in range(3)]
    spec = BuildSpec(name="lab", text=TextModelSpec(kind="naive_bayes"), recordings=tuple(folders),
                     text_report=False, force=True, base_bundle=str(default_bundle_dir), vocabulary=(WORD, "axle"))
    built = build_bundle(spec, tmp_path / "models")
    manifest = json.loads((built / "manifest.json").read_text())
    sessions = manifest["training"]["sessions"]
    assert sessions["utterances_from"] == {"p00": "asr", "p01": "asr", "p02": "asr"}
    assert sessions["folder_speech"] == "audio"
    assert manifest["components"]["vocabulary"] == {"entries": [WORD, "axle"], "source": "given (--vocabulary)"}
    # the folders have no transcript: only speech recognition can have put language into DS1
    assert not any((f / "transcript.csv").exists() for f in folders)
    ds1 = [read_ds1(p) for p in sorted((built / "ds1" / "train").glob("*.csv"))]
    assert ds1 and all(np.any(d.components[:, 2] > 0.0) for d in ds1)
    engine = NeedEngine.load(built)
    assert engine.vocabulary.entries == (WORD, "axle")
