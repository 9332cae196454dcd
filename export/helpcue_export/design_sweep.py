"""The sweep that chose the default bundle's design, on training participants only.

    python -m helpcue_export.design_sweep [--out reports/design_sweep.json]

For each candidate — what the fusion reads (``layout``: the paper's ``window`` of all three
components, or the ``conversation`` layout of the gaze window and the language evidence
now; ``helpcue.fusion_input``), how the language output decays without new speech
(``interpolation``, ``horizon_s``) and which fusion model (``monotone_gbt``, the paper's
``forest``) — the architecture runs over the training participants (simulated sessions
and real-input sessions, :mod:`helpcue_export.real_input`), and participant-grouped
cross-validation gives out-of-fold P(need) for each of them. Calibration and the
threshold for the false-alarm budget are fitted on those, and the candidate is scored at
that threshold, beside language alone and always-help. The held-out participants are not
touched. The choice, on the real-input training participants out of fold (the simulator proves
mechanics, not usefulness): the most conversation scenario kinds on which the fusion is
no worse than language alone and within the false-alarm budget, scored with the collar
around label changes as the evaluation is; then the best pooled F1 with the collar. The
every-tick F1 averaged over ``repeats`` cross-validations that deal the participants to
the folds in other orders is shown beside it; pooled false alarms are within the budget
by construction. Beside it: language alone at 0.5, language alone with
a threshold of its own chosen the same way, and always-help. Written as JSON and markdown.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from helpcue.fusion_input import FeatureLayout
from helpcue.recordings.folders import Recording, read_recording_dir
from helpcue.text import TextClassifier

from helpcue_export import fusion_models, stage2, train_fusion
from helpcue_export.fusion_models import FusionSpec
from helpcue_export.scenarios import scenario_of
from helpcue_export.text_models import TextModelSpec, train_and_export_text_model

__all__ = ["CANDIDATES", "run_sweep"]

logger = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
#: (layout, interpolation, horizon_s, inputs, fusion model): what the fusion reads, how the
#: language output decays without new speech, and the model. ``inputs`` ``language`` holds
#: the gaze columns at 0 (``stage2.inputs_of``): on real people with real need labels gaze
#: did not beat the controls (``reports/gaze_real_labels.md``), so the gaze may keep or end
#: a need only where it is given the weight; the paper's layout is kept with both inputs.
CANDIDATES: tuple[tuple[str, str, float, str, str], ...] = (
    ("window", "linear", 30.0, "gaze_and_language", "monotone_gbt"),
    ("window", "linear", 30.0, "gaze_and_language", "forest"),
    ("window", "hold", 20.0, "language", "monotone_gbt"),
    ("conversation", "hold", 20.0, "gaze_and_language", "monotone_gbt"),
    ("conversation", "hold", 15.0, "language", "monotone_gbt"),
    ("conversation", "hold", 20.0, "language", "monotone_gbt"),
    ("conversation", "hold", 30.0, "language", "monotone_gbt"),
    ("conversation", "linear", 30.0, "language", "monotone_gbt"),
    ("conversation", "exponential", 30.0, "language", "monotone_gbt"),
)


def training_recordings(seed: int) -> tuple[list[Recording], list[str]]:
    """The default bundle's training participants and the source of each."""
    from helpcue_export.simulate import simulate_participants
    from helpcue_export.training_sets import real_input_sessions

    sim = simulate_participants(21, seed=seed, split="train")
    real = [read_recording_dir(p) for p in real_input_sessions("train")]
    return sim + real, ["simulated"] * len(sim) + ["real_input"] * len(real)


