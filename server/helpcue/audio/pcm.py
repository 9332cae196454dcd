"""Raw audio in: 16-bit PCM bytes, resampling to 16 kHz, and file decoding.

Everything downstream (voice activity detection, speech recognition) works on mono
``float32`` samples in [-1, 1] at :data:`TARGET_RATE_HZ` (16 kHz). This module gets
audio there:

* :func:`pcm16_to_float` checks and converts little-endian signed 16-bit PCM bytes
  (interleaved when stereo) and mixes stereo down to mono.
* :class:`Resampler` is a streaming rational resampler (polyphase Kaiser-windowed sinc,
  numpy only). Output sample ``n`` sits exactly at input time ``n / out_rate_hz``, so
  chunk boundaries never shift time; outputs lag their inputs by half the filter
  (< 1.5 ms) until :meth:`Resampler.flush`.
* :class:`PcmStream` chains the two for a stream of chunks of any size.
* :func:`decode_file` reads a whole file: 16-bit PCM WAV with the standard library, any
  other format (FLAC, MP4/M4A, MP3, float WAV, ...) through the ``ffmpeg`` program.

Supported sample rates are the common ones in :data:`SUPPORTED_SAMPLE_RATES_HZ`; any
other rate is an :class:`~helpcue.errors.InputError` naming ``sample_rate_hz``.
"""

from __future__ import annotations

import logging
import math
import shutil
import subprocess
import wave
from functools import lru_cache
from pathlib import Path

import numpy as np
import numpy.typing as npt

from helpcue.errors import BackendError, InputError

__all__ = [
    "SUPPORTED_SAMPLE_RATES_HZ",
    "TARGET_RATE_HZ",
    "PcmStream",
    "Resampler",
    "check_format",
    "decode_file",
    "pcm16_to_float",
    "resample",
]

logger = logging.getLogger(__name__)

#: The rate every later stage works at.
TARGET_RATE_HZ = 16000
#: Input sample rates accepted for raw PCM.
SUPPORTED_SAMPLE_RATES_HZ: tuple[int, ...] = (8000, 11025, 16000, 22050, 24000, 32000, 44100, 48000)
#: Channel counts accepted for raw PCM (stereo is averaged to mono).
SUPPORTED_CHANNELS: tuple[int, ...] = (1, 2)

#: Zero crossings of the sinc on each side of the filter centre, at the lower rate.
_ZERO_CROSSINGS = 16
#: Pass band edge as a fraction of the lower Nyquist frequency.
_ROLLOFF = 0.92
#: Kaiser window shape; 8.6 gives about 90 dB stop-band attenuation.
_KAISER_BETA = 8.6

FloatArray = npt.NDArray[np.float32]


def check_format(sample_rate_hz: int, channels: int) -> None:
    """Raise :class:`InputError` unless the rate and channel count are supported."""
    if isinstance(sample_rate_hz, bool) or not isinstance(sample_rate_hz, int):
        raise InputError(f"expected an integer rate in Hz, got {sample_rate_hz!r}", field="sample_rate_hz")
    if sample_rate_hz not in SUPPORTED_SAMPLE_RATES_HZ:
        rates = ", ".join(str(r) for r in SUPPORTED_SAMPLE_RATES_HZ)
        raise InputError(f"unsupported rate {sample_rate_hz} Hz; expected one of {rates}", field="sample_rate_hz")
    if isinstance(channels, bool) or not isinstance(channels, int) or channels not in SUPPORTED_CHANNELS:
        raise InputError(f"expected 1 (mono) or 2 (stereo) channels, got {channels!r}", field="channels")


