"""Stage 2 of training on DS1: participant-grouped cross-validation, calibration, the
decision threshold for a false-alarm budget, and the baselines every result is shown with.

Everything here is chosen on the *training* participants only: out-of-fold predictions
of a grouped K-fold (each participant's rows in exactly one fold) stand in for people the
model has not seen. Held-out participants are scored once, at the end, by the caller.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from helpcue.fusion_input import FeatureLayout
from helpcue.recordings.labels import LEVELS
from helpcue.scoring.metrics import labelled_report

from helpcue_export import fusion_models
from helpcue_export.fusion_models import FusionSpec
from helpcue_export.train_fusion import DS1, ForestSpec, help_target, stack

__all__ = ["FUSION_INPUTS", "MIN_FUSION_PARTICIPANTS", "CrossValidation", "calibration_f1", "cross_validate",
           "ds1_report", "fit_final", "guard_rails", "inputs_of"]

#: Fewer training participants than this cannot train a fusion model worth shipping.
MIN_FUSION_PARTICIPANTS = 8
#: Language alone says "needs help" at this P(help) (the paper's reading of a component).
LANGUAGE_THRESHOLD = 0.5
#: What a fusion model may read: every feature of its layout, or the language features
#: alone (the gaze columns are held at 0 in training, so no tree splits on them and P(need)
#: does not change with gaze; the model keeps the same inputs and ONNX graph shape).
FUSION_INPUTS = ("gaze_and_language", "language")


def inputs_of(x: np.ndarray, inputs: str, layout: FeatureLayout) -> np.ndarray:
    """``x`` (rows of ``layout``) as a model with ``inputs`` is trained on: for
    ``"language"`` a copy with the gaze columns at 0."""
    if inputs not in FUSION_INPUTS:
        raise ValueError(f"fusion inputs must be one of {FUSION_INPUTS}, got {inputs!r}")
    if inputs == "gaze_and_language":
        return x
    out = np.array(x, copy=True)
    out[:, np.concatenate(layout.modality_columns[:2])] = 0.0
    return out


@dataclass(frozen=True)
class CrossValidation:
    """Out-of-fold results of one fusion design on the training participants."""

    folds: int
    folds_note: str
    p_raw: np.ndarray
    calibration: tuple[float, float]
    threshold: float
    report: dict[str, Any]


def _calm(levels: np.ndarray) -> np.ndarray:
    return ~help_target(levels).astype(bool)


def cross_validate(ds1s: Sequence[DS1], *, layout: FeatureLayout, spec: FusionSpec,
                   forest: ForestSpec, target: str, folds: int, budget: float, seed: int,
                   sources: Sequence[str] | None = None, kinds: Sequence[str] | None = None, repeat: int = 0,
                   inputs: str = "gaze_and_language") -> CrossValidation:
    """Grouped K-fold out-of-fold P(need), then calibration and threshold fitted on them.

    The *calibration participants* are the real-input ones when ``sources`` names any
    (``"real_input"``), else all: Platt scaling is fitted on their out-of-fold predictions,
    and the threshold is the one with the best F1 on them among those that flag at most
    ``budget`` of every training participant's calm ticks, and of the calm ticks of the
    calibration participants of each scenario kind (``kinds``, one per recording, e.g.
    ``dense``: a robot must not interrupt dense talk more than sparse) (ties: the higher
    threshold, fewer interruptions). The simulator teaches the gaze models' mechanics; it is not
    evidence of how often a real user is interrupted. The report (with baselines) is at
    that threshold, pooled and per source. ``repeat`` > 0 deals the participants to the
    folds in another (seeded) order, for repeated cross-validation. ``inputs``: what the
    model reads (:data:`FUSION_INPUTS`, :func:`inputs_of`).
    """
    from sklearn.model_selection import GroupKFold

    x, levels, groups = stack(ds1s, layout)
    x = inputs_of(x, inputs, layout)
    y = help_target(levels)
    n_groups = len(np.unique(groups))
    k = min(folds, n_groups)
    note = f"{k} folds" if k == folds else f"{k} folds: only {n_groups} training participants (asked for {folds})"
    oof = np.zeros(len(y))
    order = groups if repeat == 0 else np.random.default_rng(repeat).permutation(n_groups)[groups]
    for i, (tr, te) in enumerate(GroupKFold(n_splits=k).split(x, y, order)):
        model = fusion_models.fit_fusion(x[tr], y[tr], spec, seed + i, forest=forest,
                                         levels=levels[tr] if target == "levels" else None)
        oof[te] = fusion_models.raw_p_need(model, x[te], target)
    src = np.asarray(list(sources) if sources is not None else ["training"] * len(ds1s))[groups]
    cal = src == "real_input" if np.any(src == "real_input") else np.ones(len(y), dtype=bool)
    a, b = fusion_models.fit_platt(oof[cal], y[cal])
    p = fusion_models.platt(oof, a, b)
    kind_of = np.asarray(list(kinds) if kinds is not None else [""] * len(ds1s))[groups]
    kind_groups = [cal & (kind_of == k) for k in sorted(set(kind_of[cal].tolist())) if k]
    threshold = fusion_models.threshold_under_budget(p, y.astype(bool), _calm(levels), budget, cal,
                                                     groups=kind_groups)
    report = ds1_report(ds1s, p, threshold, layout)
    report["calibration_participants"] = "real_input" if np.any(src == "real_input") else "all"
    # The strongest language-only rival: the language component with a threshold of its
    # own, chosen the same way (best F1 on the calibration participants within the budget).
    lang = np.concatenate([d.components[d.labelled, 2] for d in ds1s]).astype(np.float64)
    lt = fusion_models.threshold_under_budget(lang, y.astype(bool), _calm(levels), budget, cal)
    report["language_tuned"] = {"threshold": lt, **labelled_report(
        y[cal].astype(bool), lang[cal] >= lt, lang[cal], lang[cal] >= LANGUAGE_THRESHOLD,
        np.zeros(int(cal.sum())), groups[cal], n_boot=0)["fusion"],
        "fusion_on_same_participants": labelled_report(y[cal].astype(bool), p[cal] >= threshold, p[cal],
                                                       lang[cal] >= LANGUAGE_THRESHOLD, np.zeros(int(cal.sum())),
                                                       groups[cal], n_boot=0)["fusion"]}
    if sources is not None:
        report["by_source"] = {}
        for name in sorted(set(sources)):
            keep = [i for i, s in enumerate(sources) if s == name]
            rows = np.isin(groups, keep)
            report["by_source"][name] = ds1_report([ds1s[i] for i in keep], p[rows], threshold, layout)
    return CrossValidation(k, note, oof, (a, b), threshold, report)


def fit_final(ds1s: Sequence[DS1], *, layout: FeatureLayout, spec: FusionSpec,
              forest: ForestSpec, target: str, seed: int, inputs: str = "gaze_and_language") -> Any:
    """The model on every training row."""
    x, levels, _groups = stack(ds1s, layout)
    x = inputs_of(x, inputs, layout)
    return fusion_models.fit_fusion(x, help_target(levels), spec, seed, forest=forest,
                                    levels=levels if target == "levels" else None)


def calibration_f1(cv: CrossValidation) -> float:
    """Out-of-fold F1 on the calibration participants (the real-input ones when there are
    any, else all): what the choice between fusion inputs is made on."""
    rep = cv.report.get("by_source", {}).get("real_input") if cv.report["calibration_participants"] == "real_input" \
        else None
    f1 = (rep or cv.report)["fusion"]["f1"]
    return float(f1) if f1 is not None else 0.0


def ds1_report(ds1s: Sequence[DS1], p_need: np.ndarray, threshold: float, layout: FeatureLayout) -> dict[str, Any]:
    """:func:`helpcue.scoring.metrics.labelled_report` of P(need) for the labelled ticks of
    ``ds1s`` (in :func:`stack` order), with the language component and its baselines."""
    _x, levels, groups = stack(ds1s, layout)
    t_s = np.concatenate([d.t_s[d.labelled] for d in ds1s])
    lang = np.concatenate([d.components[d.labelled, 2] for d in ds1s])
    need = help_target(levels).astype(bool)
    return labelled_report(need, np.asarray(p_need) >= threshold, p_need, lang >= LANGUAGE_THRESHOLD, t_s, groups)


def level_names(levels: np.ndarray) -> list[str]:
    return [LEVELS[int(v)] for v in levels]


#: Fewest held-out participants of a scenario kind whose figures can refuse a bundle.
MIN_KIND_PARTICIPANTS = 3


def guard_rails(heldout: dict[str, dict[str, Any]], *, budget: float, min_gain_over_always: float = 0.0
                ) -> dict[str, Any]:
    """Whether a bundle may be written, from its held-out reports (:func:`ds1_report` or
    ``evaluate_engine`` results, one per held-out set, or per scenario kind of a set:
    ``"real_input/dense"``): on every one its fusion must beat always-help (by more than
    ``min_gain_over_always``), must not be worse than language alone, and must not flag
    more than ``budget`` of its calm ticks. "Worse" is judged on the paired 95 % interval
    over held-out participants of F1(fusion) − F1(language alone) when the report has one:
    an interval wholly below 0 refuses the bundle; a lower F1 whose interval reaches 0 (a
    difference the held-out participants cannot tell from chance) is a warning, recorded
    in the manifest. Without an interval any lower F1 refuses. A report with no tick that
    needs help (a kind whose users never ask) is judged on its false alarms only.

    A scenario kind held out in fewer than :data:`MIN_KIND_PARTICIPANTS` participants (a
    lab's own few recordings: one person's dense talk) cannot be told from that person; what
    would refuse it is a warning instead, saying so. Whole sets are always judged strictly."""
    reasons: list[str] = []
    warnings: list[str] = []
    for name, rep in heldout.items():
        refuse, warn = _judge(name, rep, budget, min_gain_over_always)
        n = rep.get("recordings")
        if "/" in name and isinstance(n, int) and n < MIN_KIND_PARTICIPANTS:
            warn += [f"{r} (a warning: this kind is held out in {n} participant{'s' if n != 1 else ''}, "
                     f"fewer than {MIN_KIND_PARTICIPANTS})" for r in refuse]
            refuse = []
        reasons += refuse
        warnings += warn
    return {"passed": not reasons, "reasons": reasons, "warnings": warnings, "budget": budget}


def _judge(name: str, rep: dict[str, Any], budget: float, min_gain_over_always: float) -> tuple[list[str], list[str]]:
    """What would refuse a bundle in one held-out report, and what only warns (see :func:`guard_rails`)."""
    reasons: list[str] = []
    warnings: list[str] = []
    f = rep["fusion"]["f1"]
    lang = rep["language_alone"]["f1"]
    always = rep["always_help"]["f1"]
    fa = rep["fusion"]["false_alarm_rate"]
    if fa is not None and fa > budget:
        reasons.append(f"{name}: the threshold flags {100 * fa:.1f} % of calm ticks, over the "
                       f"{100 * budget:.0f} % budget")
    if not always:  # no tick needs help: nothing to find, only false alarms to avoid
        return reasons, warnings
    if f is None:
        reasons.append(f"{name}: the fusion's F1 is undefined (it never says 'needs help', or no tick needs help)")
        return reasons, warnings
    if lang is not None and f < lang:
        ci = rep.get("fusion_minus_language_f1_ci95")
        if ci is None or ci[1] < 0:
            where = "" if ci is None else f"; paired 95 % interval of the difference [{ci[0]:+.3f}, {ci[1]:+.3f}]"
            reasons.append(f"{name}: fusion F1 {f:.3f} is worse than language alone ({lang:.3f}{where})")
        else:
            warnings.append(f"{name}: fusion F1 {f:.3f} is below language alone ({lang:.3f}), within chance over "
                            f"{rep.get('recordings', '?')} held-out participants (paired 95 % interval of the "
                            f"difference [{ci[0]:+.3f}, {ci[1]:+.3f}])")
    if always is not None and f <= always + min_gain_over_always:
        reasons.append(f"{name}: fusion F1 {f:.3f} is no better than always 'needs help' ({always:.3f})")
    return reasons, warnings
