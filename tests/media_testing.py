"""Test media: the sample face video with speech spoken by espeak-ng mixed in at given times."""

from __future__ import annotations

import subprocess
from collections.abc import Sequence
from pathlib import Path

from server_testing import VIDEO


def _run(cmd: list[str]) -> None:
    subprocess.run(cmd, check=True, capture_output=True)


def speech_media(folder: Path, speech: Sequence[tuple[float, str]], *, length_s: float = 19.5) -> dict[str, Path]:
    """``speech.wav`` (16 kHz mono, each text spoken from its time on) and ``clip.mp4`` (the
    sample video with that speech as its sound track), in ``folder``."""
    parts = []
    for i, (_t, text) in enumerate(speech):
        _run(["espeak-ng", "-w", str(folder / f"s{i}.wav"), text])
        parts.append(folder / f"s{i}.wav")
    delays = "".join(f"[{i}]aresample=16000,adelay={int(t * 1000)}[a{i}];" for i, (t, _s) in enumerate(speech))
    mix = "".join(f"[a{i}]" for i in range(len(speech)))
    _run(["ffmpeg", "-y", "-v", "error", *[a for p in parts for a in ("-i", str(p))],
          "-f", "lavfi", "-i", "anullsrc=r=16000:cl=mono", "-filter_complex",
          f"{delays}[{len(speech)}]{mix}amix=inputs={len(speech) + 1}:normalize=0,atrim=0:{length_s:g}",
          "-ar", "16000", "-ac", "1", "-c:a", "pcm_s16le", str(folder / "speech.wav")])
    _run(["ffmpeg", "-y", "-v", "error", "-i", str(VIDEO), "-i", str(folder / "speech.wav"), "-map", "0:v", "-map",
          "1:a", "-c:v", "copy", "-c:a", "aac", "-shortest", str(folder / "clip.mp4")])
    return {"wav": folder / "speech.wav", "clip": folder / "clip.mp4"}
