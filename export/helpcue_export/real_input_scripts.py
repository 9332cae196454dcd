"""The scripts of the real-input sessions: what the user says, when, and the labels that follow.

A script is written from a session's scenario (:data:`PLANS`, :mod:`helpcue_export.scenarios`)
with texts of one split only (:func:`utterance_pools`: the labelled utterance set's rows of
that split and the closers written for this project), each utterance as long as a given
function says — espeak-ng's rendering when :mod:`helpcue_export.real_input` makes a
session, an estimate from the word count when a test or a reader looks at scripts without
rendering (:func:`estimated_say_s`). The label rule (:func:`labels_of`) then gives the
need labels.

How each scenario is written (pauses are from one utterance's end to the next's start,
never under :data:`MIN_PAUSE_S`):

* sparse plans (``mixed``, ``calm_then_help``, ``help_then_calm``, ``silent_stretches``):
  starts ``exponential(14) + 4`` s apart, a help request with 0.4 (``calm_then_help``:
  0.1 in the first half, 0.6 in the second; ``help_then_calm`` the other way round);
  ``silent_stretches`` adds 60–120 s of quiet after 35 % of them;
* ``dense``: pauses of :data:`DENSE_PAUSE_S` (2–5 s), a help request with 0.45, else a
  calm remark; after a request, with 0.3 a closer instead;
* ``calm_runs``: runs of 3–8 calm remarks 2–5 s apart; after a run, with 0.6 one request
  and the next run 2–5 s after it, else 6–20 s of quiet;
* ``retracted``: with 0.4 a request followed by "never mind" (:data:`RETRACT_AFTER_S`
  after it) or, as often, a thank-you (:data:`THANKS_AFTER_S`), else a calm remark;
  pauses ``exponential(8) + 3`` s;
* ``silence_after_request``: a request with 0.35, then :data:`SILENCE_AFTER_REQUEST_S`
  (35–80 s) of silence; calm remarks ``exponential(8) + 3`` s apart;
* ``calm_only``: calm remarks only, ``exponential(6) + 2`` s apart;
* ``never_speaks``: nothing.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from helpcue.recordings.labels import LabelSpan

from helpcue_export.scenarios import CLOSER_KINDS, REAL_INPUT_SCENARIOS, SPARSE_REAL_INPUT_SCENARIOS, load_closers

__all__ = ["DENSE_PAUSE_S", "MIN_PAUSE_S", "NEED_HORIZON_S", "PLANS", "RETRACT_AFTER_S", "SILENCE_AFTER_REQUEST_S",
           "THANKS_AFTER_S", "Pools", "Said", "estimated_say_s", "labels_of", "plan_script", "utterance_pools"]

REPO = Path(__file__).resolve().parents[2]
#: How long (s) after a help request ends it still counts as a need, unless the user speaks again.
NEED_HORIZON_S = 20.0
#: The scenarios of the real-input sessions (metadata ``plan`` and ``scenario``), in the
#: order a set's sessions take them (:mod:`helpcue_export.scenarios`).
PLANS = REAL_INPUT_SCENARIOS
#: The shortest pause (s) between two utterances of a script.
MIN_PAUSE_S = 0.6
#: Pause (s) between utterances in dense talk and calm runs, from one's end to the next's start.
DENSE_PAUSE_S = (2.0, 5.0)
#: A "never mind" comes this long (s) after the request it retracts ends...
RETRACT_AFTER_S = (0.6, 1.5)
#: ... a thank-you this long after (the help it thanks for takes a moment).
THANKS_AFTER_S = (2.5, 6.0)
#: The silence (s) after a request in ``silence_after_request``: longer than the need's horizon.
SILENCE_AFTER_REQUEST_S = (35.0, 80.0)


@dataclass(frozen=True)
class Said:
    """One scripted utterance: when it is said, its text and label (1 = a help request),
    and its role: ``help``, ``calm`` or a closer (``retract``, ``thanks``)."""

    start_s: float
    end_s: float
    text: str
    label: int
    role: str


@dataclass(frozen=True)
class Pools:
    """The texts a session of one split may say: help requests and calm remarks of the
    labelled utterance set, and the closers written for this project, all of that split."""

    split: str
    help: tuple[str, ...]
    calm: tuple[str, ...]
    closers: dict[str, tuple[str, ...]]

    def draw(self, role: str, rng: np.random.Generator) -> str:
        pool = self.help if role == "help" else self.calm if role == "calm" else self.closers[role]
        return pool[int(rng.integers(len(pool)))]


def utterance_pools(split: str) -> Pools:
    """The pools of ``split``: rows of ``data/text/utterances.csv`` of that split only
    (help: label 1, 2–18 words; calm: label 0, at most 18 words) and its closers
    (:func:`helpcue_export.scenarios.load_closers`)."""
    with (REPO / "data" / "text" / "utterances.csv").open(newline="", encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if r["split"] == split]
    help_ = tuple(sorted({r["text"] for r in rows if r["label"] == "1" and 2 <= len(r["text"].split()) <= 18}))
    calm = tuple(sorted({r["text"] for r in rows if r["label"] == "0" and len(r["text"].split()) <= 18}))
    return Pools(split, help_, calm, load_closers(split))


class _Script:
    """A script being written: each utterance placed at a time, its length what ``say_s``
    gives for its text; the script ends at the first that would not fit."""

    def __init__(self, duration_s: float, pools: Pools, say_s: Callable[[str], float],
                 rng: np.random.Generator) -> None:
        self.duration_s, self.pools, self.say_s, self.rng = duration_s, pools, say_s, rng
        self.said: list[Said] = []
        self.full = False

    def put(self, role: str, start_s: float) -> Said | None:
        text = self.pools.draw(role, self.rng)
        length = self.say_s(text)
        if self.said:
            start_s = max(start_s, self.said[-1].end_s + MIN_PAUSE_S)
        if start_s + length >= self.duration_s - 1.0:
            self.full = True
            return None
        s = Said(round(start_s, 3), round(start_s + length, 3), text, int(role == "help"), role)
        self.said.append(s)
        return s


def _sparse(kind: str, w: _Script) -> None:
    """The sparse plans: an utterance ~18 s apart (exponential(14) + 4 s)."""
    rng, duration = w.rng, w.duration_s
    t = float(rng.uniform(3.0, 15.0))
    while t < duration - 10.0 and not w.full:
        frac = t / duration
        if kind == "calm_then_help":
            p_help = 0.1 if frac < 0.5 else 0.6
        elif kind == "help_then_calm":
            p_help = 0.6 if frac < 0.5 else 0.1
        else:
            p_help = 0.4
        w.put("help" if rng.random() < p_help else "calm", t)
        gap = float(rng.exponential(14.0)) + 4.0
        if kind == "silent_stretches" and rng.random() < 0.35:
            gap += float(rng.uniform(60.0, 120.0))
        t += gap


def _conversation(kind: str, w: _Script) -> None:
    """The conversation scenarios (:mod:`helpcue_export.scenarios`), each utterance placed
    after the previous one's end."""
    rng = w.rng
    t = float(rng.uniform(2.0, 8.0))

    def pause() -> float:
        return float(rng.uniform(*DENSE_PAUSE_S))

    prev_help = False
    while not w.full:
        if kind == "dense":
            if prev_help and rng.random() < 0.3:
                role = CLOSER_KINDS[int(rng.integers(len(CLOSER_KINDS)))]
            else:
                role = "help" if rng.random() < 0.45 else "calm"
            s = w.put(role, t)
            prev_help = role == "help"
            t = (s.end_s if s else t) + pause()
        elif kind == "calm_runs":
            for _ in range(int(rng.integers(3, 9))):
                s = w.put("calm", t)
                t = (s.end_s if s else t) + pause()
            if rng.random() < 0.6:
                s = w.put("help", t)
                t = (s.end_s if s else t) + pause()
            else:
                t += float(rng.uniform(6.0, 20.0))
        elif kind == "retracted":
            if rng.random() < 0.4:
                s = w.put("help", t)
                if s is None:
                    break
                if rng.random() < 0.5:
                    s = w.put("retract", s.end_s + float(rng.uniform(*RETRACT_AFTER_S)))
                else:
                    s = w.put("thanks", s.end_s + float(rng.uniform(*THANKS_AFTER_S)))
            else:
                s = w.put("calm", t)
            t = (s.end_s if s else t) + float(rng.exponential(8.0)) + 3.0
        elif kind == "silence_after_request":
            role = "help" if rng.random() < 0.35 else "calm"
            s = w.put(role, t)
            t = (s.end_s if s else t) + (float(rng.uniform(*SILENCE_AFTER_REQUEST_S)) if role == "help"
                                          else float(rng.exponential(8.0)) + 3.0)
        elif kind == "calm_only":
            s = w.put("calm", t)
            t = (s.end_s if s else t) + float(rng.exponential(6.0)) + 2.0
        else:
            raise ValueError(f"unknown scenario {kind!r}")


