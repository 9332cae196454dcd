"""PCM checks, the streaming resampler and file decoding (helpcue.audio.pcm)."""

from __future__ import annotations

import shutil
import subprocess
import wave
from pathlib import Path

import numpy as np
import pytest
from helpcue.audio.pcm import (
    SUPPORTED_SAMPLE_RATES_HZ,
    PcmStream,
    Resampler,
    check_format,
    decode_file,
    pcm16_to_float,
    resample,
)
from helpcue.errors import BackendError, InputError
from hypothesis import given, settings
from hypothesis import strategies as st

SPEECH = Path(__file__).parent / "data" / "speech"


def _tones(rate: int, seconds: float, freqs: tuple[float, ...] = (440.0, 3000.0)) -> np.ndarray:
    t = np.arange(int(rate * seconds)) / rate
    out = np.zeros(t.size, dtype=np.float64)
    for f in freqs:
        out += 0.3 * np.sin(2 * np.pi * f * t)
    return out.astype(np.float32)


def _write_wav(path: Path, samples: np.ndarray, rate: int, channels: int = 1) -> None:
    data = np.clip(np.round(samples * 32768), -32768, 32767).astype("<i2")
    with wave.open(str(path), "wb") as w:
        w.setnchannels(channels)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(data.tobytes())


# ---------------------------------------------------------------- PCM bytes
def test_pcm16_mono_values() -> None:
    raw = np.array([0, 16384, -32768, 32767], dtype="<i2").tobytes()
    x = pcm16_to_float(raw)
    assert x.dtype == np.float32
    np.testing.assert_allclose(x, [0.0, 0.5, -1.0, 32767 / 32768])


def test_pcm16_stereo_is_averaged() -> None:
    raw = np.array([1000, 3000, -2000, 2000], dtype="<i2").tobytes()
    np.testing.assert_allclose(pcm16_to_float(raw, channels=2), [2000 / 32768, 0.0])


def test_odd_byte_count_names_the_field() -> None:
    with pytest.raises(InputError) as e:
        pcm16_to_float(b"\x00\x01\x02", field="audio.pcm")
    assert e.value.field == "audio.pcm"
    assert "odd byte count" in str(e.value)


def test_partial_stereo_frame_is_rejected() -> None:
    with pytest.raises(InputError) as e:
        pcm16_to_float(b"\x00" * 6, channels=2)
    assert e.value.field == "pcm"
    assert "multiple of 4" in str(e.value)


@pytest.mark.parametrize("rate", [0, 12000, 96000, 44100.0, True, -16000])
def test_unsupported_sample_rate(rate: object) -> None:
    with pytest.raises(InputError) as e:
        check_format(rate, 1)  # type: ignore[arg-type]
    assert e.value.field == "sample_rate_hz"


@pytest.mark.parametrize("channels", [0, 3, 6, 1.0])
def test_unsupported_channels(channels: object) -> None:
    with pytest.raises(InputError) as e:
        PcmStream(sample_rate_hz=16000, channels=channels)  # type: ignore[arg-type]
    assert e.value.field == "channels"


def test_pcm_must_be_bytes() -> None:
    with pytest.raises(InputError):
        pcm16_to_float("abcd")  # type: ignore[arg-type]


# ---------------------------------------------------------------- resampling
@pytest.mark.parametrize("rate", SUPPORTED_SAMPLE_RATES_HZ)
def test_resampled_tones_match_the_analytic_signal(rate: int) -> None:
    x = _tones(rate, 1.0)
    y = resample(x, rate)
    assert y.size == int(np.ceil(x.size * 16000 / rate))
    ref = _tones(16000, y.size / 16000)[: y.size]
    mid = slice(400, -400)  # away from the zero-padded edges
    assert np.abs(y[mid] - ref[mid]).max() < 1e-3


@pytest.mark.parametrize("rate", [22050, 44100, 48000])
def test_content_above_8khz_is_removed(rate: int) -> None:
    x = _tones(rate, 1.0, freqs=(9500.0,))  # would alias to 6.5 kHz without a low-pass
    y = resample(x, rate)
    assert np.sqrt(np.mean(y[400:-400] ** 2)) < 1e-3