def run_sweep(*, seed: int = 0, budget: float = 0.10, folds: int = 10, repeats: int = 3,
              per_kind: bool = False) -> dict[str, Any]:
    from helpcue_export.build_bundle import default_engine_params

    t0 = time.perf_counter()
    recs, sources = training_recordings(seed)
    with tempfile.TemporaryDirectory() as tmp:
        entry = train_and_export_text_model(TextModelSpec(kind="minilm"), Path(tmp))
        text = TextClassifier.load(Path(tmp), entry)
        rows: list[dict[str, Any]] = []
        base = default_engine_params()
        ds1_cache: dict[tuple[str, str, float], list[train_fusion.DS1]] = {}
        for layout, interpolation, horizon, inputs, kind in CANDIDATES:
            lang = dataclasses.replace(base.language, interpolation=interpolation,  # type: ignore[arg-type]
                                       horizon_s=horizon)
            params = dataclasses.replace(base, language=lang,
                                         fusion=dataclasses.replace(base.fusion, layout=layout))  # type: ignore[arg-type]
            key = (layout, interpolation, horizon)
            if key not in ds1_cache:
                ds1_cache[key] = [train_fusion.compute_ds1(r, params, text) for r in recs]
            ds1s = ds1_cache[key]
            cvs = [stage2.cross_validate(ds1s, layout=FeatureLayout.of(params),
                                         spec=FusionSpec(kind=kind),  # type: ignore[arg-type]
                                         forest=train_fusion.ForestSpec(), target="binary", folds=folds,
                                         budget=budget, seed=seed, sources=sources, repeat=r, inputs=inputs,
                                         kinds=[scenario_of(rec.metadata) for rec in recs] if per_kind else None)
                   for r in range(repeats)]
            cv = cvs[0]
            scen = oof_scenarios(recs, sources, ds1s, cv, budget)
            f1s = [c.report["by_source"]["real_input"]["fusion"]["f1"] or 0.0 for c in cvs]
            row: dict[str, Any] = {
                   "real_input_f1_repeats": f1s, "real_input_f1_mean": float(sum(f1s) / len(f1s)),
                   "layout": layout, "interpolation": interpolation, "horizon_s": horizon, "fusion": kind,
                   "inputs": inputs,
                   "folds": cv.folds,
                   "threshold": cv.threshold, "calibration": list(cv.calibration), "all": cv.report,
                   "simulated": cv.report["by_source"]["simulated"],
                   "real_input": cv.report["by_source"]["real_input"],
                   "language_tuned": cv.report["language_tuned"], "scenarios": scen,
                   "kinds_met": scen["kinds_met"], "real_input_collar_f1": scen["pooled_collar_f1"]}
            rows.append(row)
            f = row["all"]["fusion"]
            logger.info("%s, %s %.0f s, %s, %s: OOF F1 %.3f (language %.3f), FA %.3f (%.0f s)", layout, interpolation,
                        horizon, inputs, kind, f["f1"] or 0.0, row["all"]["language_alone"]["f1"] or 0.0,
                        f["false_alarm_rate"] or 0.0, time.perf_counter() - t0)
    # The choice, on the real-input training participants out of fold (the simulator proves
    # mechanics, not usefulness): the most scenario kinds on which the fusion is no worse
    # than language alone and within the false-alarm budget, then the best pooled F1 with
    # the collar around label changes (what the evaluation scores).
    best = max(rows, key=lambda r: (r["kinds_met"], r["real_input_collar_f1"]))
    return {"seed": seed, "budget": budget, "per_kind_budget": per_kind, "folds": folds,
            "training": {"simulated": sources.count("simulated"), "real_input": sources.count("real_input")},
            "rows": rows,
            "chosen": {k: best[k] for k in ("layout", "interpolation", "horizon_s", "inputs", "fusion")},
            "seconds": round(time.perf_counter() - t0, 1)}


