"""Gaze measured on real need labels, with the time confound controlled (issue 23, point 4).

``python -m helpcue_export.gaze_real_labels --out reports/gaze_real_labels.json`` (and the
``.md`` beside it) drives the bundle with the badrobotsIRL participants' gaze alone (no
speech; :mod:`helpcue_export.gaze_labels`) and scores every labelled fusion tick,
participant by participant and pooled, over the whole session and after its first
:data:`AFTER_S` seconds.

**Scores** (``SCORES``), each ranked against the labels by AUC:

* ``bundle_p_need``: the bundle's P(need) from gaze alone (its decision is scored too: F1
  beside always-help, and false alarms on calm ticks against :data:`FALSE_ALARM_BUDGET`);
* ``mutual_gaze``, ``confirmatory_gaze``: the component models' outputs;
* ``gaze_model``: a small gaze-only model trained leave-one-participant-out (logistic
  regression on :data:`GAZE_FEATURES`, each a mean or a share over the last ``window_len``
  ticks *that exist*: no padding, and nothing that counts from the session's start);
* the **time controls**: ``elapsed_time`` (seconds since the session started, as a score)
  and ``time_model``, trained leave-one-participant-out on elapsed time alone (the need
  share of the training participants' ticks within :data:`TIME_BANDWIDTH_S` of the same
  elapsed time: it learns that need comes in the middle of a session).

Besides AUC over the whole session and after :data:`AFTER_S`, a **time-matched AUC**
(:func:`matched_auc`, whole session, pooled): only the (need, calm) pairs of ticks at most
:data:`TIME_BANDWIDTH_S` apart in elapsed time, so time itself cannot rank them; it asks
whether gaze tells need from calm *at the same time of the session*.

**Shuffled-label control**: each participant's labels are *circularly shifted* by a random
offset (at least :data:`MIN_SHIFT_TICKS` ticks from the true alignment), independently per
participant, :data:`N_SHIFTS` times; every score is made again by the same procedure (the
trained models are trained again on the shifted labels) and its AUC taken on the shifted
labels. A shift keeps what an i.i.d. permutation would destroy: the length and number of
need spans and the run-to-run correlation of a score, so an autocorrelated score matches
autocorrelated labels by chance about as often as it would on unrelated labels; a
permutation of ticks gives a null far too narrow for such scores. It also moves the spans
to another time of the session, so the time-only model falls to chance under it. Read a
score against this null, not against 0.5: leave-one-participant-out models score below
0.5 on shifted labels (leaving a participant out tilts the training labels the other way).

Pooled figures come with 95 % intervals from resampling participants (:data:`N_BOOT`), and
each gaze score's pooled AUC is compared with the time model's on the same resamples
(paired). Nothing here is tuned on the results: the features, model and settings are fixed
above, and the trained scores are out-of-participant.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from helpcue.bundle import bundle_digest
from helpcue.engine import NeedEngine
from helpcue.recordings.folders import Recording
from helpcue.scoring.metrics import bootstrap_f1_ci, prf

from helpcue_export.gaze_labels import badrobots_dir, load_badrobots, read_gaze_label_set
from helpcue_export.gaze_real_labels_report import render_markdown
from helpcue_export.gaze_real_labels_scores import (
    AFTER_S,
    GAZE_FEATURES,
    GAZE_SCORES,
    MIN_SHIFT_TICKS,
    SCORES,
    TIME_BANDWIDTH_S,
    BoolArray,
    FloatArray,
    ParticipantTicks,
    auc,
    circular_shift,
    gaze_only_ticks,
    matched_auc,
    scores_of,
    window_features,
)
from helpcue_export.provenance import load_average, provenance
from helpcue_export.shared_data import REPO

__all__ = ["FALSE_ALARM_BUDGET", "N_BOOT", "N_SHIFTS", "PARTS", "analyse", "main"]

logger = logging.getLogger(__name__)

#: Label shifts of the shuffled-label control.
N_SHIFTS = 200
#: Participant resamples of the pooled intervals.
N_BOOT = 1000
#: Gaze alone, with no speech, may flag at most this share of calm ticks (issue 23).
FALSE_ALARM_BUDGET = 0.10

#: The parts of the pooled figures: plain AUC over the whole session and after AFTER_S,
#: and the time-matched AUC (:func:`matched_auc`) over the whole session.
PARTS: tuple[str, ...] = ("whole", "after", "time_matched")


def _pooled_auc(part: str, parts: Sequence[ParticipantTicks], labels: Sequence[BoolArray],
                scores: Sequence[FloatArray], rows: Sequence[int] | None = None) -> float | None:
    idx = range(len(labels)) if rows is None else rows
    masks = [p.after if part == "after" else np.ones(len(p.need), dtype=bool) for p in parts]
    y = np.concatenate([labels[i][masks[i]] for i in idx])
    s = np.concatenate([scores[i][masks[i]] for i in idx])
    if part == "time_matched":
        return matched_auc(y, s, np.concatenate([parts[i].elapsed_s for i in idx]))
    return auc(y, s)


def _interval(values: Sequence[float | None]) -> list[float] | None:
    v = [x for x in values if x is not None]
    return [float(q) for q in np.percentile(v, [2.5, 97.5])] if v else None


def _pooled_and_controls(parts: Sequence[ParticipantTicks], scores: dict[str, list[FloatArray]],
                         nulls: dict[str, dict[str, list[float | None]]], seed: int) -> dict[str, Any]:
    """Pooled AUC per score and part, its participant-resampled interval, the shifted
    null and the paired difference to the time model."""
    labels = [p.need for p in parts]
    rng = np.random.default_rng(seed)
    resamples = [rng.integers(0, len(labels), len(labels)).tolist() for _ in range(N_BOOT)]
    out: dict[str, Any] = {}
    for part in PARTS:
        boot = {s: [_pooled_auc(part, parts, labels, scores[s], r) for r in resamples] for s in SCORES}
        res: dict[str, Any] = {}
        for s in SCORES:
            obs = _pooled_auc(part, parts, labels, scores[s])
            null = [v for v in nulls[s][part] if v is not None]
            diffs = [a - b for a, b in zip(boot[s], boot["time_model"], strict=True) if a is not None and b is not None]
            p_value = (1 + sum(v >= obs for v in null)) / (1 + len(null)) if obs is not None else None
            res[s] = {
                "auc": obs,
                "auc_ci95": _interval(boot[s]),
                "shuffled": {"mean": float(np.mean(null)), "sd": float(np.std(null)),
                             "interval95": _interval(null), "n": len(null), "p_value": p_value},
                "minus_time_model_ci95": _interval(diffs) if s != "time_model" else None,
            }
            mask = [p.after if part == "after" else np.ones(len(p.need), dtype=bool) for p in parts]
            # What the score was ranked on: its own ticks, each the label's (the same for every score).
            res[s]["ticks"] = int(sum(len(x[k]) for x, k in zip(scores[s], mask, strict=True)))
            res[s]["need_ticks"] = int(sum(int(y[k].sum()) for y, k in zip(labels, mask, strict=True)))
            if part == "time_matched":
                t = [p.elapsed_s for p in parts]
                res[s]["pairs"] = int(sum(
                    (np.abs(ti[yi][:, None] - tj[~yj][None, :]) <= TIME_BANDWIDTH_S + 1e-9).sum()
                    for ti, yi in zip(t, labels, strict=True) for tj, yj in zip(t, labels, strict=True)))
            else:
                per = [auc(y[k], x[k]) for y, x, k in zip(labels, scores[s], mask, strict=True)]
                res[s]["participant_mean_auc"] = float(np.mean([v for v in per if v is not None]))
        out[part] = res
    return out


def _decision(parts: Sequence[ParticipantTicks], seed: int) -> dict[str, Any]:
    y = np.concatenate([p.need for p in parts])
    pred = np.concatenate([p.needs_help for p in parts])
    groups = np.concatenate([np.full(len(p.need), i) for i, p in enumerate(parts)])
    fa = float(pred[~y].mean())
    per_fa = [float(p.needs_help[~p.need].mean()) for p in parts]
    return {
        "bundle": {**prf(y, pred), "f1_ci95": list(bootstrap_f1_ci(y, pred, groups, n_boot=N_BOOT, seed=seed)),
                   "flagged": int(pred.sum()), "false_alarm_rate": fa, "false_alarm_rate_max": max(per_fa)},
        "always_help": {**prf(y, np.ones_like(y)),
                        "f1_ci95": list(bootstrap_f1_ci(y, np.ones_like(y), groups, n_boot=N_BOOT, seed=seed)),
                        "false_alarm_rate": 1.0},
        "false_alarm_budget": FALSE_ALARM_BUDGET,
        "false_alarm_budget_met": fa <= FALSE_ALARM_BUDGET and max(per_fa) <= FALSE_ALARM_BUDGET,
    }


def _participant(p: ParticipantTicks, scores: dict[str, list[FloatArray]], i: int) -> dict[str, Any]:
    a = p.after
    d = prf(p.need, p.needs_help)
    return {
        "name": p.name, "ticks": len(p.need), "need_ticks": int(p.need.sum()), "after_ticks": int(a.sum()),
        "after_need_ticks": int(p.need[a].sum()), "center_found_s": p.center_found_s,
        "auc": {s: {"whole": auc(p.need, scores[s][i]), "after": auc(p.need[a], scores[s][i][a])} for s in SCORES},
        "decision": {"f1": d["f1"], "flagged": int(p.needs_help.sum()),
                     "false_alarm_rate": float(p.needs_help[~p.need].mean()),
                     "always_help_f1": prf(p.need, np.ones_like(p.need))["f1"]},
    }


def _verdict(pooled: dict[str, Any]) -> dict[str, Any]:
    """Whether each gaze score beats each control, part by part (no judgement added):
    the shifted labels at p <= 0.05, the time model by a paired interval above 0 (not on
    time-matched pairs), and chance (0.5) by an interval above it."""
    out: dict[str, Any] = {}
    for part, res in pooled.items():
        out[part] = {}
        for s in GAZE_SCORES:
            r = res[s]
            ci, p = r["minus_time_model_ci95"], r["shuffled"]["p_value"]
            out[part][s] = {"beats_shuffled": p is not None and p <= 0.05,
                            "above_chance": r["auc_ci95"] is not None and r["auc_ci95"][0] > 0.5}
            if part != "time_matched":  # there the time model has only its leave-one-out bias left
                out[part][s]["beats_time_model"] = ci is not None and ci[0] > 0.0
    out["any_gaze_beats_both_after"] = any(v["beats_shuffled"] and v["beats_time_model"] for v in out["after"].values())
    out["any_gaze_beyond_time"] = any(v["beats_shuffled"] and v["above_chance"] for v in out["time_matched"].values())
    return out


def analyse(engine: NeedEngine, recordings: Sequence[Recording], *, n_shifts: int = N_SHIFTS,
            seed: int = 0) -> dict[str, Any]:
    """The report (module docstring) of ``recordings`` through ``engine``'s bundle."""
    if len(recordings) < 3:
        raise ValueError(f"leave-one-participant-out needs at least 3 participants, got {len(recordings)}")
    parts = [gaze_only_ticks(engine, r) for r in recordings]
    fp = engine.params
    feats = [window_features(p, fp.fusion.window_len, fp.gaze_analyzer.task_directions) for p in parts]
    labels = [p.need for p in parts]
    scores = scores_of(parts, feats, labels)
    rng = np.random.default_rng(seed)
    nulls: dict[str, dict[str, list[float | None]]] = {s: {part: [] for part in PARTS} for s in SCORES}
    for _ in range(n_shifts):
        shifted = circular_shift(labels, rng)
        again = scores_of(parts, feats, shifted)
        for s in SCORES:
            for part in PARTS:
                nulls[s][part].append(_pooled_auc(part, parts, shifted, again[s]))
    pooled = _pooled_and_controls(parts, scores, nulls, seed)
    y = np.concatenate(labels)
    return {
        "what": "gaze alone (no speech) on real need labels, beside a time-only and a shuffled-label control",
        "bundle": {"name": engine.name, "version": engine.version, "digest": bundle_digest(engine.ref.manifest),
                   "threshold": fp.fusion.threshold, "window_len": fp.fusion.window_len, "rate_hz": fp.fusion.rate_hz},
        "data": {"set": "badrobotsIRL", "participants": len(parts), "ticks": int(y.size), "need_share": float(y.mean()),
                 "after_ticks": int(sum(int(p.after.sum()) for p in parts)),
                 "seconds": float(sum(r.duration_s for r in recordings))},
        "settings": {"after_s": AFTER_S, "shuffle": "circular shift of each participant's labels", "n_shifts": n_shifts,
                     "min_shift_ticks": MIN_SHIFT_TICKS, "time_bandwidth_s": TIME_BANDWIDTH_S, "n_boot": N_BOOT,
                     "seed": seed, "gaze_features": list(GAZE_FEATURES),
                     "gaze_model": "logistic regression (C=1, standardised), leave one participant out"},
        "decision": _decision(parts, seed),
        "pooled": pooled,
        "verdict": _verdict(pooled),
        "participants": [_participant(p, scores, i) for i, p in enumerate(parts)],
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m helpcue_export.gaze_real_labels", description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "reports" / "gaze_real_labels.json",
                    help="the JSON report; the markdown table goes beside it (.md)")
    ap.add_argument("--data", type=Path, default=None,
                    help="a gaze-label set (default: the vendored badrobotsIRL copy, else the shared one)")
    ap.add_argument("--bundle", default="default", help="bundle name (highest version unless --version)")
    ap.add_argument("--version", type=int, default=None)
    ap.add_argument("--shifts", type=int, default=N_SHIFTS, help="label shifts of the shuffled-label control")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    started = provenance()
    folder = args.data if args.data is not None else badrobots_dir()
    recordings = read_gaze_label_set(args.data) if args.data is not None else load_badrobots()
    if folder is None or not recordings:
        logger.error("no gaze-label participants found: nothing measured")
        return 1
    engine = NeedEngine.load(name=args.bundle, version=args.version)
    report = {"machine": started, **analyse(engine, recordings, n_shifts=args.shifts, seed=args.seed)}
    folder = folder.resolve()
    report["data"]["folder"] = str(folder.relative_to(REPO) if folder.is_relative_to(REPO) else folder)
    report["load_average_end"] = load_average()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    args.out.with_suffix(".md").write_text(render_markdown(report), encoding="utf-8")
    logger.info("wrote %s and %s", args.out, args.out.with_suffix(".md"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