def plan_script(scenario: str, duration_s: float, pools: Pools, say_s: Callable[[str], float],
                rng: np.random.Generator) -> list[Said]:
    """What the user of a session of ``scenario`` says, and when (:data:`PLANS`): texts
    drawn from ``pools`` (one split), each utterance as long as ``say_s`` says (espeak-ng's
    rendering when a session is made), none closer than :data:`MIN_PAUSE_S` to the one
    before, none ending within 1 s of the session's end."""
    if scenario not in PLANS:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {PLANS}")
    w = _Script(duration_s, pools, say_s, rng)
    if scenario == "never_speaks":
        return []
    if scenario in SPARSE_REAL_INPUT_SCENARIOS:
        _sparse(scenario, w)
    else:
        _conversation(scenario, w)
    return w.said


def labels_of(said: Sequence[Said], duration_s: float) -> tuple[LabelSpan, ...]:
    """The label rule: a help request (label 1) means *needs help* (level 3) from its
    start until the next utterance starts or :data:`NEED_HORIZON_S` after it ends,
    whichever comes first; everything else is ``flow``."""
    spans: list[LabelSpan] = []
    t = 0.0
    for i, s in enumerate(said):
        if s.label != 1:
            continue
        nxt = said[i + 1].start_s if i + 1 < len(said) else duration_s
        end = min(nxt, s.end_s + NEED_HORIZON_S, duration_s)
        if s.start_s > t:
            spans.append(LabelSpan(t, s.start_s, "flow"))
        if end > max(t, s.start_s):
            spans.append(LabelSpan(max(t, s.start_s), end, "3"))
        t = max(t, end)
    if t < duration_s:
        spans.append(LabelSpan(t, duration_s, "flow"))
    return tuple(_merged(spans))


def _merged(spans: Sequence[LabelSpan]) -> list[LabelSpan]:
    out: list[LabelSpan] = []
    for sp in spans:
        if out and out[-1].level == sp.level and out[-1].end_s == sp.start_s:
            out[-1] = LabelSpan(out[-1].start_s, sp.end_s, sp.level)
        else:
            out.append(sp)
    return out


def estimated_say_s(rate_wpm: int) -> Callable[[str], float]:
    """A length for a text without rendering it: its words at ``rate_wpm``, plus 0.15 s."""
    return lambda text: 0.15 + len(text.split()) * 60.0 / rate_wpm
