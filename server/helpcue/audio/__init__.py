"""Audio in, utterances out: PCM and file decoding, voice activity, speech recognition.

The stages, each usable alone: :mod:`helpcue.audio.pcm` (16-bit PCM at common rates,
resampling to 16 kHz, file decode), :mod:`helpcue.audio.vad` (streaming silero VAD),
:mod:`helpcue.audio.asr` (one recogniser interface, three offline backends, built by
:mod:`helpcue.audio.recognizers`) and
:mod:`helpcue.audio.transcriber` (the chain, streaming or over a file).
:mod:`helpcue.audio.word_error_rate` has the WER and text normaliser the tests and benchmarks use.
"""

from __future__ import annotations

from helpcue.audio.asr import AsrOptions, Recognizer, RecognizerStream
from helpcue.audio.pcm import SUPPORTED_SAMPLE_RATES_HZ, TARGET_RATE_HZ, PcmStream, Resampler, decode_file
from helpcue.audio.recognizers import create_recognizer
from helpcue.audio.transcriber import StreamingTranscriber, transcribe_file
from helpcue.audio.vad import SpeechSegment, StreamingVad, VadOptions

__all__ = [
    "SUPPORTED_SAMPLE_RATES_HZ",
    "TARGET_RATE_HZ",
    "AsrOptions",
    "PcmStream",
    "Recognizer",
    "RecognizerStream",
    "Resampler",
    "SpeechSegment",
    "StreamingTranscriber",
    "StreamingVad",
    "VadOptions",
    "create_recognizer",
    "decode_file",
    "transcribe_file",
]
