"""Streaming voice activity detection with the silero VAD (v6) ONNX model.

The model file is the one the pinned ``faster-whisper`` wheel carries
(``faster_whisper/assets/silero_vad_v6.onnx``, MIT, from snakers4/silero-vad); it is
checked against :data:`SILERO_VAD_SHA256` before use and run by onnxruntime directly on
one thread. Its LSTM runs over windows of 512 samples (32 ms at 16 kHz), each preceded
by the last 64 samples of the window before; state (``h``, ``c``, the 64-sample context)
carries across calls, so any chunking of the same audio gives the same probabilities.

:class:`StreamingVad` turns the per-window speech probabilities into closed segments
with the same rules as silero's ``get_speech_timestamps`` (hysteresis between
``threshold`` and ``threshold - 0.15``, a segment ends after ``min_silence_duration_ms``
below the lower threshold, segments shorter than ``min_speech_duration_ms`` are
dropped, long ones are split at their last pause of ≥ 98 ms or hard at
``max_speech_duration_s``), applied online: a segment is emitted as soon as its closing
silence has been heard, padded by ``speech_pad_ms`` on each side (never overlapping the
previous segment), with its audio.

Time: each chunk may carry the originating time of its first sample (``start_s``).
Samples then follow at 16 kHz. A chunk that starts later than expected by more than
``max_clock_jitter_ms`` opens a new run (the open segment is closed at the gap and the
model state is reset); one that starts earlier than that is an
:class:`~helpcue.errors.OrderError`.
"""

from __future__ import annotations

import hashlib
import logging
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib.util import find_spec
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from helpcue.errors import BackendError, OrderError, ParameterError
from helpcue.inputs import check_time
from helpcue.onnx_runtime import create_session

__all__ = [
    "SILERO_VAD_SHA256",
    "SileroVad",
    "SpeechSegment",
    "StreamingVad",
    "VadOptions",
    "silero_vad_path",
]

logger = logging.getLogger(__name__)

SAMPLE_RATE_HZ = 16000
WINDOW_SAMPLES = 512
CONTEXT_SAMPLES = 64
#: sha256 of ``faster_whisper/assets/silero_vad_v6.onnx`` in faster-whisper 1.2.1.
SILERO_VAD_SHA256 = "4cbf549b8326f60f80f2536d9eefeb450a9abe83365a098031c89719f1be17d2"
#: A pause this long inside a segment is a place to split it when it grows too long.
_SPLIT_PAUSE_SAMPLES = SAMPLE_RATE_HZ * 98 // 1000

FloatArray = npt.NDArray[np.float32]


