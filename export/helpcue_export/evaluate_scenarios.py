"""The evaluation per conversation scenario, with a collar around each spoken label change.

Every held-out session has a scenario (:mod:`helpcue_export.scenarios`; real-input and
simulated sessions are reported apart). For each scenario, and pooled over all, the
deployed engine's ticks (:func:`helpcue_export.evaluate.run_recording`) are scored:

* **the collar** (:data:`helpcue.scoring.metrics.CHANGE_COLLAR_S`, 1.5 s): ticks from the
  start of an utterance that changes the label until 1.5 s after its end (as heard) are
  not scored, since no causal system can know the change sooner. A label change that no
  utterance makes — a need that ends :data:`helpcue_export.real_input_scripts.NEED_HORIZON_S`
  after a request with no new speech, a simulated need that starts or ends in silence —
  has no collar: its ticks are scored (the horizon is a rule of the labels a system can
  learn; gaze is all a silent change offers). The pooled figures are given with the
  collar and on every tick.
* **F1** of the fusion's decision, of its language input alone (P(help) ≥ 0.5) and of
  always "needs help"; **false alarms**: the share of scored calm ticks each flags. Each
  F1 and false-alarm figure has ``kernel_bounds`` (:func:`helpcue.scoring.metrics.flip_bounds`:
  how far it can move on a machine whose kernels move the scores by ``KERNEL_DRIFT``).
* **delay to flag a request**: from the end (as heard: the transcript's end) of a request
  that starts a need to the first "needs help" tick; **delay to clear**: from the end of a
  calm remark (a closer too) that ends a need to the first "no help" tick; median, and
  how many never did before the next utterance (``missed``;
  :func:`helpcue.scoring.metrics.change_delays`). A change followed by the next utterance
  before any tick (a "never mind" 0.6 s after its request, at 1 Hz) cannot be followed
  and is left out of the delays (``label_changes.spoken_without_a_tick_to_follow``).

What was said, and when, is what the session's recording holds: for a real-input session
its transcript (what the server's speech stage heard, so a request it did not hear makes a
change without an utterance), for a simulated one its utterances. A change is made by the
utterance that starts nearest to it, from 0.5 s before to 1.5 s after
(:data:`helpcue.scoring.metrics.ATTRIBUTION_S`); where the recording says each
utterance's kind (the simulator's ``utterance_kinds``) a need starts only by a help kind
and ends only by a calm one (a real-input label changes only at an utterance's start, or
by the horizon).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from helpcue.inputs import Utterance
from helpcue.recordings.folders import Recording
from helpcue.recordings.labels import LEVELS, NEED_LEVELS
from helpcue.scoring.metrics import (
    ATTRIBUTION_S,
    CHANGE_COLLAR_S,
    bootstrap_f1_ci,
    bootstrap_f1_difference_ci,
    change_follow_times,
    changes_without_a_tick,
    collar_mask,
    delay_summary,
    flip_bounds,
    label_changes,
    prf_defined,
)

from helpcue_export.scenarios import CONVERSATION_SCENARIOS, SPARSE_REAL_INPUT_SCENARIOS, scenario_of

__all__ = ["ScenarioSession", "render_scenarios", "scenario_report"]

_MODELS = ("fusion", "language_alone", "always_help")
#: Utterance kinds (``data/text/utterances.csv``, the simulator's metadata) that ask for help.
HELP_KINDS = frozenset({"help_request", "clarification", "uncertainty"})
#: Bootstrap resamples of the intervals over sessions (seeded: the same report every run).
N_BOOT = 1000
_NEED_CODES = np.array([LEVELS.index(lv) for lv in sorted(NEED_LEVELS)])


@dataclass(frozen=True)
class ScenarioSession:
    """A held-out session for the per-scenario report: the recording and its ticks through
    the engine (:func:`helpcue_export.evaluate.run_recording`)."""

    recording: Recording
    run: dict[str, np.ndarray]

    @property
    def scenario(self) -> str:
        return scenario_of(self.recording.metadata)

    @property
    def said(self) -> tuple[tuple[float, float], ...]:
        """(start_s, end_s) of each utterance the recording holds, in time order."""
        return tuple((u.start_s, u.end_s) for u in self._utterances())

    @property
    def said_help(self) -> tuple[bool | None, ...] | None:
        """Whether each utterance is a help request (by its kind, where the recording's
        metadata has ``utterance_kinds``, as a simulated one does), else None."""
        kinds = self.recording.metadata.get("utterance_kinds")
        if not isinstance(kinds, list) or len(kinds) != len(self.recording.utterances):
            return None
        return tuple(str(k) in HELP_KINDS for k in kinds)  # in the utterances' start order, as :attr:`said`

    def _utterances(self) -> list[Utterance]:
        return sorted(self.recording.utterances, key=lambda u: u.start_s)


def _group(sessions: Sequence[ScenarioSession], threshold: float, *, collar_s: float | None) -> dict[str, Any]:
    """The scores of a group of sessions, pooled over their scored ticks and changes
    (every labelled tick when ``collar_s`` is None)."""
    ys, keeps, ps, langs, decs = [], [], [], [], []
    follow: dict[tuple[str, bool], list[float | None]] = {(m, up): [] for m in _MODELS[:2] for up in (True, False)}
    spoken = silent = no_tick = 0
    for s in sessions:
        r = s.run
        labelled = r["level"] >= 0
        changes = label_changes([(sp.start_s, sp.end_s, sp.level in NEED_LEVELS) for sp in s.recording.labels],
                                s.said, end_s=s.recording.duration_s, attribution_s=ATTRIBUTION_S,
                                said_help=s.said_help)
        spoken += sum(c.said is not None for c in changes)
        silent += sum(c.said is None for c in changes)
        no_tick += changes_without_a_tick(r["t_s"], changes)
        keep = labelled if collar_s is None else collar_mask(r["t_s"], changes, collar_s=collar_s) & labelled
        ys.append(np.isin(r["level"], _NEED_CODES)[keep])
        keeps.append(keep[labelled])
        ps.append(r["p_need"][keep])
        langs.append(r["language"][keep])
        decs.append(r["needs_help"].astype(bool)[keep])
        for model, dec in (("fusion", r["needs_help"].astype(bool)), ("language_alone", r["language"] >= 0.5)):
            for up in (True, False):
                follow[(model, up)] += change_follow_times(dec, r["t_s"], changes, to_need=up)
    y, p, lang, dec = _cat(ys, bool), _cat(ps, np.float64), _cat(langs, np.float64), _cat(decs, bool)
    groups = np.concatenate([np.full(len(part), i) for i, part in enumerate(ys)]) if ys else np.zeros(0, int)
    calm = ~y
    out: dict[str, Any] = {"sessions": len(sessions), "recordings": len(sessions), "ticks": int(y.size),
                           "ticks_in_collar": int((~_cat(keeps, bool)).sum()),
                           "need_ticks": int(y.sum()), "calm_ticks": int(calm.sum()),
                           "label_changes": {"spoken": spoken, "without_utterance": silent,
                                             "spoken_without_a_tick_to_follow": no_tick}}
    preds = {"fusion": dec, "language_alone": lang >= 0.5, "always_help": np.ones_like(y)}
    # always-help has no score near a threshold: its bounds are its figures (kept for every figure alike)
    scores = {"fusion": (p, threshold), "language_alone": (lang, 0.5), "always_help": (np.ones(y.size), 0.5)}
    for model in _MODELS:
        pred = preds[model]
        m: dict[str, Any] = dict(prf_defined(y, pred))
        m["false_alarm_rate"] = float(pred[calm].mean()) if calm.any() else None
        if model in scores and y.size:
            score, th = scores[model]
            m["kernel_bounds"] = flip_bounds(y, score, th)
        out[model] = m
    if len(sessions) >= 2 and y.any() and dec.any():
        # paired over sessions, as the guard rails read it (helpcue_export.stage2.guard_rails)
        out["fusion_f1_ci95"] = list(bootstrap_f1_ci(y, dec, groups, n_boot=N_BOOT))
        out["fusion_minus_language_f1_ci95"] = list(bootstrap_f1_difference_ci(y, dec, lang >= 0.5, groups,
                                                                               n_boot=N_BOOT))
    out["flag"] = {m: delay_summary(follow[(m, True)]) for m in _MODELS[:2]}
    out["clear"] = {m: delay_summary(follow[(m, False)]) for m in _MODELS[:2]}
    return out


def _cat(parts: list[np.ndarray], dtype: Any) -> np.ndarray:
    return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype=dtype)


def scenario_report(sessions: Sequence[ScenarioSession], *, threshold: float,
                    collar_s: float = CHANGE_COLLAR_S) -> dict[str, Any]:
    """Every scenario of ``sessions`` apart (``kinds``: ``sparse``, the real-input sparse
    plans, then the conversation scenarios, :mod:`helpcue_export.scenarios`) and ``pooled``
    with the collar (``collar``) and on every tick (``every_tick``; its delays are the
    same); ``threshold`` is the fusion's (for the kernel bounds)."""
    order = ["sparse", *SPARSE_REAL_INPUT_SCENARIOS, *CONVERSATION_SCENARIOS]
    kinds = sorted({s.scenario for s in sessions}, key=lambda k: (order.index(k) if k in order else len(order), k))
    return {
        "collar_s": collar_s,
        "attribution_s": ATTRIBUTION_S,
        "kinds": {k: _group([s for s in sessions if s.scenario == k], threshold, collar_s=collar_s) for k in kinds},
        "pooled": {"collar": _group(sessions, threshold, collar_s=collar_s),
                   "every_tick": _group(sessions, threshold, collar_s=None)},
    }


