"""Word error rate and the text normaliser it is measured after.

The normaliser makes a reference and a recogniser's output comparable without
forgiving real mistakes. In order:

1. lower case (Unicode ``casefold``);
2. apostrophes are deleted inside words (``I'm`` → ``im``, ``don't`` → ``dont``), so a
   contraction is one word on both sides;
3. every other character that is not a letter or a digit becomes a space (punctuation,
   hyphens, commas inside numbers: ``1,0001`` → ``1 0001``);
4. each digit becomes its English word, one word per digit (``90210`` →
   ``nine zero two one zero``): the test recordings speak digit strings digit by digit,
   which is how Whisper writes them; cardinals written as words stay words;
5. ``oh`` becomes ``zero`` (the spoken digit; applied to both sides alike).

WER is the word-level Levenshtein distance (substitutions + deletions + insertions)
divided by the number of reference words.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

__all__ = ["corpus_wer", "edit_distance", "normalize_transcript", "word_error_rate"]

_DIGITS = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")
_APOSTROPHE = re.compile(r"(?<=\w)['’](?=\w)")
_NON_WORD = re.compile(r"[^\w]|_")
_DIGIT = re.compile(r"\d")
_EQUIVALENT = {"oh": "zero"}


def normalize_transcript(text: str) -> list[str]:
    """Words of ``text`` after the normalisation described in the module docstring."""
    s = _APOSTROPHE.sub("", text.casefold())
    s = _NON_WORD.sub(" ", s)
    s = _DIGIT.sub(lambda m: f" {_DIGITS[int(m.group())]} ", s)
    return [_EQUIVALENT.get(w, w) for w in s.split()]


def edit_distance(ref: list[str], hyp: list[str]) -> int:
    """Word-level Levenshtein distance."""
    prev = list(range(len(hyp) + 1))
    for i, r in enumerate(ref, 1):
        cur = [i] + [0] * len(hyp)
        for j, h in enumerate(hyp, 1):
            cur[j] = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (r != h))
        prev = cur
    return prev[-1]


def word_error_rate(reference: str, hypothesis: str) -> float:
    """WER of one hypothesis against one reference (after normalisation)."""
    ref = normalize_transcript(reference)
    if not ref:
        raise ValueError("reference has no words")
    return edit_distance(ref, normalize_transcript(hypothesis)) / len(ref)


def corpus_wer(pairs: Iterable[tuple[str, str]]) -> tuple[float, int, int]:
    """Pooled WER over (reference, hypothesis) pairs: (wer, errors, reference words)."""
    errors = words = 0
    for reference, hypothesis in pairs:
        ref = normalize_transcript(reference)
        errors += edit_distance(ref, normalize_transcript(hypothesis))
        words += len(ref)
    if not words:
        raise ValueError("references have no words")
    return errors / words, errors, words
