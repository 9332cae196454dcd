"""``helpcue transcribe PATH``: utterances in an audio or video file, one JSON line each.

Each line is ``{"start": s, "end": s, "text": str}`` with times in seconds from the
start of the file. Decoding: 16-bit PCM WAV directly, anything else (FLAC, MP4, ...)
through ffmpeg. The default recogniser is faster-whisper tiny.en on one CPU thread;
``--backend vosk --model-dir DIR`` uses a vosk model folder instead. ``--vocabulary FILE``
(one word or phrase a line) and ``--word WORD`` give the task vocabulary
(:mod:`helpcue.vocabulary`; the words first, then the file's).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from helpcue.audio.asr import BACKENDS, DEFAULT_ASR_BACKEND, AsrOptions
from helpcue.audio.recognizers import create_recognizer
from helpcue.audio.transcriber import transcribe_file
from helpcue.audio.vad import VadOptions
from helpcue.vocabulary import MAX_SESSION_ENTRIES, Vocabulary, read_vocabulary_file


def add_parser(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "transcribe",
        help="speech in an audio/video file to timed utterances (JSON lines)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("path", help="wav, flac, mp4 (or any file ffmpeg reads)")
    p.add_argument("--backend", choices=BACKENDS, default=DEFAULT_ASR_BACKEND, help="speech recogniser")
    p.add_argument("--model-dir", default=None, help="model folder (required for vosk)")
    p.add_argument("--vocabulary", type=Path, default=None, metavar="FILE",
                   help="task vocabulary: one word or phrase a line (docs/perception.md)")
    p.add_argument("--word", action="append", default=[], metavar="WORD",
                   help="a vocabulary word or phrase (repeatable)")
    p.add_argument("--vad-threshold", type=float, default=0.5, help="speech probability threshold")
    p.add_argument("--min-silence-ms", type=int, default=300, help="silence that ends an utterance (ms)")
    p.add_argument("--cpu-threads", type=int, default=1, help="threads for the recogniser")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    options = AsrOptions(backend=args.backend, model_dir=args.model_dir, cpu_threads=args.cpu_threads)
    vad = VadOptions(threshold=args.vad_threshold, min_silence_duration_ms=args.min_silence_ms)
    vocabulary = Vocabulary.of(args.word, field="--word", max_entries=MAX_SESSION_ENTRIES)
    if args.vocabulary is not None:
        vocabulary = vocabulary.merged(read_vocabulary_file(args.vocabulary))
    utterances = transcribe_file(
        args.path, recognizer=create_recognizer(options), vad_options=vad, vocabulary=vocabulary.entries
    )
    for u in utterances:
        line = {"start": round(u.start_s, 3), "end": round(u.end_s, 3), "text": u.text}
        sys.stdout.write(json.dumps(line, ensure_ascii=False) + "\n")
    sys.stdout.flush()
    return 0
