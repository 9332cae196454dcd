"""Results do not depend on the CPUs a process may use (helpcue.threads).

Each check runs the same command in two subprocesses: one pinned to a single core with
``taskset -c 0``, one free to use every core and with the thread variables of the
numeric libraries set to 2 (helpcue must override them), and compares the outputs byte
for byte: transcripts of a real speech clip, and a whole scored recording (video
through vision, speech through VAD and ASR, the text model and the fusion).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
HELPCUE = [sys.executable, "-m", "helpcue.cli"]
HOSTILE_ENV = {"OMP_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "2", "MKL_NUM_THREADS": "2"}

pytestmark = [
    pytest.mark.skipif(shutil.which("taskset") is None, reason="taskset (util-linux) is not installed"),
    pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2,
                       reason="this process may use one CPU only, so pinned and unpinned are the same"),
]


def _run(args: list[str], *, pinned: bool, cwd: Path) -> str:
    env = dict(os.environ)
    if not pinned:
        env.update(HOSTILE_ENV)
    prefix = ["taskset", "-c", "0"] if pinned else []
    done = subprocess.run(prefix + args, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_subprocess_sees_more_than_one_cpu(tmp_path: Path) -> None:
    code = "import os, helpcue; print(len(os.sched_getaffinity(0)), os.environ['OPENBLAS_NUM_THREADS'])"
    unpinned = _run([sys.executable, "-c", code], pinned=False, cwd=tmp_path).split()
    pinned = _run([sys.executable, "-c", code], pinned=True, cwd=tmp_path).split()
    assert int(unpinned[0]) >= 2 and pinned[0] == "1"
    assert unpinned[1] == pinned[1] == "1"  # helpcue overrides the hostile 2


def test_transcripts_pinned_and_unpinned(tmp_path: Path) -> None:
    clip = str(DATA / "speech" / "whisper_jfk.flac")
    pinned = _run([*HELPCUE, "transcribe", clip], pinned=True, cwd=tmp_path)
    unpinned = _run([*HELPCUE, "transcribe", clip], pinned=False, cwd=tmp_path)
    assert pinned.count("\n") == 4
    assert pinned == unpinned


def test_scored_recording_pinned_and_unpinned(tmp_path: Path) -> None:
    """Video frames, speech and the need estimates they give, identical byte for byte."""
    subprocess.run(["ffmpeg", "-nostdin", "-loglevel", "error", "-i", str(DATA / "speech" / "whisper_jfk.flac"),
                    "-ac", "1", "-ar", "16000", str(tmp_path / "speech.wav")], check=True)
    subprocess.run(["ffmpeg", "-nostdin", "-loglevel", "error", "-i",
                    str(DATA / "vision" / "pyfeat_WolfgangLanger_Pexels.mp4"), "-t", "11", "-an",
                    "-c:v", "libx264", str(tmp_path / "clip.mp4")], check=True)
    outs = {}
    for pinned in (True, False):
        out = tmp_path / f"out-{pinned}"
        _run([*HELPCUE, "score", "clip.mp4+speech.wav", "--out", str(out), "--no-plot", "--no-progress",
              "--max-fps", "0"], pinned=pinned, cwd=tmp_path)
        outs[pinned] = {name: (out / "clip" / name).read_bytes()
                        for name in ("timeline.csv", "timeline.jsonl", "utterances.csv")}
    assert outs[True]["utterances.csv"].count(b"\n") == 5  # header + 4 utterances
    assert outs[True]["timeline.csv"].count(b"\n") >= 11
    for name in outs[True]:
        assert outs[True][name] == outs[False][name], name
