"""Speech of the simulator's conversation scenarios (``docs/simulator.md`` §3b).

The paper-calibrated ``sparse`` participants talk as :func:`helpcue_export.simulate_speech.plan_speech`
plans. The conversation scenarios (:mod:`helpcue_export.scenarios`) keep the need levels
(the labels) and the Wizard-of-Oz exchanges, and make the talk **follow the labels**, as
real task dialogue does: calm kinds (``acknowledgement``, ``statement``) in calm time
(Flow, levels 0 and 1), help kinds (``clarification``, ``uncertainty``; ``help_request``
when asking the robot) in need time (levels 2 and 3), and a closer (``data/text/closers.csv``)
said at the moment a need ends — a thank-you after a need the robot answered, "never
mind" after one it did not — except where the scenario is the need ending in silence:

* ``dense``: an utterance every ``dense_pause_s`` (2–5 s from one's end to the next's
  start) throughout;
* ``calm_runs``: in calm time runs of ``calm_run_len`` (3–8) remarks ``dense_pause_s``
  apart, ``calm_run_quiet_s`` (6–20 s) of quiet between runs; in need time the request or
  one help remark only;
* ``retracted``: every request is closed at once: "never mind" ``retract_after_s`` after it
  (with ``retract_p``; the robot has not answered) or a thank-you ``thanks_after_reply_s``
  after the robot's reply; **the level-3 stay ends at the whole second in which the closer
  starts** (the rest of it becomes Flow: with ``calm_only``, the only scenarios that
  change the labels the need process drew);
  sparse calm and help self-talk (the paper's rates) elsewhere;
* ``silence_after_request``: after the robot answers a request the user says nothing for
  the rest of the need and ``silence_after_request_s`` (35–80 s) more; no closer; sparse
  self-talk elsewhere;
* ``calm_only``: calm remarks only, ``calm_only_pause_min_s`` + exponential
  (``calm_only_pause_mean_s``) apart, in need time too; these participants never reach
  level 3 (a verbal request, which they never make), as silent participants do not.

Nothing overlaps (an event that would is moved past the speech in its way or dropped), and
nothing runs past the session's end.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from helpcue_export.simulate_params import SimulatorParams
from helpcue_export.simulate_speech import SpeechPlan, UtteranceBank, add_encouragement, say_s

__all__ = ["NEED_LEVEL_INDICES", "plan_conversation"]

#: Indices of the binary target's levels (2 and 3) in helpcue.recordings.labels.LEVELS.
NEED_LEVEL_INDICES = (3, 4)
_FLOW, _LEVEL_3 = 0, 4
_CALM_KINDS = ("acknowledgement", "statement")
_HELP_KINDS = ("clarification", "uncertainty")


class _Talk:
    """Places the user's utterances one after another (never overlapping what is planned)."""

    def __init__(self, plan: SpeechPlan, duration_s: float, rate: float, talkativeness: float, bank: UtteranceBank,
                 closers: Mapping[str, tuple[str, ...]], p: SimulatorParams, rng: np.random.Generator) -> None:
        self.plan, self.duration_s, self.rate, self.bank, self.closers = plan, duration_s, rate, bank, closers
        self.talkativeness, self.p, self.rng = talkativeness, p, rng

    def text(self, kind: str) -> str:
        if kind in self.closers:
            pool = self.closers[kind]
            return pool[int(self.rng.integers(len(pool)))]
        return self.bank.draw(kind, self.rng)

    def say(self, kind: str, start_s: float, *, move: bool = False, until_s: float | None = None) -> float | None:
        """Say a text of ``kind`` at ``start_s`` (moved past speech in its way when ``move``);
        its end, or None when it does not fit (before ``until_s`` and the session's end)."""
        text = self.text(kind)
        length = say_s(text, self.rate, self.p)
        if move:
            for _ in range(4):
                if self.plan.free(start_s, start_s + length):
                    break
                start_s = 0.3 + max(e for s, e, *_ in self.plan.user + self.plan.robot
                                    if s < start_s + length and e > start_s)
        end = start_s + length
        if end > min(self.duration_s, until_s if until_s is not None else math.inf):
            return None
        if not self.plan.free(start_s, end):
            return None
        self.plan.user.append((start_s, end, text, kind))
        return end

    def kind(self, need: bool) -> str:
        kinds, probs = (_HELP_KINDS, self.p.conversation_help_kind_p) if need else (
            _CALM_KINDS, self.p.conversation_calm_kind_p)
        return kinds[int(self.rng.choice(len(kinds), p=np.array(probs)))]

    def pause(self) -> float:
        return float(self.rng.uniform(*self.p.dense_pause_s))

    def fill(self, a: float, b: float, level: int, *, every: str) -> None:
        """Talk over [a, b) at ``level`` (help kinds in need levels, else calm kinds):
        ``dense`` (an utterance every pause), ``runs`` (calm runs) or ``sparse`` (Poisson
        at the paper's self-talk rate of the level; level 3's is level 2's)."""
        rng, p = self.rng, self.p
        need = level in NEED_LEVEL_INDICES
        if every == "sparse":
            rate = p.talk_rate_per_min[min(level, _LEVEL_3 - 1)]
            count = int(rng.poisson(rate * self.talkativeness * (b - a) / 60.0))
            for start in np.sort(rng.uniform(a, b, count)).tolist():
                self.say(self.kind(need), start, until_s=b)
            return
        t = max(a, self.last_end_before(b) + self.pause())
        while t < b:
            n = int(rng.integers(p.calm_run_len[0], p.calm_run_len[1] + 1)) if every == "runs" else 1
            for _ in range(n):
                end = self.say(self.kind(need), t, until_s=b)
                t = (end if end is not None else t) + self.pause()
                if t >= b:
                    break
            if every == "runs":
                t += float(rng.uniform(*p.calm_run_quiet_s))

    def last_end_before(self, t: float) -> float:
        ends = [e for s, e, *_ in self.plan.user + self.plan.robot if s < t]
        return max(ends) if ends else -math.inf

    def exchange(self, a: float, b: float, scenario: str) -> tuple[float, bool]:
        """A level-3 stay [a, b): look at the robot, ask, and (unless retracted at once) the
        robot answers. Returns where the user's next speech may start and whether the
        robot answered."""
        p, rng, plan = self.p, self.rng, self.plan
        ask = a + float(rng.uniform(*p.request_lead_gaze_s))
        kind = "help_request" if rng.random() < p.request_help_p else "clarification"
        ask_end = self.say(kind, ask, move=True)
        if ask_end is None:
            return b, False
        ask_start = plan.user[-1][0]
        look = ask_start - 0.3 if ask_start > ask else a
        if scenario == "retracted" and rng.random() < p.retract_p:
            plan.robot_looks.append((look, ask_end))
            return ask_end, False
        reply = ask_end + float(rng.uniform(*p.robot_latency_s))
        reply_end = reply + p.robot_reply_median_s * math.exp(p.robot_reply_log_sd * rng.standard_normal())
        if reply_end > self.duration_s or not plan.free(reply, reply_end):
            plan.robot_looks.append((look, ask_end))
            return ask_end, False
        plan.robot.append((reply, reply_end, "reply"))
        looks_on = rng.random() < p.look_at_speaking_robot_p
        plan.robot_looks.append((look, reply_end + float(rng.uniform(0.0, 0.5)) if looks_on else ask_end))
        return reply_end, True


