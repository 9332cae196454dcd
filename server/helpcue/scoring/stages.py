"""Perception for the batch scorer: video frames → gaze, audio → utterances, run in parallel.

The stages are the server's own: frames go through the same
:class:`~helpcue.vision.pipeline.FaceGazePipeline` (built as the server builds it, one
thread), recorded frames through :class:`helpcue.perception.FrameStage`, audio
chunks through :class:`helpcue.perception.AudioStage` (PCM → VAD → speech
recognition). What differs is scheduling: a decode thread feeds the vision loop
(:mod:`helpcue.scoring.vision_runs`, which can also overlap the two halves of vision),
and the speech stage runs on its own thread while vision runs, so the two cores are busy.

Audio is cut into chunks the way ``helpcue_client.sources`` sends it (``wav_audio`` for
16-bit PCM WAV files: native rate, ``chunk_s`` chunks; ``video_audio`` for anything else:
ffmpeg → 16 kHz mono 16-bit), so a file scored here and the same file streamed to the
server give the same utterances.
"""

from __future__ import annotations

import logging
import re
import shutil
import subprocess
import threading
import time
import wave
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from helpcue.errors import BackendError, HelpcueError, InputError
from helpcue.inputs import GazeSample, Utterance
from helpcue.perception import AudioStage, PerceptionOptions

# video_frames, vision_config and run_vision are read from here by the export step's
# real-input sessions (helpcue_export.real_input, an input of the default bundle's build).
from helpcue.perception.video import video_frames, vision_config
from helpcue.scoring.vision_runs import run_vision
from helpcue.vocabulary import NO_VOCABULARY, VOCABULARY_FILE, Vocabulary, read_vocabulary_file

__all__ = ["AudioChunk", "FolderSpeech", "GazeArrays", "SpeechResult", "audio_chunks", "run_speech", "run_vision",
           "transcribe_folder_audio", "video_frames", "vision_config"]

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class GazeArrays:
    """Gaze samples as columns (the engine's ``push_gaze_arrays`` form)."""

    t_s: FloatArray
    gaze_angle_x: FloatArray
    gaze_angle_y: FloatArray
    confidence: FloatArray
    face: npt.NDArray[np.bool_]

    @classmethod
    def of(cls, samples: Sequence[GazeSample]) -> GazeArrays:
        n = len(samples)
        t, x, y, c = (np.empty(n) for _ in range(4))
        f = np.empty(n, dtype=bool)
        for i, s in enumerate(samples):
            t[i], x[i], y[i], c[i], f[i] = s.t_s, s.gaze_angle_x, s.gaze_angle_y, s.confidence, s.face
        return cls(t, x, y, c, f)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def block(self, a: int, b: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, npt.NDArray[np.bool_]]:
        return self.t_s[a:b], self.gaze_angle_x[a:b], self.gaze_angle_y[a:b], self.confidence[a:b], self.face[a:b]


@dataclass(frozen=True, slots=True)
class AudioChunk:
    """One chunk as a client sends it: capture time of its first frame, format, PCM16 bytes."""

    capture_time_s: float
    sample_rate_hz: int
    channels: int
    pcm16: bytes


@dataclass
class SpeechResult:
    """Utterances per chunk (index-aligned with the chunks), the audio end after each
    chunk, the utterances of the final flush, and the time spent (s)."""

    per_chunk: list[list[Utterance]] = field(default_factory=list)
    ends_s: list[float | None] = field(default_factory=list)
    final: list[Utterance] = field(default_factory=list)
    rejected: list[tuple[int, str]] = field(default_factory=list)
    seconds: float = 0.0


