"""helpcue score on OpenFace CSVs, transcripts and recording folders: same answer as the
server, outputs, scores against labels, the command line (bad inputs skipped, -j)."""

from __future__ import annotations

import csv
import dataclasses
import json
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from helpcue.cli import main
from helpcue.engine import NeedEngine
from helpcue.inputs import NeedEstimate
from helpcue.openface import read_openface_csv
from helpcue.recordings.folders import Recording, write_recording_dir
from helpcue.recordings.labels import NEED_LEVELS, LabelSpan, level_at
from helpcue.scoring import ScoreOptions, parse_input, score_input
from helpcue.scoring.metrics import prf
from helpcue.scoring.outputs import pooled_scores, recording_scores, write_recording
from helpcue.server.config import ServerConfig
from helpcue_client import messages as m
from helpcue_client.sources import merge, openface_gaze
from server_testing import OPENFACE_V1, RunningServer, estimates_of, run_session, same

DATA = Path(__file__).resolve().parent / "data"
OPENFACE_V2 = DATA / "openface" / "openface2_multi.csv"
UTTERANCES = [(0.4, 1.2, "where does this piece go"), (2.0, 2.6, "ok I think I have it")]


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def write_transcript(path: Path, rows: list[tuple[float, float, str]]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["start_s", "end_s", "text"])
        w.writerows(rows)
    return path


def write_labels(path: Path, rows: list[tuple[float, float, str]]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["start_s", "end_s", "level"])
        w.writerows(rows)
    return path


def test_the_default_lateness_budget_is_the_servers() -> None:
    assert ScoreOptions().lateness_budget_s == ServerConfig().lateness_budget_s


def test_openface_and_transcript_equal_a_live_session(server: RunningServer, engine: NeedEngine,
                                                      tmp_path: Path) -> None:
    """Same engine, same answer: the file scored offline vs the same inputs streamed."""
    transcript = write_transcript(tmp_path / "t.csv", UTTERANCES)
    result = score_input(parse_input(f"{OPENFACE_V1}+{transcript}"), engine)
    inputs = list(merge(openface_gaze(OPENFACE_V1), [m.utterance(*u) for u in UTTERANCES]))
    with server.client() as c:
        out = run_session(c, m.session_config(session_id="score-of"), inputs)
    online = estimates_of(out)
    assert len(online) >= 3
    same(online, result.estimates)
    assert [u.text for u in result.utterances] == [u[2] for u in UTTERANCES]
    transcripts = [o.transcript for o in out if o.HasField("transcript")]
    assert [u.p_help for u in result.utterances] == [t.p_help for t in transcripts]
    assert result.counts["gaze_samples"] == len(read_openface_csv(OPENFACE_V1))


def test_openface2_multi_face_fixture(engine: NeedEngine) -> None:
    result = score_input(parse_input(str(OPENFACE_V2)), engine)
    assert result.estimates and result.utterances == []
    assert result.counts["gaze_samples"] == len(read_openface_csv(OPENFACE_V2))
    assert all(e.language == engine.params.language.neutral for e in result.estimates)


def _folder(tmp_path: Path) -> Path:
    gaze = read_openface_csv(OPENFACE_V1)
    # stretch the 3.3 s clip to 30 s so that there are labels of every kind to score
    step = 30.0 / len(gaze)
    stretched = tuple(dataclasses.replace(g, t_s=i * step) for i, g in enumerate(gaze))
    rec = Recording(
        name="p01", gaze=stretched, utterances=(), robot_speech=(),
        labels=(LabelSpan(0.0, 8.0, "flow"), LabelSpan(8.0, 12.0, "1"), LabelSpan(12.0, 20.0, "3"),
                LabelSpan(24.0, 30.0, "2")),
        duration_s=30.0,
    )
    folder = tmp_path / "p01"
    write_recording_dir(rec, folder)
    write_transcript(folder / "transcript.csv", [(9.0, 10.5, "can you help me please"), (20.5, 21.0, "ok")])
    return folder


def test_recording_folder_scores_against_its_labels(engine: NeedEngine, tmp_path: Path) -> None:
    result = score_input(parse_input(str(_folder(tmp_path))), engine)
    assert result.kind == "folder" and len(result.labels) == 4
    scores = recording_scores(result)
    assert scores is not None
    # recompute from the timeline, tick by tick
    truth, pred = [], []
    for e in result.estimates:
        lv = level_at(result.labels, e.t_s)
        if lv is not None:
            truth.append(lv in NEED_LEVELS)
            pred.append(e.needs_help)
    want = prf(np.array(truth), np.array(pred))
    assert scores["labelled_estimates"] == len(truth) and scores["unlabelled_estimates"] == 4  # 20 <= t < 24
    for k in ("precision", "recall", "f1", "positives", "n"):
        assert scores[k] == want[k]
    pooled = pooled_scores([result, result])
    assert pooled is not None and pooled["f1"] == want["f1"] and pooled["recordings"] == 2


