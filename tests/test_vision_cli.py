"""``helpcue gaze`` end to end, and the export step's idempotency."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from helpcue.bundle import file_sha256
from helpcue_export.mediapipe_models import ensure_perception_models

DATA = Path(__file__).parent / "data" / "vision"
KEYS = {"t", "face", "confidence", "gaze_angle_x", "gaze_angle_y", "pose_Rx", "pose_Ry", "pose_Rz", "direction"}


def _gaze(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "helpcue.cli", "gaze", str(path)], capture_output=True, text=True,
                          timeout=300, check=False)


def test_export_is_idempotent() -> None:
    out = ensure_perception_models()
    manifest = json.loads((out / "manifest.json").read_text())
    before = {f: (out / f).stat().st_mtime_ns for f in manifest["outputs"]}
    assert ensure_perception_models() == out
    for f, sha in manifest["outputs"].items():
        assert (out / f).stat().st_mtime_ns == before[f]
        assert file_sha256(out / f) == sha


def test_gaze_command_on_images() -> None:
    ensure_perception_models()
    face = _gaze(DATA / "pexels_frame144.png")
    assert face.returncode == 0, face.stderr
    (line,) = [json.loads(x) for x in face.stdout.splitlines()]
    assert set(line) == KEYS
    assert line["face"] and line["direction"] == "Right" and line["t"] == 0.0
    empty = _gaze(DATA / "pexels_background_noface.png")
    assert empty.returncode == 0, empty.stderr
    (line,) = [json.loads(x) for x in empty.stdout.splitlines()]
    assert not line["face"] and line["direction"] == "None"


def test_gaze_command_rejects_a_non_media_file(tmp_path: Path) -> None:
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    r = _gaze(bad)
    assert r.returncode == 2
    assert "path:" in r.stderr and r.stdout == ""


def test_gaze_command_path_errors(tmp_path: Path) -> None:
    ensure_perception_models()
    r = _gaze(tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    assert f"path: {tmp_path} is a directory" in r.stderr and "Traceback" not in r.stderr
    audio_only = tmp_path / "audioonly.mp4"
    subprocess.run(["ffmpeg", "-nostdin", "-loglevel", "error", "-f", "lavfi", "-i", "sine=frequency=440:duration=1",
                    "-c:a", "aac", str(audio_only)], check=True)
    r = _gaze(audio_only)
    assert r.returncode == 2 and r.stdout == ""
    assert "path: audioonly.mp4 has no video stream (only audio)" in r.stderr


def test_transcribe_command_rejects_a_directory(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "helpcue.cli", "transcribe", str(tmp_path)], capture_output=True,
                       text=True, timeout=300, check=False)
    assert r.returncode == 2 and r.stdout == ""
    assert f"path: {tmp_path} is a directory" in r.stderr and "Traceback" not in r.stderr


def test_gaze_overlay_dir_errors_name_the_option(tmp_path: Path) -> None:
    ensure_perception_models()
    a_file = tmp_path / "overlays"
    a_file.write_text("not a folder")
    for target in (a_file, a_file / "sub"):
        r = subprocess.run([sys.executable, "-m", "helpcue.cli", "gaze", str(DATA / "pexels_frame144.png"),
                            "--overlay-dir", str(target)], capture_output=True, text=True, timeout=300, check=False)
        assert r.returncode == 2 and r.stdout == ""
        assert "error: --overlay-dir:" in r.stderr and "Traceback" not in r.stderr
    made = tmp_path / "new" / "overlays"
    r = subprocess.run([sys.executable, "-m", "helpcue.cli", "gaze", str(DATA / "pexels_frame144.png"),
                        "--overlay-dir", str(made)], capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    assert [p.name for p in made.iterdir()] == ["frame_000000.png"]


def test_gaze_command_reads_a_jpeg_with_bytes_after_its_end(tmp_path: Path) -> None:
    ensure_perception_models()
    padded = tmp_path / "padded.jpg"
    padded.write_bytes((DATA / "pyfeat_single_face.jpg").read_bytes() + bytes(200))
    r = _gaze(padded)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == json.loads(_gaze(DATA / "pyfeat_single_face.jpg").stdout)
