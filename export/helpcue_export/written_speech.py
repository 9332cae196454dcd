"""The written help-talk set as the server hears it: espeak-ng speech of our own written
rows, transcribed by the server's own speech stage.

    python -m helpcue_export.written_speech     (about 5 min on one core)

Every row of ``data/text/help_talk.csv`` whose ``origin`` is ``written`` (typed by us) is
spoken by espeak-ng (Debian package) with a voice and rate chosen from a hash of its
text (:data:`VOICES`, :data:`RATES_WPM`), and the audio goes through
:func:`helpcue_export.real_input.transcribe_like_the_server` (voice activity, then
faster-whisper tiny.en with the default bundle's task vocabulary, in 0.1 s chunks, as
``helpcue score`` feeds a recording). What it hears becomes a row with ``origin``
``asr`` and the ``voice`` (``<espeak voice>/<words per minute>``), with the written row's
label, kind and batch (so a held-out batch's transcripts are held out too). The
utterances of one rendering are joined with a space (the server may hear a long
sentence as two). A transcript whose normalised text equals its written row's is not
added (the written row already is what the server sees), nor one with a word error
rate (against the written row, both normalised) above :data:`MAX_WER`: when more than
half the words are lost ("what now" heard as "to out") the row's label no longer
follows from its text, and such rows would measure the recogniser, not the text
model. The kept transcripts' word error rate is in the ``wer`` column.

The transcripts are data, frozen in the CSV: they depend on the versions of espeak-ng and
the recogniser and on the CPU's kernels, so running this again may change a few of them.
Nothing in them is written by hand; the rows were typed by us, never copied from a corpus.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import logging
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

from helpcue.text import normalize_text

from helpcue_export.text_data import WRITTEN_COLUMNS, WRITTEN_PATH

__all__ = ["MAX_WER", "RATES_WPM", "VOICES", "render_written_set", "speak_and_transcribe", "voice_for",
           "word_error_rate"]

logger = logging.getLogger(__name__)

#: espeak-ng voices (language + variant) the rows are spoken with.
VOICES = ("en-us", "en-gb", "en-us+f3", "en-gb-scotland", "en-029", "en-gb-x-rp+f2", "en-us+m3")
#: Speaking rates, words per minute (espeak-ng's default is 175).
RATES_WPM = (145, 160, 175, 190)
#: Transcripts with a higher word error rate than this are not added.
MAX_WER = 0.5


def word_error_rate(reference: str, heard: str) -> float:
    """Word-level edit distance of ``heard`` from ``reference``, over the reference's words."""
    ref, hyp = reference.split(), heard.split()
    row = list(range(len(hyp) + 1))
    for i, r in enumerate(ref, start=1):
        nxt = [i]
        for j, h in enumerate(hyp, start=1):
            nxt.append(min(row[j] + 1, nxt[j - 1] + 1, row[j - 1] + (r != h)))
        row = nxt
    return row[-1] / max(1, len(ref))


def voice_for(text: str) -> tuple[str, int]:
    """The voice and rate of ``text``: fixed by its sha256, so a row always gets the same."""
    h = int(hashlib.sha256(text.encode("utf-8")).hexdigest(), 16)
    return VOICES[h % len(VOICES)], RATES_WPM[(h // len(VOICES)) % len(RATES_WPM)]


def speak_and_transcribe(text: str, voice: str, rate_wpm: int, folder: Path) -> str:
    """What the server's speech stage hears of espeak-ng saying ``text`` (utterances joined)."""
    from helpcue_export.real_input import transcribe_like_the_server

    wav = folder / "speech.wav"
    subprocess.run(["espeak-ng", "-v", voice, "-s", str(rate_wpm), "-w", str(wav), text], check=True,
                   capture_output=True)
    return " ".join(u.text.strip() for u in transcribe_like_the_server(wav)).strip()


def _read(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != WRITTEN_COLUMNS:
            raise ValueError(f"{path}: expected columns {','.join(WRITTEN_COLUMNS)}, got {reader.fieldnames}")
        return list(reader)


def render_written_set(path: Path = WRITTEN_PATH) -> list[dict[str, str]]:
    """The written rows of ``path`` followed by the transcripts of their speech."""
    written = [r for r in _read(path) if r["origin"] == "written"]
    out = list(written)
    same = lost = 0
    with tempfile.TemporaryDirectory() as tmp:
        for n, row in enumerate(written, start=1):
            voice, rate = voice_for(row["text"])
            heard = speak_and_transcribe(row["text"], voice, rate, Path(tmp))
            wer = word_error_rate(normalize_text(row["text"]), normalize_text(heard))
            if wer == 0.0:
                same += 1
            elif wer > MAX_WER:
                lost += 1
            else:
                out.append({**row, "text": heard, "origin": "asr", "voice": f"{voice}/{rate}", "wer": f"{wer:.2f}"})
            if n % 50 == 0:
                logger.info("%d / %d rendered", n, len(written))
    logger.info("%d written rows: %d heard exactly, %d heard with WER > %.2f, %d transcripts added",
                len(written), same, lost, MAX_WER, len(out) - len(written))
    return out


def write_rows(rows: Sequence[dict[str, str]], path: Path = WRITTEN_PATH) -> None:
    with path.open("w", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, fieldnames=WRITTEN_COLUMNS, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m helpcue_export.written_speech", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--path", type=Path, default=WRITTEN_PATH)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    write_rows(render_written_set(args.path), args.path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