def _wav_chunks(path: Path, chunk_s: float, notes: list[str], start_s: float) -> list[AudioChunk] | None:
    try:
        with wave.open(str(path), "rb") as w:
            if w.getsampwidth() != 2 or w.getnchannels() not in (1, 2) or w.getcomptype() != "NONE":
                return None
            rate, channels, declared = w.getframerate(), w.getnchannels(), w.getnframes()
            data = w.readframes(declared)
    except (wave.Error, EOFError):
        return None
    frames = max(1, int(rate * chunk_s))
    step = frames * 2 * channels
    data = data[: len(data) - len(data) % (2 * channels)]
    got = len(data) // (2 * channels)
    if got < declared:
        notes.append(f"{path.name}: truncated WAV file: read {got / rate:.1f} s of the {declared / rate:.1f} s "
                     "its header declares")
    return [AudioChunk(start_s + i // (2 * channels) / rate, rate, channels, data[i:i + step])
            for i in range(0, len(data), step)]


def _ffmpeg_reason(stderr: bytes, path: Path) -> str:
    """ffmpeg's last error line, without the path it starts with, in plain words."""
    lines = stderr.decode("utf-8", "replace").strip().splitlines()
    reason = lines[-1].strip() if lines else "no audio stream"
    reason = re.sub(r"^\[[^\]]* @ 0x[0-9a-f]+\] ", "", reason)  # "[mov,mp4,... @ 0x55...] "
    if reason.startswith(f"{path}: "):
        reason = reason[len(f"{path}: "):]
    if "does not contain any stream" in reason or "matches no streams" in reason:
        reason = "the file has no audio track"
    return reason


def audio_chunks(path: Path, chunk_s: float, notes: list[str] | None = None, *, start_s: float = 0.0
                 ) -> list[AudioChunk]:
    """The audio of ``path`` as a client would send it (see module docstring), its first
    sample at ``start_s``.

    Raises :class:`InputError` (field = the path) when the file is missing, empty,
    unreadable or has no audio, and :class:`BackendError` when a non-WAV file needs ffmpeg
    and it is missing. A file read only in part (a WAV file shorter than its header says,
    a stream ffmpeg reports errors in) is decoded as far as it goes, with a note appended
    to ``notes``.
    """
    p = Path(path)
    notes = notes if notes is not None else []
    if not p.is_file():
        raise InputError("no such file", field=str(p))
    if p.stat().st_size == 0:
        raise InputError("the file is empty (0 bytes)", field=str(p))
    if p.suffix.lower() in (".wav", ".wave"):
        chunks = _wav_chunks(p, chunk_s, notes, start_s)
        if chunks is not None:
            if not chunks:
                raise InputError("the WAV file has no audio frames", field=str(p))
            return chunks
    exe = shutil.which("ffmpeg")
    if exe is None:
        raise BackendError(f"decoding {p.suffix or 'this file'} needs the ffmpeg program (apt-get install ffmpeg)",
                           field="ffmpeg")
    rate = 16000
    proc = subprocess.run([exe, "-nostdin", "-v", "error", "-i", str(p), "-vn", "-ac", "1", "-ar", str(rate),
                           "-f", "s16le", "-"], capture_output=True, check=False)
    if proc.returncode != 0 or not proc.stdout:
        raise InputError(f"cannot read audio from {p.name}: {_ffmpeg_reason(proc.stderr, p)}", field=str(p))
    if proc.stderr.strip():
        notes.append(f"{p.name}: audio decoded with errors ({len(proc.stdout) / 2 / rate:.1f} s read): "
                     f"{_ffmpeg_reason(proc.stderr, p)}")
    data = proc.stdout[: len(proc.stdout) - len(proc.stdout) % 2]
    step = 2 * int(rate * chunk_s)
    return [AudioChunk(start_s + i / 2 / rate, rate, 1, data[i:i + step]) for i in range(0, len(data), step)]


def run_speech(chunks: Sequence[AudioChunk], stage: AudioStage, *, finish: bool,
               tick: Callable[[int], None] | None = None) -> SpeechResult:
    """Feed ``chunks`` to an :class:`~helpcue.perception.AudioStage` in order.

    A chunk the stage rejects (bad format, time going backwards) is recorded in
    ``rejected`` and skipped, as the server skips it. ``finish``: flush at the end (the
    session's ``End``).
    """
    out = SpeechResult()
    t0 = time.perf_counter()
    for i, c in enumerate(chunks):
        try:
            utts = stage.feed(c.capture_time_s, c.sample_rate_hz, c.channels, c.pcm16)
            out.per_chunk.append(list(utts))
            out.ends_s.append(stage.audio_end_s)
        except BackendError:
            raise
        except HelpcueError as exc:
            out.per_chunk.append([])
            out.ends_s.append(None)
            out.rejected.append((i, str(exc)))
        if tick is not None:
            tick(1)
    if finish:
        out.final = list(stage.finish())
    out.seconds = time.perf_counter() - t0
    return out


@dataclass(frozen=True, slots=True)
class FolderSpeech:
    """A recording folder's audio as the server hears it: the file, the utterances the
    server's VAD + speech recognition give for it (in order), and warnings (a file read
    only in part, chunks the stage rejected)."""

    path: Path
    utterances: tuple[Utterance, ...]
    warnings: tuple[str, ...]


def transcribe_folder_audio(folder: Path, perception: PerceptionOptions | None = None, *,
                            vocabulary: Vocabulary = NO_VOCABULARY, chunk_s: float = 0.1) -> FolderSpeech | None:
    """The utterances of a recording folder's audio file (``speech.wav``, ...;
    :mod:`helpcue.recordings.folder_audio`), or None when the folder has none.

    The audio goes through the server's :class:`~helpcue.perception.AudioStage`
    (``perception``: its :class:`~helpcue.perception.PerceptionOptions`, default the
    server's) in ``chunk_s`` chunks from ``recording.json``'s ``audio_start_s``, exactly as
    ``helpcue score`` feeds it, with the folder's own ``vocabulary.txt`` (if any) and then
    ``vocabulary`` (the bundle's) as the task vocabulary, so training on these utterances
    trains on what the server hears. Raises :class:`InputError` for an unreadable or
    empty file or a bad vocabulary file.
    """
    from helpcue.recordings.folder_audio import find_folder_audio

    audio = find_folder_audio(Path(folder))
    if audio is None:
        return None
    own = Path(folder) / VOCABULARY_FILE
    words = read_vocabulary_file(own).merged(vocabulary) if own.is_file() else vocabulary
    notes: list[str] = []
    chunks = audio_chunks(audio.path, chunk_s, notes, start_s=audio.start_s)
    speech = run_speech(chunks, AudioStage(perception or PerceptionOptions(), words), finish=True)
    utterances = tuple(u for per in speech.per_chunk for u in per) + tuple(speech.final)
    return FolderSpeech(audio.path, utterances, (*notes, *(f"audio chunk {i}: {e}" for i, e in speech.rejected)))


class Background:
    """Run ``fn()`` on a thread; :meth:`result` joins and returns (or raises) its outcome."""

    def __init__(self, fn: Callable[[], Any], name: str) -> None:
        self._result: Any = None
        self._error: BaseException | None = None

        def run() -> None:
            try:
                self._result = fn()
            except BaseException as exc:
                self._error = exc

        self._thread = threading.Thread(target=run, name=name, daemon=True)
        self._thread.start()

    def result(self) -> Any:
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._result
