"""A recording folder's audio: which file it is and where it starts on the recording's clock.

A recording folder (``docs/recordings.md``) may hold the user's audio as ``speech.wav``
(or ``speech.flac``, ``speech.mp3``, ``speech.ogg``, ``speech.opus``, ``speech.m4a``; at
most one of them). Its first sample is at ``recording.json``'s ``audio_start_s`` (default
0) on the clock of ``gaze.csv``. Scoring and training run it through the server's own
voice activity detection and speech recognition
(:func:`helpcue.scoring.stages.transcribe_folder_audio`); this module only finds it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from helpcue.errors import InputError
from helpcue.inputs import MAX_TIME_S
from helpcue.recordings.folders import META_FILE, read_recording_meta

__all__ = ["SPEECH_FILES", "FolderAudio", "find_folder_audio"]

#: The names a recording folder's audio may have, in the order they are looked for.
SPEECH_FILES: tuple[str, ...] = ("speech.wav", "speech.flac", "speech.mp3", "speech.ogg", "speech.opus", "speech.m4a")


@dataclass(frozen=True, slots=True)
class FolderAudio:
    """The audio file of a recording folder and the time (s) of its first sample."""

    path: Path
    start_s: float = 0.0


def find_folder_audio(folder: Path) -> FolderAudio | None:
    """The folder's audio file (None when it has none).

    Raises :class:`InputError` when it holds two of :data:`SPEECH_FILES`, or when
    ``recording.json``'s ``audio_start_s`` is not a number of seconds in [0, 7 days].
    """
    found = [folder / n for n in SPEECH_FILES if (folder / n).is_file()]
    if not found:
        return None
    if len(found) > 1:
        raise InputError(f"two audio files: {found[0].name} and {found[1].name}; keep one", field=str(folder))
    start = read_recording_meta(folder).get("audio_start_s", 0.0)
    if isinstance(start, bool) or not isinstance(start, (int, float)) or not (
            math.isfinite(start) and 0.0 <= start <= MAX_TIME_S):
        raise InputError(f"expected seconds in [0, {MAX_TIME_S:.0f}], got {start!r}",
                         field=f"{folder / META_FILE}:audio_start_s")
    return FolderAudio(found[0], float(start))
