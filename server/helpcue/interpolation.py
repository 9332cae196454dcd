"""Interpolation of the language output to the fusion rate.

The text classifier gives one P(help) per utterance, valid from the utterance's end
(when its words are known). At a fusion tick ``t`` the language value is the latest
utterance's P, decayed toward the bundle's neutral value by the time since it ended
(``dt = t - end_s``, ``H`` = ``horizon_s``, ``n`` = neutral)::

    hold         p                          for dt < H, then n
    linear       n + (p - n) * (1 - dt/H)   for dt < H, then n
    exponential  n + (p - n) * exp(-4 dt/H)

Before the first utterance the value is ``n``.
"""

from __future__ import annotations

import math

from helpcue.params import LanguageParams

__all__ = ["language_value"]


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