def pcm16_to_float(data: bytes, *, channels: int = 1, field: str = "pcm") -> FloatArray:
    """Little-endian signed 16-bit PCM bytes to mono float32 in [-1, 1).

    The byte count must be a multiple of ``2 * channels`` (whole frames); otherwise an
    :class:`InputError` names ``field``. Stereo frames are averaged to one channel.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InputError(f"expected bytes of 16-bit PCM, got {type(data).__name__}", field=field)
    check_format(TARGET_RATE_HZ, channels)
    frame_bytes = 2 * channels
    n = len(data)
    if n % frame_bytes:
        what = "an odd byte count" if n % 2 else f"not a whole number of {channels}-channel frames"
        raise InputError(
            f"{n} bytes is {what}; 16-bit PCM with {channels} channel(s) needs a multiple of {frame_bytes}",
            field=field,
        )
    samples = np.frombuffer(bytes(data), dtype="<i2").astype(np.float32) / np.float32(32768.0)
    if channels == 2:
        samples = samples.reshape(-1, 2).mean(axis=1, dtype=np.float32)
    return samples


@lru_cache(maxsize=16)
def _polyphase_bank(up: int, down: int) -> tuple[npt.NDArray[np.float64], int]:
    """Filter bank ``H[phase, tap]`` for up-by-``up``/down-by-``down`` and its half length.

    The prototype low-pass runs at the upsampled rate with its cut-off at ``_ROLLOFF``
    times the lower of the two Nyquist frequencies; each phase is normalised to unit DC
    gain so a constant signal stays exactly constant.
    """
    top = max(up, down)
    half = math.ceil(_ZERO_CROSSINGS * top / _ROLLOFF)
    t = np.arange(-half, half + 1, dtype=np.float64)
    cutoff = _ROLLOFF / (2.0 * top)  # cycles per upsampled sample
    proto = 2.0 * cutoff * np.sinc(2.0 * cutoff * t) * np.kaiser(t.size, _KAISER_BETA)
    taps = math.ceil(proto.size / up)
    padded = np.zeros(taps * up, dtype=np.float64)
    padded[: proto.size] = proto
    bank = padded.reshape(taps, up).T.copy()  # bank[r, j] = proto[r + j * up]
    bank /= bank.sum(axis=1, keepdims=True)
    return bank, half


class Resampler:
    """Streaming rational resampler from ``in_rate_hz`` to ``out_rate_hz``.

    Output sample ``n`` is the band-limited value of the input at time
    ``n / out_rate_hz`` (input sample 0 at time 0; samples before the first are zero).
    :meth:`process` returns every output whose filter support is already available;
    :meth:`flush` pads the end with zeros and returns the rest, ``ceil(n_in * out / in)``
    outputs in total.
    """

    def __init__(self, in_rate_hz: int, out_rate_hz: int = TARGET_RATE_HZ) -> None:
        for name, rate in (("sample_rate_hz", in_rate_hz), ("out_rate_hz", out_rate_hz)):
            if isinstance(rate, bool) or not isinstance(rate, int) or rate <= 0:
                raise InputError(f"expected a positive integer rate in Hz, got {rate!r}", field=name)
        g = math.gcd(in_rate_hz, out_rate_hz)
        self.in_rate_hz = in_rate_hz
        self.out_rate_hz = out_rate_hz
        self._up = out_rate_hz // g
        self._down = in_rate_hz // g
        self._identity = self._up == self._down
        self._bank, self._half = (np.ones((1, 1)), 0) if self._identity else _polyphase_bank(self._up, self._down)
        self._taps = self._bank.shape[1]
        self._buf = np.zeros(0, dtype=np.float64)
        self._buf_start = 0  # absolute input index of _buf[0]
        self._n_in = 0
        self._n_out = 0

    @property
    def samples_out(self) -> int:
        """Output samples returned so far."""
        return self._n_out

    def process(self, samples: npt.ArrayLike) -> FloatArray:
        """Add input samples; return the outputs that are now complete."""
        x = np.asarray(samples, dtype=np.float32).reshape(-1)
        if self._identity:
            self._n_in += x.size
            self._n_out += x.size
            return x.copy()
        self._buf = np.concatenate([self._buf, x.astype(np.float64)])
        self._n_in += x.size
        return self._emit(self._n_in - 1)

    def flush(self) -> FloatArray:
        """Return the remaining outputs (the input's end padded with zeros)."""
        if self._identity:
            return np.zeros(0, dtype=np.float32)
        total_out = -(-self._n_in * self._up // self._down)
        last_needed = ((total_out - 1) * self._down + self._half) // self._up if total_out else -1
        pad = max(0, last_needed + 1 - (self._buf_start + self._buf.size))
        self._buf = np.concatenate([self._buf, np.zeros(pad)])
        out = self._emit(self._buf_start + self._buf.size - 1, limit=total_out)
        return out

    def _emit(self, last_index: int, limit: int | None = None) -> FloatArray:
        up, down, half = self._up, self._down, self._half
        # largest n with kmax(n) = floor((n*down + half) / up) <= last_index
        n_end = ((last_index + 1) * up - half - 1) // down + 1
        if limit is not None:
            n_end = min(n_end, limit)
        n = np.arange(self._n_out, max(self._n_out, n_end), dtype=np.int64)
        if n.size == 0:
            return np.zeros(0, dtype=np.float32)
        pos = n * down + half
        kmax = pos // up
        phase = pos - kmax * up
        idx = kmax[:, None] - np.arange(self._taps, dtype=np.int64)[None, :] - self._buf_start
        valid = idx >= 0
        gathered = np.where(valid, self._buf[np.clip(idx, 0, None)], 0.0)
        out: npt.NDArray[np.float64] = np.einsum("ij,ij->i", gathered, self._bank[phase])
        self._n_out = int(n[-1]) + 1
        # keep what the next output still needs
        next_kmin = ((self._n_out * down + half) // up) - self._taps + 1
        drop = min(max(0, next_kmin - self._buf_start), self._buf.size)
        if drop:
            self._buf = self._buf[drop:]
            self._buf_start += drop
        return out.astype(np.float32)


def resample(samples: npt.ArrayLike, in_rate_hz: int, out_rate_hz: int = TARGET_RATE_HZ) -> FloatArray:
    """Resample a whole signal (mono float) in one call."""
    r = Resampler(in_rate_hz, out_rate_hz)
    head = r.process(samples)
    out: FloatArray = np.concatenate([head, r.flush()])
    return out


class PcmStream:
    """16-bit PCM chunks at a supported rate and channel count → 16 kHz mono float32.

    ``feed`` accepts chunks of any whole number of frames; ``flush`` returns the
    resampler's tail at the end of a stream (or before a gap in it).
    """

    def __init__(self, *, sample_rate_hz: int, channels: int = 1) -> None:
        check_format(sample_rate_hz, channels)
        self.sample_rate_hz = sample_rate_hz
        self.channels = channels
        self._resampler = Resampler(sample_rate_hz, TARGET_RATE_HZ)
        self.frames_in = 0

    def feed(self, pcm: bytes, *, field: str = "pcm") -> FloatArray:
        """Check and convert one chunk; return the 16 kHz samples now complete."""
        x = pcm16_to_float(pcm, channels=self.channels, field=field)
        self.frames_in += x.size
        return self._resampler.process(x)

    def flush(self) -> FloatArray:
        """Return the remaining 16 kHz samples and start over (time restarts at 0)."""
        tail = self._resampler.flush()
        self._resampler = Resampler(self.sample_rate_hz, TARGET_RATE_HZ)
        self.frames_in = 0
        return tail


def _read_wav_pcm16(path: Path) -> FloatArray | None:
    """16-bit PCM WAV via the standard library; ``None`` for WAVs it cannot read."""
    try:
        with wave.open(str(path), "rb") as w:
            if w.getsampwidth() != 2 or w.getnchannels() not in SUPPORTED_CHANNELS:
                return None
            rate, channels, n = w.getframerate(), w.getnchannels(), w.getnframes()
            data = w.readframes(n)
    except (wave.Error, EOFError):
        return None
    if len(data) < n * 2 * channels:
        logger.warning("%s is truncated: header says %d frames, %d present", path, n, len(data) // (2 * channels))
    if len(data) % (2 * channels):
        data = data[: len(data) - len(data) % (2 * channels)]
    x = pcm16_to_float(data, channels=channels, field="path")
    return x if rate == TARGET_RATE_HZ else resample(x, rate)


def _ffmpeg_decode(path: Path) -> FloatArray:
    exe = shutil.which("ffmpeg")
    if exe is None:
        raise BackendError(
            f"decoding {path.suffix or 'this file'} needs the ffmpeg program, which is not on PATH "
            "(Debian: apt-get install ffmpeg); 16-bit PCM WAV files decode without it",
            field="ffmpeg",
        )
    cmd = [exe, "-nostdin", "-hide_banner", "-loglevel", "error", "-i", str(path),
           "-map", "0:a:0?", "-vn", "-ac", "1", "-ar", str(TARGET_RATE_HZ), "-f", "s16le", "-"]
    proc = subprocess.run(cmd, capture_output=True, check=False)
    if proc.returncode != 0:
        lines = proc.stderr.decode("utf-8", "replace").strip().splitlines()
        reason = lines[-1] if lines else f"ffmpeg exit status {proc.returncode}"
        if "does not contain any stream" in reason:
            reason = "the file has no audio stream"
        raise InputError(f"cannot decode {path.name}: {reason}", field="path")
    data = proc.stdout[: len(proc.stdout) - len(proc.stdout) % 2]
    return pcm16_to_float(data, channels=1, field="path")


def decode_file(path: str | Path) -> FloatArray:
    """Decode an audio (or video) file to 16 kHz mono float32.

    Raises :class:`InputError` (field ``path``) for a missing, empty, corrupt or silent-less
    (no audio stream / zero samples) file, :class:`BackendError` (field ``ffmpeg``) when a
    non-WAV file needs ffmpeg and it is not installed.
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p} is a directory, expected an audio or video file", field="path")
    if not p.is_file():
        raise InputError(f"no such file: {p}", field="path")
    if p.stat().st_size == 0:
        raise InputError(f"{p.name} is empty (0 bytes)", field="path")
    x = _read_wav_pcm16(p) if p.suffix.lower() in (".wav", ".wave") else None
    if x is None:
        x = _ffmpeg_decode(p)
    if x.size == 0:
        raise InputError(f"{p.name} has no audio (no audio stream, or zero samples)", field="path")
    logger.debug("decoded %s: %.2f s at %d Hz", p, x.size / TARGET_RATE_HZ, TARGET_RATE_HZ)
    return x
