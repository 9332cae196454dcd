"""Interpolation of the language output to the fusion rate.

The text classifier gives one P(help) per utterance, valid from the utterance's end
(when its words are known). At a fusion tick ``t`` the language value is the latest
utterance's P, decayed toward the bundle's neutral value by the time since it ended
(``dt = t - end_s``, ``H`` = ``horizon_s``, ``n`` = neutral)::

    hold         p                          for dt < H, then n
    linear       n + (p - n) * (1 - dt/H)   for dt < H, then n
    exponential  n + (p - n) * exp(-4 dt/H)

Before the first utterance the value is ``n``.

**Which utterance is in force.** The latest one to have ended: a later utterance
supersedes every earlier one, whatever it says ("ok, got it" after "where does this go?"
ends the request; a new request after a calm remark starts one). The one exception, with
``LanguageParams.skip_fillers``: an utterance made only of hesitation sounds
(:data:`FILLER_WORDS`: "um", "uh, hmm") says nothing about the need and leaves the one in
force as it was (:func:`supersedes`). Earlier utterances never count beside it.

**Recency** (an input of the ``conversation`` fusion layout): how recently the utterance
in force ended, ``1 - dt/H`` within the horizon and 0 after it — and 0 before the first
utterance, so nothing here counts from the session's start (:func:`recency`).
"""

from __future__ import annotations

import math
import re

from helpcue.params import LanguageParams

__all__ = ["FILLER_WORDS", "language_value", "recency", "supersedes"]

#: Hesitation sounds: an utterance of these alone does not replace the one in force
#: (with ``skip_fillers``). Not backchannels ("mhm", "ok", "yeah"), which answer.
FILLER_WORDS: frozenset[str] = frozenset({"um", "umm", "uh", "uhh", "uhm", "er", "erm", "ah", "eh", "hm", "hmm",
                                          "hmmm", "mm", "mmm"})
_WORD = re.compile(r"[a-z']+")


def supersedes(text: str, params: LanguageParams) -> bool:
    """Whether an utterance saying ``text`` replaces the one in force (module docstring)."""
    if not params.skip_fillers:
        return True
    words = _WORD.findall(text.casefold())
    return not words or not all(w in FILLER_WORDS for w in words)


def recency(dt_s: float | None, params: LanguageParams) -> float:
    """``1 - dt/H`` for an utterance that ended ``dt_s`` ago (0 past the horizon, or when
    there is none: ``dt_s`` None)."""
    if dt_s is None or dt_s < 0.0 or dt_s >= params.horizon_s:
        return 0.0
    return 1.0 - dt_s / params.horizon_s


def language_value(p: float | None, dt_s: float, params: LanguageParams) -> float:
    """Language output ``dt_s`` seconds after an utterance scored ``p`` ended."""
    n = params.neutral
    if p is None or dt_s < 0.0:
        return n
    h = params.horizon_s
    kind = params.interpolation
    if kind == "exponential":
        return n + (p - n) * math.exp(-4.0 * dt_s / h)
    if dt_s >= h:
        return n
    if kind == "hold":
        return p
    return n + (p - n) * (1.0 - dt_s / h)
