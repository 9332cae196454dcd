"""Audio stream → utterances with originating start/end times and text.

:class:`StreamingTranscriber` chains the stages for one session's microphone:
16-bit PCM chunks (any supported rate, mono or stereo) → :class:`~helpcue.audio.pcm.PcmStream`
(16 kHz float) → :class:`~helpcue.audio.vad.StreamingVad` (closed speech segments) →
a :class:`~helpcue.audio.asr.Recognizer` → :class:`helpcue.inputs.Utterance`. Silence
gives no utterance; a segment the recogniser finds no words in gives none either.

With a streaming backend (vosk, pocketsphinx) and ``partials=True``, audio is fed to
the recogniser while the segment is still open, so :meth:`StreamingTranscriber.partial`
has text before the segment ends and the final text costs little once it does. With
faster-whisper the segment is transcribed when the VAD closes it.

With ``defer_recognition=True`` the transcriber only finds the speech (resampling, VAD,
and a streaming recogniser's ``accept``): :meth:`StreamingTranscriber.feed` returns no
utterance and keeps the closed segments; :meth:`StreamingTranscriber.recognize` then
turns them into utterances (the costly step, a faster-whisper call per segment). The
utterances are the same, in the same order: a server runs the two steps on different
threads, so that finding no speech in a chunk never waits for another stream's
recognition.

Time: a chunk's ``start_s`` is the originating time of its first frame. Chunks that
follow on without a gap (within the VAD's ``max_clock_jitter_ms``) may omit it. A later
start than expected is a gap: the open segment closes at the gap. An earlier one is an
:class:`~helpcue.errors.OrderError` (field ``audio.start_s``).

:func:`transcribe_file` runs the same chain over a file (wav, flac, mp4, ...).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from helpcue.audio.asr import Recognizer, RecognizerStream, check_vocabulary
from helpcue.audio.pcm import TARGET_RATE_HZ, PcmStream, decode_file
from helpcue.audio.recognizers import create_recognizer
from helpcue.audio.vad import SpeechSegment, StreamingVad, VadOptions
from helpcue.errors import InputError, OrderError
from helpcue.inputs import MAX_TEXT_CHARS, Utterance, check_time

__all__ = ["StreamingTranscriber", "transcribe_file"]

logger = logging.getLogger(__name__)

#: transcribe_file feeds the chain this much audio at a time.
_FILE_CHUNK_S = 30.0


class StreamingTranscriber:
    """One audio stream in, :class:`Utterance` s out as their speech ends."""

    def __init__(
        self,
        recognizer: Recognizer,
        *,
        sample_rate_hz: int = TARGET_RATE_HZ,
        channels: int = 1,
        vad_options: VadOptions | None = None,
        vocabulary: Sequence[str] = (),
        partials: bool = True,
        defer_recognition: bool = False,
    ) -> None:
        self.recognizer = recognizer
        self._defer = defer_recognition
        #: Closed segments waiting for :meth:`recognize`, each with its streaming recogniser (if any).
        self._ready: list[tuple[SpeechSegment, RecognizerStream | None]] = []
        self._pcm = PcmStream(sample_rate_hz=sample_rate_hz, channels=channels)
        self._vad = StreamingVad(vad_options)
        self._jitter_s = self._vad.options.max_clock_jitter_ms / 1000.0
        self._vocabulary = check_vocabulary(vocabulary)
        self._partials = partials and recognizer.supports_streaming
        self._run_start_s: float | None = None
        self._stream: RecognizerStream | None = None
        self._stream_start = -1
        self._stream_fed = 0

    # -- input ------------------------------------------------------------------------
    def feed(self, pcm: bytes, start_s: float | None = None) -> list[Utterance]:
        """Add one chunk of 16-bit PCM; return the utterances whose speech it ended."""
        out: list[Utterance] = []
        vad_start = self._advance_clock(start_s, out)
        samples = self._pcm.feed(pcm)
        return out + self._feed_16k(samples, vad_start)

    def feed_samples(self, audio_16k: npt.ArrayLike, start_s: float | None = None) -> list[Utterance]:
        """Add 16 kHz mono float samples (only when built with ``sample_rate_hz=16000``)."""
        if self._pcm.sample_rate_hz != TARGET_RATE_HZ:
            raise InputError("feed_samples needs a transcriber built for 16000 Hz", field="sample_rate_hz")
        out: list[Utterance] = []
        vad_start = self._advance_clock(start_s, out)
        x = np.asarray(audio_16k, dtype=np.float32).reshape(-1)
        self._pcm.frames_in += x.size
        return out + self._feed_16k(x, vad_start)

    def finish(self) -> list[Utterance]:
        """End of stream: close the open segment and return what is left."""
        out = self._close_run()
        self._run_start_s = None
        return out

    @property
    def pending(self) -> bool:
        """Segments are waiting for :meth:`recognize` (``defer_recognition`` only)."""
        return bool(self._ready)

    def recognize(self) -> list[Utterance]:
        """The utterances of the segments closed so far (``defer_recognition``), in order."""
        ready, self._ready = self._ready, []
        out: list[Utterance] = []
        for seg, stream in ready:
            text = stream.finish() if stream is not None else self.recognizer.transcribe(seg.audio,
                                                                                         vocabulary=self._vocabulary)
            out.extend(self._utterance(seg, text))
        return out

    def partial(self) -> str:
        """Text so far of the segment being spoken ("" when silent or not streaming)."""
        return self._stream.partial() if self._stream is not None and self._vad.speech_active else ""

    @property
    def speech_active(self) -> bool:
        """True while the VAD hears an utterance that has not ended yet."""
        return self._vad.speech_active

    @property
    def settled_s(self) -> float | None:
        """The time up to which every utterance heard has been given out: the start of the
        open segment's padded audio while one is open (or of the first segment found and
        not yet recognised), else the end of the audio fed (None: none fed). Audio before
        it needs no second hearing: a resumed session hears again only what comes after
        (docs/server.md, Resume)."""
        vad = self._vad
        if self._run_start_s is None and not vad.samples_seen:
            return None
        if self._ready:
            return float(self._ready[0][0].start_s)
        if vad.speech_active:
            return float(vad.time_of(vad.active_start_index))
        return float(vad.time_of(vad.samples_seen))

    # -- internals --------------------------------------------------------------------
    def _advance_clock(self, start_s: float | None, out: list[Utterance]) -> float | None:
        """Check ``start_s`` against the frames so far; return the VAD start for a new run."""
        if start_s is None:
            if self._run_start_s is None:
                self._run_start_s = self._vad.time_of(self._vad.samples_seen)
                return self._run_start_s
            return None
        t = check_time(start_s, "audio.start_s")
        if self._run_start_s is None:
            self._run_start_s = t
            return t
        expected = self._run_start_s + self._pcm.frames_in / self._pcm.sample_rate_hz
        if t < expected - self._jitter_s:
            raise OrderError(f"chunk starts at {t:.3f} s but audio up to {expected:.3f} s was already received",
                             field="audio.start_s")
        if t > expected + self._jitter_s:
            logger.debug("audio gap %.3f s -> %.3f s", expected, t)
            out.extend(self._close_run())
            self._run_start_s = t
            return t
        return None

    def _close_run(self) -> list[Utterance]:
        out = self._feed_16k(self._pcm.flush(), None)
        out.extend(self._handle(self._vad.flush()))
        self._drop_stream()
        return out

    def _feed_16k(self, x: npt.NDArray[np.float32], vad_start: float | None) -> list[Utterance]:
        out = self._handle(self._vad.feed(x, vad_start))
        if self._partials:
            self._update_stream()
        return out

    def _handle(self, segments: list[SpeechSegment]) -> list[Utterance]:
        out: list[Utterance] = []
        for seg in segments:
            stream: RecognizerStream | None = None
            if self._stream is not None and self._stream_start == seg.start_index:
                stream = self._stream
                end_index = seg.start_index + seg.audio.size
                if self._stream_fed < end_index:
                    stream.accept(seg.audio[max(0, self._stream_fed - seg.start_index):])
                self._drop_stream()
            if self._defer:
                self._ready.append((seg, stream))
                continue
            text = stream.finish() if stream is not None else self.recognizer.transcribe(seg.audio,
                                                                                         vocabulary=self._vocabulary)
            out.extend(self._utterance(seg, text))
        return out

    @staticmethod
    def _utterance(seg: SpeechSegment, text: str) -> list[Utterance]:
        text = " ".join(text.split())[:MAX_TEXT_CHARS]
        logger.debug("segment %.2f-%.2f s: %r", seg.start_s, seg.end_s, text)
        return [Utterance(seg.start_s, seg.end_s, text)] if text else []

    def _update_stream(self) -> None:
        if not self._vad.speech_active:
            self._drop_stream()
            return
        start = self._vad.active_start_index
        if self._stream is None or self._stream_start != start:
            self._stream = self.recognizer.stream(vocabulary=self._vocabulary)
            self._stream_start = start
            self._stream_fed = start
        now = self._vad.samples_seen
        if now > self._stream_fed:
            self._stream.accept(self._vad.audio_between(self._stream_fed, now))
            self._stream_fed = now

    def _drop_stream(self) -> None:
        self._stream = None
        self._stream_start = -1
        self._stream_fed = 0


def transcribe_file(
    path: str | Path,
    *,
    recognizer: Recognizer | None = None,
    vad_options: VadOptions | None = None,
    vocabulary: Sequence[str] = (),
) -> list[Utterance]:
    """Utterances in an audio or video file, times in seconds from the file's start."""
    if Path(path).is_dir():
        raise InputError(f"{path} is a directory, expected an audio or video file", field="path")
    audio = decode_file(path)
    t = StreamingTranscriber(recognizer or create_recognizer(), vad_options=vad_options,
                             vocabulary=vocabulary, partials=False)
    out: list[Utterance] = []
    step = int(_FILE_CHUNK_S * TARGET_RATE_HZ)
    for i in range(0, audio.size, step):
        out.extend(t.feed_samples(audio[i:i + step], 0.0 if i == 0 else None))
    out.extend(t.finish())
    return out