def test_dc_is_preserved_exactly() -> None:
    y = resample(np.full(44100, 0.25, dtype=np.float32), 44100)
    np.testing.assert_allclose(y[400:-400], 0.25, atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(st.sampled_from(SUPPORTED_SAMPLE_RATES_HZ), st.lists(st.integers(0, 5000), min_size=1, max_size=12))
def test_streaming_equals_one_shot(rate: int, sizes: list[int]) -> None:
    rng = np.random.default_rng(len(sizes))
    x = rng.standard_normal(sum(sizes)).astype(np.float32) * 0.1
    r = Resampler(rate)
    parts, i = [], 0
    for n in sizes:
        parts.append(r.process(x[i:i + n]))
        i += n
    parts.append(r.flush())
    np.testing.assert_allclose(np.concatenate(parts), resample(x, rate), atol=1e-6)


def test_pcm_stream_chunks_match_whole() -> None:
    rate = 44100
    x = _tones(rate, 0.5)
    stereo = np.stack([x, x], axis=1).reshape(-1)
    raw = np.round(stereo * 32768).astype("<i2").tobytes()
    s = PcmStream(sample_rate_hz=rate, channels=2)
    chunks = [s.feed(raw[i:i + 4 * 1000]) for i in range(0, len(raw), 4 * 1000)]
    got = np.concatenate([*chunks, s.flush()])
    whole = PcmStream(sample_rate_hz=rate, channels=2)
    want = np.concatenate([whole.feed(raw), whole.flush()])
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert got.size == int(np.ceil(x.size * 16000 / rate))


# ---------------------------------------------------------------- files
def test_decode_wav_16k() -> None:
    x = decode_file(SPEECH / "vosk_test.wav")
    with wave.open(str(SPEECH / "vosk_test.wav")) as w:
        assert x.size == w.getnframes()
    assert 0.01 < float(np.abs(x).max()) <= 1.0


def test_decode_flac_44k_stereo() -> None:
    x = decode_file(SPEECH / "whisper_jfk.flac")
    assert abs(x.size / 16000 - 11.0) < 0.01


def test_decode_wav_at_22k_uses_our_resampler(tmp_path: Path) -> None:
    x = _tones(22050, 0.5)
    _write_wav(tmp_path / "t.wav", x, 22050)
    y = decode_file(tmp_path / "t.wav")
    ref = _tones(16000, 0.5)
    assert abs(y.size - ref.size) <= 1
    assert np.abs(y[400:7600] - ref[400:7600]).max() < 1e-3


def test_decode_mp4(tmp_path: Path) -> None:
    mp4 = tmp_path / "clip.mp4"
    subprocess.run(["ffmpeg", "-nostdin", "-loglevel", "error", "-f", "lavfi", "-i", "color=c=black:s=64x64:r=10",
                    "-i", str(SPEECH / "arctic_a0024.wav"), "-shortest", "-c:v", "libx264", "-c:a", "aac",
                    str(mp4)], check=True)
    y = decode_file(mp4)
    ref = decode_file(SPEECH / "arctic_a0024.wav")
    assert abs(y.size - ref.size) < 0.1 * 16000


@pytest.mark.parametrize("content", [b"", b"RIFF\x00\x00garbage" * 10, bytes(range(256)) * 40])
@pytest.mark.parametrize("suffix", [".wav", ".flac", ".mp4"])
def test_corrupt_or_empty_file(tmp_path: Path, content: bytes, suffix: str) -> None:
    p = tmp_path / f"bad{suffix}"
    p.write_bytes(content)
    with pytest.raises(InputError) as e:
        decode_file(p)
    assert e.value.field == "path"
    assert p.name in str(e.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        decode_file(tmp_path / "nope.wav")


def test_video_without_audio(tmp_path: Path) -> None:
    mp4 = tmp_path / "silent_video.mp4"
    subprocess.run(["ffmpeg", "-nostdin", "-loglevel", "error", "-f", "lavfi", "-i", "color=c=black:s=64x64:r=10",
                    "-t", "1", "-c:v", "libx264", str(mp4)], check=True)
    with pytest.raises(InputError, match="no audio stream"):
        decode_file(mp4)


def test_no_ffmpeg_is_a_backend_error(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    flac = tmp_path / "a.flac"
    shutil.copy(SPEECH / "whisper_jfk.flac", flac)
    monkeypatch.setenv("PATH", str(tmp_path))  # a PATH without ffmpeg on it
    with pytest.raises(BackendError) as e:
        decode_file(flac)
    assert e.value.field == "ffmpeg"
    # PCM WAV still decodes without ffmpeg
    assert decode_file(SPEECH / "arctic_a0024.wav").size > 0
