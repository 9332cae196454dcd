"""Streaming silero VAD (helpcue.audio.vad) on real clips, silence and odd timing."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from helpcue.audio.pcm import decode_file
from helpcue.audio.vad import (
    SILERO_VAD_SHA256,
    SpeechSegment,
    StreamingVad,
    VadOptions,
    silero_vad_path,
)
from helpcue.errors import OrderError, ParameterError

SPEECH = Path(__file__).parent / "data" / "speech"
CLIPS = ["whisper_jfk.flac", "vosk_test.wav", "deepspeech_LDC93S1.wav", "arctic_a0024.wav"]
FRAME_S = 0.02


def _run(
    vad: StreamingVad, x: np.ndarray, chunk: int | None = None, start_s: float | None = None
) -> list[SpeechSegment]:
    if chunk is None:
        return vad.feed(x, start_s) + vad.flush()
    out: list[SpeechSegment] = []
    for i in range(0, x.size, chunk):
        out += vad.feed(x[i:i + chunk], start_s if i == 0 else None)
    return out + vad.flush()


def _energy_runs(x: np.ndarray) -> list[tuple[float, float]]:
    """Where the clip is loud: 20 ms frames 15 dB over the noise floor (10th percentile),
    gaps up to 0.3 s bridged, runs shorter than 0.1 s dropped. An ear-free reference."""
    n = int(FRAME_S * 16000)
    frames = x[: x.size // n * n].reshape(-1, n)
    db = 10 * np.log10((frames.astype(np.float64) ** 2).mean(axis=1) + 1e-10)
    active = np.where(db > np.percentile(db, 10) + 15.0)[0]
    runs: list[list[int]] = []
    for i in active:
        if runs and i - runs[-1][1] <= 15:
            runs[-1][1] = int(i)
        else:
            runs.append([int(i), int(i)])
    return [(a * FRAME_S, (b + 1) * FRAME_S) for a, b in runs if b - a >= 5]


def test_model_file_is_the_pinned_one() -> None:
    assert hashlib.sha256(silero_vad_path().read_bytes()).hexdigest() == SILERO_VAD_SHA256


def test_silence_and_noise_give_no_segments() -> None:
    rng = np.random.default_rng(0)
    assert _run(StreamingVad(), np.zeros(16000 * 5, dtype=np.float32)) == []
    hiss = (0.003 * rng.standard_normal(16000 * 5)).astype(np.float32)  # about -50 dBFS
    assert _run(StreamingVad(), hiss) == []


@pytest.mark.parametrize("clip", CLIPS)
def test_segment_times_match_where_the_speech_is(clip: str) -> None:
    x = decode_file(SPEECH / clip)
    ref = _energy_runs(x)
    raw = _run(StreamingVad(VadOptions(speech_pad_ms=0)), x)
    assert raw, "no speech found"
    # every loud run lies in a segment, every segment covers a loud run
    for a, b in ref:
        assert any(s.start_s - 0.05 <= a and b <= s.end_s + 0.35 for s in raw), (a, b, raw)
    # boundaries within ~0.3 s of the energy boundaries
    for s in raw:
        inside = [(a, b) for a, b in ref if a < s.end_s and b > s.start_s]
        assert inside, s
        assert abs(s.start_s - inside[0][0]) <= 0.3
        assert abs(s.end_s - inside[-1][1]) <= 0.35
    # the padded (emitted) segments cut no speech off
    padded = _run(StreamingVad(), x)
    assert padded[0].start_s <= ref[0][0]
    assert padded[-1].end_s >= ref[-1][1] - 0.05 or padded[-1].end_s >= x.size / 16000 - 0.35


def test_word_groups_of_the_digit_clip() -> None:
    segs = _run(StreamingVad(), decode_file(SPEECH / "vosk_test.wav"))
    assert len(segs) == 3  # "one zero zero zero one" / "nine oh two one oh" / "zero one eight zero three"
    for s in segs:
        assert s.audio.size == pytest.approx((s.end_s - s.start_s) * 16000, abs=1)


@pytest.mark.parametrize("chunk", [1, 160, 511, 4000])
def test_chunking_does_not_change_segments(chunk: int) -> None:
    x = decode_file(SPEECH / "vosk_test.wav")
    if chunk == 1:
        x = x[: 16000 * 3]  # one sample at a time is slow in Python; 3 s suffices
    whole = _run(StreamingVad(), x)
    parts = _run(StreamingVad(), x, chunk=chunk)
    assert [(s.start_s, s.end_s) for s in parts] == [(s.start_s, s.end_s) for s in whole]
    for a, b in zip(parts, whole, strict=True):
        np.testing.assert_array_equal(a.audio, b.audio)


def test_times_are_on_the_originating_clock() -> None:
    x = decode_file(SPEECH / "arctic_a0024.wav")
    base = _run(StreamingVad(), x)
    shifted = _run(StreamingVad(), x, chunk=3000, start_s=1234.5)
    assert len(base) == len(shifted) == 1
    assert shifted[0].start_s == pytest.approx(base[0].start_s + 1234.5)
    assert shifted[0].end_s == pytest.approx(base[0].end_s + 1234.5)


def test_gap_closes_the_open_segment_and_restarts_the_clock() -> None:
    x = decode_file(SPEECH / "arctic_a0024.wav")
    vad = StreamingVad()
    out = vad.feed(x[: 32000], 10.0)  # speech still going at 2 s
    assert out == [] and vad.speech_active
    out = vad.feed(x[32000:], 50.0)  # 38 s gap
    assert len(out) == 1
    assert out[0].start_s == pytest.approx(10.0, abs=0.3)
    assert out[0].end_s == pytest.approx(12.0, abs=1e-6)
    later = out + vad.flush()
    assert later[-1].start_s >= 50.0


def test_small_clock_jitter_is_tolerated_and_going_back_is_an_error() -> None:
    vad = StreamingVad()
    vad.feed(np.zeros(16000, dtype=np.float32), 5.0)
    vad.feed(np.zeros(1600, dtype=np.float32), 6.02)  # 20 ms late: jitter, not a gap
    assert vad.time_of(vad.samples_seen) == pytest.approx(6.1)
    with pytest.raises(OrderError) as e:
        vad.feed(np.zeros(1600, dtype=np.float32), 5.5)
    assert e.value.field == "audio.start_s"


def test_long_speech_is_split() -> None:
    jfk = decode_file(SPEECH / "whisper_jfk.flac")
    segs = _run(StreamingVad(VadOptions(max_speech_duration_s=2.0, min_silence_duration_ms=2000)), jfk)
    assert len(segs) >= 4
    assert all(s.end_s - s.start_s <= 2.0 + 1e-6 for s in segs)


@pytest.mark.parametrize(
    ("field", "value"),
    [("threshold", 1.5), ("threshold", 0.0), ("min_silence_duration_ms", -1), ("speech_pad_ms", 2.5),
     ("max_speech_duration_s", float("inf")), ("max_clock_jitter_ms", float("nan"))],
)
def test_bad_options(field: str, value: float) -> None:
    with pytest.raises(ParameterError) as e:
        VadOptions(**{field: value})  # type: ignore[arg-type]
    assert e.value.field == f"vad.{field}"