def oof_scenarios(recs: Sequence[Recording], sources: Sequence[str], ds1s: Sequence[train_fusion.DS1],
                  cv: stage2.CrossValidation, budget: float) -> dict[str, Any]:
    """The per-scenario report (:func:`helpcue_export.evaluate_scenarios.scenario_report`, with
    the collar) of the out-of-fold P(need) of the real-input training participants at the
    candidate's threshold, and how many kinds it meets: fusion F1 no worse than language
    alone (where a kind has needs) and false alarms within ``budget``."""
    from helpcue_export.evaluate_scenarios import ScenarioSession, scenario_report

    p = fusion_models.platt(cv.p_raw, *cv.calibration)
    sessions, start = [], 0
    for rec, src, d in zip(recs, sources, ds1s, strict=True):
        keep = d.labelled
        n = int(keep.sum())
        if src == "real_input":
            pi = p[start:start + n]
            run = {"t_s": d.t_s[keep], "p_need": pi, "needs_help": pi >= cv.threshold,
                   "language": d.components[keep, 2], "level": d.level[keep]}
            sessions.append(ScenarioSession(rec, run))
        start += n
    rep = scenario_report(sessions, threshold=cv.threshold)
    met = 0
    for k in rep["kinds"].values():
        f, lang, fa = k["fusion"]["f1"], k["language_alone"]["f1"], k["fusion"]["false_alarm_rate"]
        met += int((f is None or lang is None or f >= lang) and (fa is None or fa <= budget))
    summary = {kind: {"fusion_f1": k["fusion"]["f1"], "language_f1": k["language_alone"]["f1"],
                      "false_alarm_rate": k["fusion"]["false_alarm_rate"],
                      "language_false_alarm_rate": k["language_alone"]["false_alarm_rate"]}
               for kind, k in rep["kinds"].items()}
    return {"kinds": summary, "kinds_met": met, "kinds_total": len(rep["kinds"]),
            "pooled_collar_f1": rep["pooled"]["collar"]["fusion"]["f1"] or 0.0,
            "pooled_collar_language_f1": rep["pooled"]["collar"]["language_alone"]["f1"] or 0.0}


def markdown(result: dict[str, Any]) -> str:
    def f(v: Any) -> str:
        return "n/a" if v is None else f"{v:.3f}"

    lines = ["Out-of-fold, training participants only. Kinds met: real-input scenario kinds on which the "
             "fusion is no worse than language alone and within the false-alarm budget, with the collar around "
             "label changes; then real-input columns, every tick: F1 of the fusion, of language alone at 0.5, of "
             "language alone at its own threshold, of always-help; false alarms on calm ticks.",
             "", "| layout | language | fusion (inputs) | threshold | kinds met | F1 with the collar (language) | "
             "real-input F1 (mean of repeats) | language 0.5 | language tuned | always-help | false alarms | "
             "simulated F1 | simulated false alarms |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        ri, si, lt = r["real_input"], r["simulated"], r["language_tuned"]
        lines.append(f"| {r.get('layout', 'window')} | {r['interpolation']} {r['horizon_s']:g} s | "
                     f"{r['fusion']} ({r.get('inputs', 'gaze_and_language')}) | "
                     f"{r['threshold']:.3f} | {r['kinds_met']} of {r['scenarios']['kinds_total']} | "
                     f"{f(r['real_input_collar_f1'])} ({f(r['scenarios']['pooled_collar_language_f1'])}) | "
                     f"{f(ri['fusion']['f1'])} ({f(r['real_input_f1_mean'])}) | {f(ri['language_alone']['f1'])} | "
                     f"{f(lt['f1'])} | "
                     f"{f(ri['always_help']['f1'])} | {f(ri['fusion']['false_alarm_rate'])} | "
                     f"{f(si['fusion']['f1'])} | {f(si['fusion']['false_alarm_rate'])} |")
    c = result["chosen"]
    lines += ["", f"Chosen: {c.get('layout', 'window')} layout, {c['interpolation']} {c['horizon_s']:g} s, "
                  f"{c['fusion']} reading {c.get('inputs', 'gaze_and_language')}."]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m helpcue_export.design_sweep", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=REPO / "reports" / "design_sweep.json")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=float, default=0.10)
    ap.add_argument("--per-kind-budget", action="store_true", help="hold the budget on each scenario kind too")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    result = run_sweep(seed=args.seed, budget=args.budget, per_kind=args.per_kind_budget)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    args.out.with_suffix(".md").write_text(markdown(result), encoding="utf-8")
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
