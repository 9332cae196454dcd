"""Speech part of the session simulator: what the user says when, and when the robot answers.

Utterance texts come from the labelled utterance set ``data/text/utterances.csv``
(columns ``text,label,source,group,split,kind``; ``kind`` is one of :data:`KINDS`).
A participant draws only from rows of its own ``split``: held-out participants
(``split="heldout"``) never say a sentence that training participants (``split="train"``)
can say, so the fusion model is never evaluated on text the text model trained on.

Per level: Poisson self-talk with a level-dependent rate and kind mix; in level 3 an
exchange with the robot (look at it, ask, Wizard-of-Oz reply, optional acknowledgement),
repeated while the level lasts. Utterance duration = onset + words / speaking rate.
Nothing overlaps: an event that would overlap earlier speech (user's or robot's) is dropped.
"""

from __future__ import annotations

import csv
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from helpcue.errors import InputError
from helpcue.inputs import MAX_TEXT_CHARS

from helpcue_export.simulate_params import SimulatorParams

__all__ = ["KINDS", "SpeechPlan", "UtteranceBank", "add_encouragement", "load_utterance_bank", "plan_speech", "say_s"]

#: Utterance kinds of ``utterances.csv``, in the column order of ``talk_kind_p``.
KINDS: tuple[str, ...] = ("help_request", "clarification", "uncertainty", "acknowledgement", "statement")
#: Where to look when a split has no utterance of a kind (same split only).
_FALLBACK: dict[str, tuple[str, ...]] = {
    "help_request": ("clarification", "uncertainty"),
    "clarification": ("help_request", "uncertainty"),
    "uncertainty": ("clarification", "statement"),
    "acknowledgement": ("statement",),
    "statement": ("acknowledgement", "uncertainty"),
}
_LEVEL_3 = 4  # index of level "3" in helpcue.recordings.labels.LEVELS


@dataclass(frozen=True)
class UtteranceBank:
    """Texts of one split, by kind, and the sha256 of the CSV they came from."""

    split: str
    texts: dict[str, tuple[str, ...]]
    sha256: str

    def draw(self, kind: str, rng: np.random.Generator) -> str:
        """A uniformly drawn text of ``kind`` (or of its fallback kind in the same split)."""
        for k in (kind, *_FALLBACK[kind]):
            pool = self.texts.get(k, ())
            if pool:
                return pool[int(rng.integers(len(pool)))]
        raise InputError(
            f"split {self.split!r} has no utterance of kind {kind!r} or its fallbacks {_FALLBACK[kind]}",
            field="utterances_csv",
        )


def load_utterance_bank(path: Path, split: str) -> UtteranceBank:
    """Read the rows of ``split`` from an utterances CSV (see the module docstring)."""
    name = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise InputError("no such file (build data/text/utterances.csv first)", field=name) from None
    lines = raw.decode("utf-8-sig").splitlines()
    reader = csv.DictReader(lines)
    missing = {"text", "split", "kind"} - set(reader.fieldnames or ())
    if missing:
        raise InputError(f"missing columns {sorted(missing)}", field=f"{name}:1")
    texts: dict[str, list[str]] = {}
    for row in reader:
        if row["split"].strip() != split:
            continue
        kind, text = row["kind"].strip(), " ".join(row["text"].split())
        if kind not in KINDS:
            raise InputError(f"expected a kind in {KINDS}, got {kind!r}", field=f"{name}:{reader.line_num}:kind")
        if text and len(text) <= MAX_TEXT_CHARS:
            texts.setdefault(kind, []).append(text)
    if not texts:
        raise InputError(f"no utterances with split {split!r}", field=f"{name}:split")
    digest = hashlib.sha256(raw).hexdigest()
    return UtteranceBank(split, {k: tuple(sorted(set(v))) for k, v in texts.items()}, digest)


@dataclass
class SpeechPlan:
    """A participant's speech events and the intervals in which they look at the robot."""

    user: list[tuple[float, float, str, str]] = field(default_factory=list)  # start, end, text, kind
    robot: list[tuple[float, float, str]] = field(default_factory=list)  # start, end, reason
    robot_looks: list[tuple[float, float]] = field(default_factory=list)

    def free(self, a: float, b: float) -> bool:
        """True if [a, b) overlaps no speech already planned (user's or robot's)."""
        return all(b <= s or a >= e for s, e, *_ in self.user) and all(b <= s or a >= e for s, e, _ in self.robot)


def say_s(text: str, rate_words_per_s: float, p: SimulatorParams) -> float:
    """How long saying ``text`` takes (s): the onset plus its words at the participant's rate."""
    return p.speech_onset_s + len(text.split()) / rate_words_per_s