def test_outputs_hold_every_estimate_field(engine: NeedEngine, tmp_path: Path) -> None:
    result = score_input(parse_input(str(_folder(tmp_path))), engine)
    summary = write_recording(result, tmp_path / "out")
    lines = (tmp_path / "out" / "timeline.jsonl").read_text().splitlines()
    assert len(lines) == len(result.estimates)
    first = json.loads(lines[0])
    assert set(first) == {f.name for f in dataclasses.fields(NeedEstimate)} | {"label", "label_needs_help"}
    assert first["p_need"] == result.estimates[0].p_need
    with (tmp_path / "out" / "timeline.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(result.estimates)
    assert float(rows[5]["p_need"]) == result.estimates[5].p_need
    assert {"attribution_language", "label", "label_needs_help", "gaze_direction"} <= set(rows[0])
    png = (tmp_path / "out" / "timeline.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", png[16:24])
    assert width > 1000 and height > 600
    assert summary["scores"] == json.loads((tmp_path / "out" / "summary.json").read_text())["scores"]
    with (tmp_path / "out" / "utterances.csv").open() as f:
        utts = list(csv.DictReader(f))
    assert [u["text"] for u in utts] == ["can you help me please", "ok"]


def test_command_line_skips_bad_recordings(default_bundle_dir: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    transcript = write_transcript(tmp_path / "speech.csv", UTTERANCES)
    labels = write_labels(tmp_path / "labels.csv", [(0.0, 1.5, "flow"), (1.5, 4.0, "3")])
    broken = tmp_path / "broken.csv"
    broken.write_text("frame, timestamp, confidence, success\n1, 0.0, 0.9\n")  # short row
    out = tmp_path / "out"
    code = main(["score", f"{OPENFACE_V1}+{transcript}+{labels}", str(broken), str(tmp_path / "missing.mp4"),
                 "--out", str(out), "--no-plot"])
    assert code == 1
    err = capsys.readouterr().err
    assert "broken" in err and "missing.mp4" in err
    doc = json.loads((out / "summary.json").read_text())
    assert [r["name"] for r in doc["recordings"]] == [OPENFACE_V1.stem]
    assert len(doc["failed"]) == 2
    assert doc["pooled_scores"]["recordings"] == 1
    assert (out / OPENFACE_V1.stem / "timeline.csv").is_file()
    assert main(["score", f"{OPENFACE_V1}+{transcript}", "--out", str(tmp_path / "ok"), "--no-plot"]) == 0


@pytest.mark.slow
def test_parallel_jobs_give_the_same_timelines(default_bundle_dir: Path, tmp_path: Path) -> None:
    transcript = write_transcript(tmp_path / "speech.csv", UTTERANCES)
    args = [f"{OPENFACE_V1}+{transcript}", str(OPENFACE_V2), str(_folder(tmp_path))]
    assert main(["score", *args, "--out", str(tmp_path / "j1"), "--no-plot"]) == 0
    assert main(["score", *args, "--out", str(tmp_path / "j2"), "--no-plot", "-j", "2"]) == 0
    for name in (OPENFACE_V1.stem, OPENFACE_V2.stem, "p01"):
        a = (tmp_path / "j1" / name / "timeline.jsonl").read_text()
        assert a and a == (tmp_path / "j2" / name / "timeline.jsonl").read_text()


def test_input_arguments_and_labels(tmp_path: Path) -> None:
    from helpcue.errors import InputError
    from helpcue.scoring import resolve_inputs

    transcript = write_transcript(tmp_path / "speech.csv", UTTERANCES)
    labels = write_labels(tmp_path / "lab.csv", [(0.0, 1.0, "flow")])
    spec = parse_input(f"{OPENFACE_V1}+{transcript}+{labels}")
    assert (spec.kind, spec.openface, spec.transcript, spec.labels) == ("openface", OPENFACE_V1, transcript, labels)
    video = parse_input(str(DATA / "vision" / "pyfeat_WolfgangLanger_Pexels.mp4"))
    assert video.kind == "video" and video.audio == video.video
    with pytest.raises(InputError, match="two openface"):
        parse_input(f"{OPENFACE_V1}+{OPENFACE_V2}")
    with pytest.raises(InputError, match="expected a video"):
        parse_input(str(transcript))
    specs, bad = resolve_inputs([str(OPENFACE_V1), str(OPENFACE_V1), "nope.csv"], [labels, labels, labels])
    assert [s.name for s in specs] == [OPENFACE_V1.stem, f"{OPENFACE_V1.stem}-2"]
    assert all(s.labels == labels for s in specs) and bad[0][0] == "nope.csv"
    with pytest.raises(InputError, match="--labels"):
        resolve_inputs([str(OPENFACE_V1)], [labels, labels])
    (tmp_path / "labs").mkdir()
    write_labels(tmp_path / "labs" / f"{OPENFACE_V1.stem}.csv", [(0.0, 1.0, "2")])
    specs, _ = resolve_inputs([str(OPENFACE_V1), str(OPENFACE_V2)], [tmp_path / "labs"])
    assert specs[0].labels == tmp_path / "labs" / f"{OPENFACE_V1.stem}.csv" and specs[1].labels is None
