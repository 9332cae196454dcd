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
