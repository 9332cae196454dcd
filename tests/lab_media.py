"""Media the lab-input tests write at test time: speech from espeak-ng placed at given
times in a 16 kHz mono WAV, and OpenFace CSVs of a chosen length from the vendored file."""

from __future__ import annotations

import csv
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parent / "data"
OPENFACE_V1 = DATA / "openface" / "pyfeat_OpenFace_Test_v1format.csv"

needs_speech_tools = pytest.mark.skipif(
    shutil.which("espeak-ng") is None or shutil.which("ffmpeg") is None,
    reason="needs espeak-ng and ffmpeg (apt-get install espeak-ng ffmpeg; scripts/setup installs them)",
)


def _run(cmd: list[str]) -> None:
    subprocess.run(cmd, check=True, capture_output=True)


def speech_wav(path: Path, speech: Sequence[tuple[float, str]], length_s: float) -> Path:
    """``speech`` = (start s, text) rendered by espeak-ng, mixed into ``length_s`` seconds of
    16 kHz mono 16-bit PCM (silence elsewhere)."""
    parts = []
    for i, (_t, text) in enumerate(speech):
        part = path.with_name(f"{path.stem}-{i}.wav")
        _run(["espeak-ng", "-w", str(part), text])
        parts.append(part)
    delays = "".join(f"[{i}]aresample=16000,adelay={int(t * 1000)}[a{i}];" for i, (t, _s) in enumerate(speech))
    mix = "".join(f"[a{i}]" for i in range(len(speech)))
    _run(["ffmpeg", "-y", "-v", "error", *[a for p in parts for a in ("-i", str(p))],
          "-f", "lavfi", "-i", "anullsrc=r=16000:cl=mono", "-filter_complex",
          f"{delays}[{len(speech)}]{mix}amix=inputs={len(speech) + 1}:normalize=0,atrim=0:{length_s}",
          "-ar", "16000", "-ac", "1", "-c:a", "pcm_s16le", str(path)])
    return path


def openface_over(path: Path, length_s: float) -> Path:
    """The vendored OpenFace 1.x file (100 real rows) with its rows spread evenly over
    ``[0, length_s)`` (timestamps ``i * length_s / 100``)."""
    with OPENFACE_V1.open(newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    col = [h.strip() for h in header].index("timestamp")
    step = length_s / len(body)
    with path.open("w", newline="") as f:
        csv.writer(f).writerows([header, *([*r[:col], repr(i * step), *r[col + 1:]] for i, r in enumerate(body))])
    return path
