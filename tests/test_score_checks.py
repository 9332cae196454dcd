"""helpcue score on inputs and arguments that are wrong or incomplete: unreadable and
truncated files, no tracked face, bad options (one usage error before any recording),
labels that do not fit, undefined scores, and how failures are named."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import wave
from pathlib import Path
from typing import Any

import pytest
from helpcue.cli import main
from server_testing import OPENFACE_V1, VIDEO

DATA = Path(__file__).resolve().parent / "data"
SPEECH_WAV = DATA / "speech" / "arctic_a0024.wav"
needs_ffmpeg = pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="needs ffmpeg (apt-get install ffmpeg)")


def _summary(out: Path, name: str) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((out / name / "summary.json").read_text())
    return doc


def _openface_rows() -> tuple[list[str], list[list[str]]]:
    with OPENFACE_V1.open(newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def _write_csv(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    with path.open("w", newline="") as f:
        csv.writer(f).writerows([header, *rows])
    return path


def _stretched(path: Path, step_s: float) -> Path:
    """The OpenFace fixture (0.1 s) with its rows ``step_s`` apart, for several estimates."""
    header, rows = _openface_rows()
    col = [h.strip() for h in header].index("timestamp")
    return _write_csv(path, header, [[*r[:col], f" {i * step_s:.3f}", *r[col + 1:]] for i, r in enumerate(rows)])


def _labels(path: Path, rows: list[tuple[float, float, str]]) -> Path:
    return _write_csv(path, ["start_s", "end_s", "level"], [[str(a), str(b), lv] for a, b, lv in rows])


# ---------------------------------------------------------------------------- unreadable and truncated files


def test_an_explicit_empty_audio_file_fails_its_recording(default_bundle_dir: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty.wav"
    empty.write_bytes(b"")
    out = tmp_path / "out"
    code = main(["score", f"{VIDEO}+{empty}", f"{OPENFACE_V1}+{empty}", "--out", str(out), "--no-plot"])
    assert code == 1
    err = capsys.readouterr().err
    assert f"helpcue score: {VIDEO.stem}: error: {empty}: the file is empty (0 bytes)" in err
    assert f"helpcue score: {OPENFACE_V1.stem}: error: {empty}: the file is empty (0 bytes)" in err
    doc = json.loads((out / "summary.json").read_text())
    assert doc["recordings"] == [] and [f["name"] for f in doc["failed"]] == [VIDEO.stem, OPENFACE_V1.stem]
    assert all("empty (0 bytes)" in f["error"] for f in doc["failed"])


def test_a_truncated_wav_file_is_scored_with_a_warning(default_bundle_dir: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    with wave.open(str(SPEECH_WAV), "rb") as w:
        rate, declared, width = w.getframerate(), w.getnframes(), w.getsampwidth() * w.getnchannels()
    data = SPEECH_WAV.read_bytes()
    kept = declared // 3
    cut = tmp_path / "cut.wav"
    cut.write_bytes(data[: len(data) - (declared - kept) * width])  # the header still declares every frame
    out = tmp_path / "out"
    gaze = _stretched(tmp_path / "gaze.csv", 0.04)  # 100 rows over 3.96 s, the length of the intact file
    assert main(["score", f"{gaze}+{cut}", "--out", str(out), "--no-plot"]) == 0
    want = f"cut.wav: truncated WAV file: read {kept / rate:.1f} s of the {declared / rate:.1f} s its header declares"
    shorter = ("streams differ in length: audio ends at 1.3 s, gaze at 4.0 s (2.6 s later, tolerance 1 s): nothing "
               "is heard after 1.3 s")
    assert _summary(out, "gaze")["warnings"] == [want, shorter]
    assert f"  warning: {want}" in capsys.readouterr().out
    # the intact file: no warning
    assert main(["score", f"{gaze}+{SPEECH_WAV}", "--out", str(tmp_path / "ok"), "--no-plot"]) == 0
    assert _summary(tmp_path / "ok", "gaze")["warnings"] == []


@needs_ffmpeg
def test_a_truncated_video_is_scored_with_a_warning(default_bundle_dir: Path, tmp_path: Path) -> None:
    import cv2

    cap = cv2.VideoCapture(str(VIDEO))
    declared, fps = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), cap.get(cv2.CAP_PROP_FPS)
    cap.release()
    data = VIDEO.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) * 12 // 100])
    cap = cv2.VideoCapture(str(cut))
    decoded = 0
    while cap.read()[0]:
        decoded += 1
    cap.release()
    assert 0 < decoded < declared // 2
    out = tmp_path / "out"
    assert main(["score", str(cut), "--out", str(out), "--no-plot", "--max-fps", "2"]) == 0
    warnings = _summary(out, "cut")["warnings"]
    assert f"cut.mp4: video decoded only in part: {decoded} of {declared} frames, " \
           f"{decoded / fps:.1f} s of {declared / fps:.1f} s (truncated or damaged file?)" in warnings
    assert any(w.startswith("cut.mp4: audio decoded with errors") for w in warnings)


@needs_ffmpeg
def test_a_complete_variable_rate_matroska_file_gets_no_truncation_warning(tmp_path: Path) -> None:
    """Matroska only estimates its frame count (duration x average rate): a complete
    variable-rate file decodes fewer frames than that, but they reach its end."""
    from helpcue.perception.video import video_frames

    mkv = tmp_path / "vfr.mkv"
    subprocess.run(["ffmpeg", "-v", "error", "-y", "-i", str(DATA / "vision" / "pyfeat_vfr_320x180.mp4"), "-c", "copy",
                    str(mkv)], check=True)
    notes: list[str] = []
    assert sum(1 for _ in video_frames(mkv, 15.0, notes)) > 0
    assert notes == []


@needs_ffmpeg
def test_a_video_without_a_sound_track_is_scored_without_speech(default_bundle_dir: Path, tmp_path: Path) -> None:
    silent = tmp_path / "silent.mp4"
    subprocess.run(["ffmpeg", "-y", "-v", "error", "-i", str(VIDEO), "-an", "-c:v", "copy", "-t", "3", str(silent)],
                   check=True, capture_output=True)
    out = tmp_path / "out"
    assert main(["score", str(silent), "--out", str(out), "--no-plot", "--max-fps", "2"]) == 0
    summary = _summary(out, "silent")
    assert summary["warnings"] == ["no speech scored: cannot read audio from silent.mp4: the file has no audio track"]
    assert summary["counts"]["frames"] > 0 and summary["estimates"] > 0


def test_openface_without_a_tracked_face_warns(default_bundle_dir: Path, tmp_path: Path) -> None:
    header, rows = _openface_rows()
    col = [h.strip() for h in header].index("success")
    lost = _write_csv(tmp_path / "lost.csv", header, [[*r[:col], " 0", *r[col + 1:]] for r in rows])
    bare = _write_csv(tmp_path / "bare.csv", header, [])
    out = tmp_path / "out"
    assert main(["score", str(lost), str(bare), str(OPENFACE_V1), "--out", str(out), "--no-plot"]) == 0
    lost_s, bare_s, good_s = (_summary(out, n) for n in ("lost", "bare", OPENFACE_V1.stem))
    assert lost_s["counts"]["frames"] == len(rows) and lost_s["counts"]["frames_with_face"] == 0
    assert lost_s["warnings"] == [f"no frame with a tracked face in {len(rows)} frames: gaze is scored as absent"]
    assert bare_s["counts"]["frames"] == 0
    assert bare_s["warnings"] == ["no frame with a tracked face (the file has no rows)"]
    tracked = sum(r[col].strip() == "1" for r in rows)
    assert good_s["counts"]["frames_with_face"] == tracked > 0 and good_s["warnings"] == []


# ---------------------------------------------------------------------------- arguments


@pytest.mark.parametrize(("args", "flag"), [
    (["--fx", "-5"], "--fx"),
    (["--cy", "0"], "--cy"),
    (["--vision-models-dir", "{tmp}/none"], "--vision-models-dir"),
    (["--asr-backend", "vosk"], "--asr-model-dir"),
    (["--asr-model-dir", "{tmp}/none"], "--asr-model-dir"),
    (["--asr-backend", "pocketsphinx", "--asr-model-dir", "{tmp}"], "--asr-model-dir"),
    (["--max-fps", "-1"], "--max-fps"),
    (["--lateness-budget", "99"], "--lateness-budget"),
    (["--models-dir", "{tmp}/none"], "--models-dir"),
    (["--bundle", "default:99"], "--bundle"),
    (["--bundle", "default:x"], "--bundle"),
    (["-j", "0"], "--jobs"),
])
def test_bad_options_are_one_usage_error_before_any_recording(default_bundle_dir: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str], args: list[str],
                                                              flag: str) -> None:
    out = tmp_path / "out"
    argv = ["score", str(OPENFACE_V1), str(VIDEO), "--out", str(out), "--no-plot",
            *[a.format(tmp=tmp_path) for a in args]]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"helpcue score: error: {flag}: ") and len(err.splitlines()) == 1
    assert "camera." not in err and "asr." not in err and "score." not in err
    assert not out.exists()


def test_an_unknown_asr_backend_is_an_argparse_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["score", str(OPENFACE_V1), "--out", str(tmp_path / "out"), "--asr-backend", "bogus"])
    assert exc.value.code == 2
    assert "--asr-backend: invalid choice: 'bogus'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_out_must_be_a_folder(default_bundle_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    file = tmp_path / "results"
    file.write_text("")
    assert main(["score", str(OPENFACE_V1), "--out", str(file), "--no-plot"]) == 2
    assert f"helpcue score: error: --out: {file} exists and is not a folder" in capsys.readouterr().err
    assert main(["score", str(OPENFACE_V1), "--out", str(file / "sub"), "--no-plot"]) == 2
    assert "helpcue score: error: --out: cannot create" in capsys.readouterr().err


def test_help_shows_the_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["score", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for want in ("default: 15)", "default: 0.5, the server's)", "default: faster_whisper)", "default: 1)"):
        assert want in text


def test_bad_arguments_are_reported_under_the_recording_name(default_bundle_dir: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "p09.mp4"
    two = f"{OPENFACE_V1}+{OPENFACE_V1}"
    out = tmp_path / "out"
    assert main(["score", str(missing), two, "--out", str(out), "--no-plot"]) == 1
    err = capsys.readouterr().err
    assert f"helpcue score: p09: error: {missing}: no such file or folder" in err
    assert f"helpcue score: {OPENFACE_V1.stem}: error: {two}: two openface files in one input" in err
    failed = json.loads((out / "summary.json").read_text())["failed"]
    assert [(f["name"], f["inputs"]) for f in failed] == [("p09", {"argument": str(missing)}),
                                                           (OPENFACE_V1.stem, {"argument": two})]


def test_an_openface_csv_without_its_timestamp_column_names_it(default_bundle_dir: Path, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    header, rows = _openface_rows()
    col = [h.strip() for h in header].index("timestamp")
    cut = _write_csv(tmp_path / "nots.csv", header[:col] + header[col + 1:], [r[:col] + r[col + 1:] for r in rows])
    assert main(["score", str(cut), "--out", str(tmp_path / "out"), "--no-plot"]) == 1
    assert f"{cut}:1:timestamp: missing column 'timestamp' (an image sequence without it needs its frame rate" \
        in capsys.readouterr().err


# ---------------------------------------------------------------------------- labels and scores


def test_labels_that_do_not_fit_the_recording_warn(default_bundle_dir: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    late = _labels(tmp_path / "late.csv", [(1000.0, 1100.0, "3")])
    (tmp_path / "labs").mkdir()
    out = tmp_path / "out"
    assert main(["score", f"{OPENFACE_V1}+{late}", "--out", str(out), "--no-plot"]) == 0
    warnings = _summary(out, OPENFACE_V1.stem)["warnings"]
    duration = _summary(out, OPENFACE_V1.stem)["duration_s"]
    assert warnings == [f"labels: 1 of 1 span(s) start after the end of the recording ({duration:.1f} s), "
                        "the first [1000, 1100)", "labels: no estimate falls in a labelled span; nothing is scored"]
    assert main(["score", str(OPENFACE_V1), "--labels", str(tmp_path / "labs"), "--out", str(tmp_path / "o2"),
                 "--no-plot"]) == 0
    want = f"no labels: {tmp_path / 'labs' / OPENFACE_V1.stem}.csv does not exist; scored unlabelled"
    assert _summary(tmp_path / "o2", OPENFACE_V1.stem)["warnings"] == [want]
    assert f"  warning: {want}" in capsys.readouterr().out


def test_undefined_scores_are_null_and_n_a(default_bundle_dir: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    flow = _labels(tmp_path / "flow.csv", [(0.0, 60.0, "flow")])
    out = tmp_path / "out"
    assert main(["score", f"{OPENFACE_V1}+{flow}", "--out", str(out), "--no-plot"]) == 0
    scores = _summary(out, OPENFACE_V1.stem)["scores"]
    assert scores["positives"] == 0 and scores["recall"] is None and scores["f1"] is None
    printed = capsys.readouterr().out
    assert "F1 n/a" in printed and "recall n/a, F1 n/a" in printed
    pooled = json.loads((out / "summary.json").read_text())["pooled_scores"]
    assert pooled["f1"] is None and pooled["mean_recording_f1"] is None
    # prf_defined: the same counts as prf, None only where a ratio is 0/0
    from helpcue.scoring.metrics import prf_defined

    assert prf_defined([True, False], [True, True]) == {"precision": 0.5, "recall": 1.0, "f1": 2 / 3,
                                                        "positives": 1, "n": 2}
    assert prf_defined([True, False], [False, False])["precision"] is None
    assert prf_defined([False, False], [True, False]) == {"precision": 0.0, "recall": None, "f1": None,
                                                          "positives": 0, "n": 2}
    assert prf_defined([True, False], [False, True])["f1"] == 0.0


def test_timeline_csv_and_jsonl_carry_the_same_label_fields(default_bundle_dir: Path, tmp_path: Path) -> None:
    gaze = _stretched(tmp_path / "long.csv", 0.06)  # 6 s
    labels = _labels(tmp_path / "lab.csv", [(0.0, 2.0, "3"), (2.0, 3.0, "flow")])
    out = tmp_path / "out"
    assert main(["score", f"{gaze}+{labels}", "--out", str(out), "--no-plot"]) == 0
    with (out / "long" / "timeline.csv").open() as f:
        rows = list(csv.DictReader(f))
    lines = [json.loads(x) for x in (out / "long" / "timeline.jsonl").read_text().splitlines()]
    assert len(rows) == len(lines) > 4
    assert {line["label"] for line in lines} == {"3", "flow", None}
    for row, line in zip(rows, lines, strict=True):
        assert (row["label"] or None) == line["label"]
        assert (None if row["label_needs_help"] == "" else bool(int(row["label_needs_help"]))) \
            == line["label_needs_help"]
    assert lines[0]["label"] == "3" and lines[0]["label_needs_help"] is True