def _runs(spans: list[tuple[int, int, int]]) -> list[tuple[int, int, bool]]:
    """Maximal runs (start_s, end_s, need) of need (levels 2–3) or calm spans."""
    out: list[tuple[int, int, bool]] = []
    for a, b, lv in spans:
        need = lv in NEED_LEVEL_INDICES
        if out and out[-1][2] == need:
            out[-1] = (out[-1][0], b, need)
        else:
            out.append((a, b, need))
    return out


def plan_conversation(
    spans: list[tuple[int, int, int]],
    duration_s: float,
    *,
    scenario: str,
    rate_words_per_s: float,
    talkativeness: float,
    bank: UtteranceBank,
    closers: Mapping[str, tuple[str, ...]],
    params: SimulatorParams,
    rng: np.random.Generator,
) -> tuple[SpeechPlan, list[tuple[float, float, int]]]:
    """The speech of a participant of a conversation ``scenario`` over the level ``spans``
    (start_s, end_s, level index), and the spans as they stand after it (``retracted``
    cuts level-3 stays at their closer; for the others they are ``spans``)."""
    if scenario not in _EVERY:
        raise ValueError(f"expected a conversation scenario in {tuple(_EVERY)}, got {scenario!r}")
    p = params
    plan = SpeechPlan()
    talk = _Talk(plan, duration_s, rate_words_per_s, talkativeness, bank, closers, p, rng)
    every = _EVERY[scenario]
    out: list[tuple[float, float, int]] = []
    quiet_until = -math.inf
    prev_need = had_three = False
    for a0, b0, lv in spans:
        a, b = max(float(a0), out[-1][1] if out else 0.0), float(b0)
        if a >= b:
            continue
        need = lv in NEED_LEVEL_INDICES
        if scenario == "calm_only":
            t = max(a, talk.last_end_before(b) + p.calm_only_pause_min_s)
            while t < b:
                end = talk.say(talk.kind(False), t, until_s=b)
                t = (end if end is not None else t) + p.calm_only_pause_min_s + float(
                    rng.exponential(p.calm_only_pause_mean_s))
            out.append((a, b, lv))
            continue
        start = max(a, quiet_until)
        if prev_need and not need and every != "sparse":
            # The need ends here, and the user says so: a thank-you after a need the robot
            # was asked about, else "never mind".
            end = talk.say("thanks" if had_three else "retract", a, move=True)
            start = max(start, end if end is not None else a)
        if need and not prev_need:
            had_three = False
        prev_need = need
        if lv == _LEVEL_3:
            had_three = True
            nxt, answered = talk.exchange(a, b, scenario)
            if scenario == "retracted":
                lag = p.thanks_after_reply_s if answered else p.retract_after_s
                if talk.say("thanks" if answered else "retract", nxt + float(rng.uniform(*lag))) is not None:
                    cut = float(math.floor(plan.user[-1][0]))  # labels stay in whole seconds
                    out += [(a, cut, lv), (cut, max(b, cut), _FLOW)]
                    prev_need = False
                    continue
            elif scenario == "silence_after_request":
                quiet_until = max(b, nxt) + float(rng.uniform(*p.silence_after_request_s))
            elif every == "dense":
                talk.fill(nxt, b, lv, every="dense")
        elif every == "runs" and need:
            talk.say(talk.kind(True), a + float(rng.uniform(*p.request_lead_gaze_s)), until_s=b)
        elif start < b:
            talk.fill(start, b, lv, every=every)
        out.append((a, b, lv))
    add_encouragement(plan, out, duration_s, p, rng)
    plan.user.sort()
    plan.robot.sort()
    plan.robot_looks.sort()
    return plan, _merged(out)


#: How each conversation scenario talks outside its requests (:meth:`_Talk.fill`).
_EVERY = {"dense": "dense", "calm_runs": "runs", "retracted": "sparse", "silence_after_request": "sparse",
          "calm_only": "sparse"}


def _merged(spans: list[tuple[float, float, int]]) -> list[tuple[float, float, int]]:
    out: list[tuple[float, float, int]] = []
    for a, b, lv in spans:
        if b <= a:
            continue
        if out and out[-1][2] == lv and out[-1][1] == a:
            out[-1] = (out[-1][0], b, lv)
        else:
            out.append((a, b, lv))
    return out