def plan_speech(
    spans: list[tuple[int, int, int]],
    duration_s: float,
    *,
    speaks: bool,
    talkativeness: float,
    rate_words_per_s: float,
    bank: UtteranceBank | None,
    params: SimulatorParams,
    rng: np.random.Generator,
) -> SpeechPlan:
    """Plan user and robot speech over the level ``spans`` (start_s, end_s, level index)."""
    p = params
    plan = SpeechPlan()
    if speaks and bank is not None:
        for a, b, lv in spans:
            if lv == _LEVEL_3:
                _exchanges(plan, float(a), float(b), duration_s, rate_words_per_s, bank, p, rng)
            count = int(rng.poisson(p.talk_rate_per_min[lv] * talkativeness * (b - a) / 60.0))
            for start in np.sort(rng.uniform(a, b, count)).tolist():
                kind = KINDS[int(rng.choice(len(KINDS), p=np.array(p.talk_kind_p[lv])))]
                text = bank.draw(kind, rng)
                end = start + say_s(text, rate_words_per_s, p)
                if end <= duration_s and plan.free(start, end):
                    plan.user.append((start, end, text, kind))
    add_encouragement(plan, spans, duration_s, p, rng)
    plan.user.sort()
    plan.robot.sort()
    plan.robot_looks.sort()
    return plan


def add_encouragement(plan: SpeechPlan, spans: Sequence[tuple[float, float, int]], duration_s: float,
                      p: SimulatorParams, rng: np.random.Generator) -> None:
    """Unprompted encouragement from the robot, outside level 3, where nothing else is said."""
    in_three = [(a, b) for a, b, lv in spans if lv == _LEVEL_3]
    n_enc = int(rng.poisson(p.encouragement_per_min * duration_s / 60.0))
    for start in np.sort(rng.uniform(0.0, duration_s, n_enc)).tolist():
        end = start + p.encouragement_median_s * math.exp(0.4 * rng.standard_normal())
        if end <= duration_s and plan.free(start, end) and all(end <= a or start >= b for a, b in in_three):
            plan.robot.append((start, end, "encouragement"))
            if rng.random() < p.look_at_speaking_robot_p:
                plan.robot_looks.append((start + rng.uniform(0.2, 0.6), end + rng.uniform(0.0, 0.5)))


def _exchanges(
    plan: SpeechPlan,
    a: float,
    b: float,
    duration_s: float,
    rate_words_per_s: float,
    bank: UtteranceBank,
    p: SimulatorParams,
    rng: np.random.Generator,
) -> None:
    """Level 3 over [a, b): look at the robot, ask, get a reply, maybe acknowledge; repeat.

    The first request of a span is always made (moved past any speech in its way, and
    allowed to end after ``b``): level 3 is by definition a verbal request.
    """
    t, first = a, True
    while t < b:
        look_start = t
        ask_start = t + rng.uniform(*p.request_lead_gaze_s)
        kind = "help_request" if rng.random() < p.request_help_p else "clarification"
        text = bank.draw(kind, rng)
        say = say_s(text, rate_words_per_s, p)
        for _ in range(4 if first else 0):
            if plan.free(ask_start, ask_start + say):
                break
            ask_start = 0.3 + max(e for s, e, *_ in plan.user + plan.robot if s < ask_start + say and e > ask_start)
            look_start = ask_start - 0.3
        ask_end = ask_start + say
        if ask_end > (duration_s if first else min(b, duration_s)) or not plan.free(ask_start, ask_end):
            return
        first = False
        plan.user.append((ask_start, ask_end, text, kind))
        reply_start = ask_end + rng.uniform(*p.robot_latency_s)
        reply_end = reply_start + p.robot_reply_median_s * math.exp(p.robot_reply_log_sd * rng.standard_normal())
        if reply_end > duration_s or not plan.free(reply_start, reply_end):
            plan.robot_looks.append((look_start, ask_end))
            return
        plan.robot.append((reply_start, reply_end, "reply"))
        if rng.random() < p.look_at_speaking_robot_p:
            plan.robot_looks.append((look_start, reply_end + rng.uniform(0.0, 0.5)))
        else:
            plan.robot_looks.append((look_start, ask_end))
        t = reply_end
        if rng.random() < p.acknowledge_p:
            ack = bank.draw("acknowledgement", rng)
            ack_start = reply_end + rng.uniform(0.2, 0.8)
            ack_end = ack_start + say_s(ack, rate_words_per_s, p)
            if ack_end <= duration_s and plan.free(ack_start, ack_end):
                plan.user.append((ack_start, ack_end, ack, "acknowledgement"))
                t = ack_end
        t += rng.uniform(3.0, 8.0)  # the user tries the robot's advice before asking again