def _f(v: Any, digits: int = 2) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _delay(d: dict[str, Any]) -> str:
    if not d["events"]:
        return "—"
    median = "never" if d["median_s"] is None else f"{d['median_s']:.1f} s"
    return f"{median} ({d['missed']} of {d['events']} missed)"


def render_scenarios(rep: dict[str, Any]) -> list[str]:
    """The per-scenario table (markdown lines): each scenario, then the pooled rows."""
    lines = [f"Per scenario, ticks from the start of an utterance that changes the label until "
             f"{rep['collar_s']:g} s after its end not scored (a change no utterance makes, such as the "
             "need's timeout, is scored). Flag: from a request's end (as heard) to the first \"needs help\"; "
             "clear: from the end of a calm remark after a request to the first \"no help\"; missed = not "
             "before the next utterance (a change with no tick before it is left out).", "",
             "| scenario | sessions | scored ticks (need) | fusion F1 | language alone F1 | always-help F1 | "
             "false alarms: fusion / language | flag: fusion | flag: language | clear: fusion | clear: language |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = [*rep["kinds"].items(), ("all, with the collar", rep["pooled"]["collar"]),
            ("all, every tick", rep["pooled"]["every_tick"])]
    for name, g in rows:
        lines.append(
            f"| {name} | {g['sessions']} | {g['ticks']} ({g['need_ticks']}) | {_f(g['fusion']['f1'])} | "
            f"{_f(g['language_alone']['f1'])} | {_f(g['always_help']['f1'])} | "
            f"{_f(g['fusion']['false_alarm_rate'])} / {_f(g['language_alone']['false_alarm_rate'])} | "
            f"{_delay(g['flag']['fusion'])} | {_delay(g['flag']['language_alone'])} | "
            f"{_delay(g['clear']['fusion'])} | {_delay(g['clear']['language_alone'])} |")
    return lines