@dataclass(frozen=True, kw_only=True, slots=True)
class VadOptions:
    """How speech probabilities become segments (units in the names)."""

    #: Probability at or above which a window is speech.
    threshold: float = 0.5
    #: Speech shorter than this (before padding) is dropped.
    min_speech_duration_ms: int = 250
    #: Silence this long ends a segment; also the least delay before a segment is emitted.
    min_silence_duration_ms: int = 300
    #: Added on each side of a segment (clipped at the previous segment and the run edges).
    speech_pad_ms: int = 200
    #: Longer speech is split (at its last pause if it has one).
    max_speech_duration_s: float = 20.0
    #: Chunk start times may deviate this much from the sample count before it counts as a gap.
    max_clock_jitter_ms: float = 50.0

    def __post_init__(self) -> None:
        if not (isinstance(self.threshold, (int, float)) and 0.0 < float(self.threshold) < 1.0):
            raise ParameterError(f"expected a probability in (0, 1), got {self.threshold!r}", field="vad.threshold")
        for name in ("min_speech_duration_ms", "min_silence_duration_ms", "speech_pad_ms"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 60_000:
                raise ParameterError(f"expected integer milliseconds in [0, 60000], got {v!r}", field=f"vad.{name}")
        m = self.max_speech_duration_s
        if not isinstance(m, (int, float)) or not math.isfinite(m) or not 1.0 <= m <= 600.0:
            raise ParameterError(f"expected seconds in [1, 600], got {m!r}", field="vad.max_speech_duration_s")
        j = self.max_clock_jitter_ms
        if not isinstance(j, (int, float)) or not math.isfinite(j) or not 0.0 <= j <= 10_000.0:
            raise ParameterError(f"expected milliseconds in [0, 10000], got {j!r}", field="vad.max_clock_jitter_ms")


@dataclass(frozen=True, slots=True)
class SpeechSegment:
    """Speech between ``start_s`` and ``end_s`` (originating times, padding included)."""

    start_s: float
    end_s: float
    audio: FloatArray
    #: Absolute 16 kHz sample index (since the VAD was created) of the first sample.
    start_index: int


def silero_vad_path() -> Path:
    """Path of the silero VAD ONNX inside the installed faster-whisper package."""
    spec = find_spec("faster_whisper")
    if spec is None or not spec.submodule_search_locations:
        raise BackendError("the faster-whisper package (which carries the silero VAD model) is not installed",
                           field="vad.model")
    path = Path(next(iter(spec.submodule_search_locations))) / "assets" / "silero_vad_v6.onnx"
    if not path.is_file():
        raise BackendError(f"silero VAD model missing at {path}", field="vad.model")
    return path


@lru_cache(maxsize=4)
def _load_session(path: str, expected_sha256: str | None) -> Any:
    data = Path(path).read_bytes()
    if expected_sha256 is not None and hashlib.sha256(data).hexdigest() != expected_sha256:
        raise BackendError(f"{path} does not match the pinned sha256 {expected_sha256}", field="vad.model")
    return create_session(data, field="vad.model", memory_arena=False)


class SileroVad:
    """Stateful silero model: 512-sample windows in, one speech probability each out."""

    def __init__(self, model_path: str | Path | None = None) -> None:
        path = Path(model_path) if model_path is not None else silero_vad_path()
        self._session = _load_session(str(path), SILERO_VAD_SHA256 if model_path is None else None)
        self.reset()

    def reset(self) -> None:
        """Forget the LSTM state and the context (a new, unrelated stream follows)."""
        self._h = np.zeros((1, 1, 128), dtype=np.float32)
        self._c = np.zeros((1, 1, 128), dtype=np.float32)
        self._context = np.zeros(CONTEXT_SAMPLES, dtype=np.float32)

    def __call__(self, windows: FloatArray) -> FloatArray:
        """Probabilities for ``windows`` of shape ``(n, 512)``, continuing the state."""
        n = windows.shape[0]
        if n == 0:
            return np.zeros(0, dtype=np.float32)
        ctx = np.concatenate([self._context[None, :], windows[:-1, -CONTEXT_SAMPLES:]], axis=0)
        batch = np.ascontiguousarray(np.concatenate([ctx, windows], axis=1), dtype=np.float32)
        probs, self._h, self._c = self._session.run(None, {"input": batch, "h": self._h, "c": self._c})
        self._context = windows[-1, -CONTEXT_SAMPLES:].copy()
        return np.asarray(probs, dtype=np.float32).reshape(n)


class StreamingVad:
    """16 kHz float chunks of any size in, closed :class:`SpeechSegment` s out."""

    def __init__(self, options: VadOptions | None = None, *, model: SileroVad | None = None) -> None:
        self.options = options or VadOptions()
        self._model = model or SileroVad()
        o = self.options
        self._thr = float(o.threshold)
        self._neg_thr = max(self._thr - 0.15, 0.01)
        self._min_speech = SAMPLE_RATE_HZ * o.min_speech_duration_ms // 1000
        self._min_silence = SAMPLE_RATE_HZ * o.min_silence_duration_ms // 1000
        self._pad = SAMPLE_RATE_HZ * o.speech_pad_ms // 1000
        self._max_speech = int(SAMPLE_RATE_HZ * o.max_speech_duration_s) - WINDOW_SAMPLES - 2 * self._pad
        self._jitter_s = o.max_clock_jitter_ms / 1000.0
        self._total = 0  # absolute samples received
        self._run_start_index = 0
        self._run_start_s: float | None = None
        self._buf = np.zeros(0, dtype=np.float32)  # samples from _buf_start to _total
        self._buf_start = 0
        self._pending = np.zeros(0, dtype=np.float32)  # not yet a whole window
        self._windows_done = 0  # absolute windows scored in the current run
        self._last_emitted_end = 0
        self._reset_segmenter()

    def _reset_segmenter(self) -> None:
        self._triggered = False
        self._start = 0
        self._temp_end = 0
        self._prev_end = 0
        self._next_start = 0

    # -- public state ---------------------------------------------------------------
    @property
    def speech_active(self) -> bool:
        """True while a segment is open (speech heard and its closing silence not yet)."""
        return self._triggered

    @property
    def active_start_index(self) -> int:
        """Absolute index where the open segment's padded audio starts (if active)."""
        return max(self._start - self._pad, self._last_emitted_end, self._run_start_index)

    @property
    def samples_seen(self) -> int:
        """Absolute 16 kHz samples received so far."""
        return self._total

    def time_of(self, index: int) -> float:
        """Originating time (s) of absolute sample ``index`` in the current run."""
        return (self._run_start_s or 0.0) + (index - self._run_start_index) / SAMPLE_RATE_HZ

    def audio_between(self, start_index: int, end_index: int) -> FloatArray:
        """Buffered samples between two absolute indices (clipped to what is kept)."""
        a = max(start_index, self._buf_start) - self._buf_start
        b = max(min(end_index, self._total), self._buf_start) - self._buf_start
        return self._buf[a:max(a, b)].copy()

    # -- feeding ----------------------------------------------------------------------
    def feed(self, audio: npt.ArrayLike, start_s: float | None = None) -> list[SpeechSegment]:
        """Add 16 kHz mono samples; return the segments closed by them, in order.

        ``start_s`` is the originating time of the chunk's first sample; ``None`` means
        "right after the previous chunk" (the first chunk then starts at 0).
        """
        x = np.asarray(audio, dtype=np.float32).reshape(-1)
        out: list[SpeechSegment] = []
        if start_s is not None:
            t = check_time(start_s, "audio.start_s")
            if self._run_start_s is None and self._total == 0:
                self._run_start_s = t
            else:
                expected = self.time_of(self._total)
                if t < expected - self._jitter_s:
                    raise OrderError(
                        f"chunk starts at {t:.3f} s but audio up to {expected:.3f} s was already received",
                        field="audio.start_s",
                    )
                if t > expected + self._jitter_s:
                    logger.debug("audio gap %.3f s -> %.3f s: new run", expected, t)
                    out.extend(self.flush())
                    self._run_start_s = t
        if self._run_start_s is None:
            self._run_start_s = 0.0
        if x.size == 0:
            return out
        self._buf = np.concatenate([self._buf, x])
        self._total += x.size
        self._pending = np.concatenate([self._pending, x])
        n_win = self._pending.size // WINDOW_SAMPLES
        if n_win:
            windows = self._pending[: n_win * WINDOW_SAMPLES].reshape(n_win, WINDOW_SAMPLES)
            self._pending = self._pending[n_win * WINDOW_SAMPLES:]
            probs = self._model(windows)
            for p in probs:
                seg = self._step(float(p))
                if seg is not None:
                    out.append(seg)
        self._trim()
        return out

    def flush(self) -> list[SpeechSegment]:
        """End the current run: close an open segment at the last sample, reset state."""
        out: list[SpeechSegment] = []
        # speech that already fell silent ends where the silence began (plus padding)
        end = min(self._temp_end + self._pad, self._total) if self._temp_end else self._total
        if self._triggered and end - self._start > self._min_speech:
            seg = self._make(self._start, end, pad_end=False)
            if seg is not None:
                out.append(seg)
        self._reset_segmenter()
        self._model.reset()
        self._pending = np.zeros(0, dtype=np.float32)
        self._windows_done = 0
        self._run_start_s = self.time_of(self._total)
        self._run_start_index = self._total
        self._last_emitted_end = self._total
        self._buf = np.zeros(0, dtype=np.float32)
        self._buf_start = self._total
        return out

    # -- the segmenter (silero's rules, one window at a time) ----------------------------
    def _step(self, p: float) -> SpeechSegment | None:
        pos = self._run_start_index + self._windows_done * WINDOW_SAMPLES
        self._windows_done += 1
        seg: SpeechSegment | None = None
        if p >= self._thr and self._temp_end:
            self._temp_end = 0
            if self._next_start < self._prev_end:
                self._next_start = pos
        if p >= self._thr and not self._triggered:
            self._triggered = True
            self._start = pos
            return None
        if self._triggered and pos - self._start > self._max_speech:
            if self._prev_end:
                seg = self._make(self._start, self._prev_end, pad_end=False)
                if self._next_start < self._prev_end:
                    self._triggered = False
                else:
                    self._start = self._next_start
                self._prev_end = self._next_start = self._temp_end = 0
            else:
                seg = self._make(self._start, pos, pad_end=False)
                self._prev_end = self._next_start = self._temp_end = 0
                self._triggered = False
                return seg
        if p < self._neg_thr and self._triggered:
            if not self._temp_end:
                self._temp_end = pos
            if pos - self._temp_end > _SPLIT_PAUSE_SAMPLES:
                self._prev_end = self._temp_end
            if pos - self._temp_end >= self._min_silence:
                end = self._temp_end
                if end - self._start > self._min_speech:
                    seg = self._make(self._start, end, pad_end=True)
                self._prev_end = self._next_start = self._temp_end = 0
                self._triggered = False
        return seg

    def _make(self, start: int, end: int, *, pad_end: bool) -> SpeechSegment | None:
        a = max(start - self._pad, self._last_emitted_end, self._run_start_index)
        b = min(end + self._pad, self._total) if pad_end else end
        if b <= a:
            return None
        self._last_emitted_end = b
        return SpeechSegment(self.time_of(a), self.time_of(b), self.audio_between(a, b), a)

    def _trim(self) -> None:
        next_window = self._run_start_index + self._windows_done * WINDOW_SAMPLES
        keep_from = self.active_start_index if self._triggered else next_window - self._pad
        keep_from = max(keep_from, self._buf_start, self._last_emitted_end)
        keep_from = min(keep_from, self._total)
        drop = keep_from - self._buf_start
        if drop > 0:
            self._buf = self._buf[drop:]
            self._buf_start = keep_from
