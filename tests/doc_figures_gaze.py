"""The registered figures of docs/gaze_real_labels.md and the gaze-label line of
docs/calibration.md (see ``doc_figures``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from doc_figures import Figure, adder, f0, f2, f3

FIGURES: list[Figure] = []
_add = adder(FIGURES)


def minus2(x: float) -> str:
    """-0.15 → "−0.15" (the docs' minus sign)."""
    return f"{x:.2f}".replace("-", "−")


def pct1(x: float) -> str:
    return f"{100 * x:.1f} %"


def _pooled(part: str, score: str) -> str:
    return f"pooled.{part}.{score}"


def _minus_time(part: str, score: str) -> Callable[[Any], float]:
    def value(r: Any) -> float:
        return float(r["pooled"][part][score]["auc"] - r["pooled"][part]["time_model"]["auc"])

    return value


def _center_found(which: Callable[[list[float]], float]) -> Callable[[Any], float]:
    return lambda r: which([p["center_found_s"] for p in r["participants"]])


# ---------------------------------------------------------------- docs/gaze_real_labels.md
# python -m helpcue_export.gaze_real_labels --out reports/gaze_real_labels.json
_GR = "reports/gaze_real_labels.json"
_D = "docs/gaze_real_labels.md"

_add(_D, _GR, f0, "(bundle `default` version {}): {} participants, {} ticks\nat {} Hz, {} % of them need, {} after "
     "the first {} s.", "bundle.version", "data.participants", "data.ticks", "bundle.rate_hz",
     lambda r: 100 * r["data"]["need_share"], "data.after_ticks", "settings.after_s")
_add(_D, _GR, f0, "after the first {} s", "settings.after_s")
_add(_D, _GR, f0, "| AUC, after {} s |", "settings.after_s")
for _label, _s in (("bundle P(need), gaze alone", "bundle_p_need"), ("mutual-gaze model", "mutual_gaze"),
                   ("confirmatory-gaze model", "confirmatory_gaze"),
                   ("gaze-only model (leave one participant out)", "gaze_model"),
                   ("control: elapsed time", "elapsed_time"),
                   ("control: time-only model (leave one participant out)", "time_model")):
    _add(_D, _GR, f2, f"| {_label} | {{}} [{{}}, {{}}] | {{}} ± {{}} | {{}} [{{}}, {{}}] | {{}} ± {{}} |",
         *(k for part in ("whole", "after") for k in (
             f"{_pooled(part, _s)}.auc", f"{_pooled(part, _s)}.auc_ci95.0", f"{_pooled(part, _s)}.auc_ci95.1",
             f"{_pooled(part, _s)}.shuffled.mean", f"{_pooled(part, _s)}.shuffled.sd")))
_TM = "time_matched"
_add(_D, _GR, f2, "Time-matched AUC (whole session): bundle P(need) {} [{}, {}] (shuffled {} ± {},\np = {}), "
     "mutual gaze {} [{}, {}], confirmatory gaze {} [{}, {}], the\ngaze-only model {} [{}, {}]; elapsed time {} [{}, "
     "{}], as the matching intends.",
     f"{_pooled(_TM, 'bundle_p_need')}.auc", f"{_pooled(_TM, 'bundle_p_need')}.auc_ci95.0",
     f"{_pooled(_TM, 'bundle_p_need')}.auc_ci95.1", f"{_pooled(_TM, 'bundle_p_need')}.shuffled.mean",
     f"{_pooled(_TM, 'bundle_p_need')}.shuffled.sd", (f"{_pooled(_TM, 'bundle_p_need')}.shuffled.p_value", f3),
     *(f"{_pooled(_TM, s)}.{k}" for s in ("mutual_gaze", "confirmatory_gaze", "gaze_model", "elapsed_time")
       for k in ("auc", "auc_ci95.0", "auc_ci95.1")))
_add(_D, _GR, minus2, "over the whole session (bundle P(need)\n{} [{}, {}]) and after the first 20 s ({} [{}, {}])",
     _minus_time("whole", "bundle_p_need"), f"{_pooled('whole', 'bundle_p_need')}.minus_time_model_ci95.0",
     f"{_pooled('whole', 'bundle_p_need')}.minus_time_model_ci95.1", _minus_time("after", "bundle_p_need"),
     f"{_pooled('after', 'bundle_p_need')}.minus_time_model_ci95.0",
     f"{_pooled('after', 'bundle_p_need')}.minus_time_model_ci95.1")
_add(_D, _GR, f2, "it never flags ({} of {} ticks): F1 {} against\nalways-help {} [{}, {}], and **{} false alarms on "
     "calm ticks** (the most on any\nparticipant {}), within the {} budget.",
     ("decision.bundle.flagged", f0), ("data.ticks", f0), "decision.bundle.f1", "decision.always_help.f1",
     "decision.always_help.f1_ci95.0", "decision.always_help.f1_ci95.1", ("decision.bundle.false_alarm_rate", pct1),
     ("decision.bundle.false_alarm_rate_max", pct1), ("decision.false_alarm_budget", lambda x: f"{100 * x:.0f} %"))


def _row(i: int) -> Callable[[Any], str]:
    def value(r: Any) -> str:
        p = r["participants"][i]
        a = p["auc"]
        found = "never" if p["center_found_s"] is None else f"{p['center_found_s']:.0f} s"
        pairs = " | ".join(f"{a[s]['whole']:.2f} / {a[s]['after']:.2f}"
                           for s in ("bundle_p_need", "gaze_model", "time_model"))
        return f"| {p['name']} | {p['ticks']} ({p['need_ticks']}) | {found} | {pairs} |"

    return value


for _i in range(12):
    _add(_D, _GR, str, "{}", _row(_i))
_add(_D, _GR, f0, "Center is found {}–{} s\n  in", _center_found(min), _center_found(max))
_add(_D, _GR, f2, "After the first 20 s it is {}, and at the same time of the\n  session {} [{}, {}], an interval that "
     "holds chance.", f"{_pooled('after', 'bundle_p_need')}.auc", f"{_pooled(_TM, 'bundle_p_need')}.auc",
     f"{_pooled(_TM, 'bundle_p_need')}.auc_ci95.0", f"{_pooled(_TM, 'bundle_p_need')}.auc_ci95.1")
_add(_D, _GR, f2, "The mutual-gaze model's {} after 20 s beats the shuffled labels (p = {}) but not\n  time: its "
     "time-matched AUC is {}.", f"{_pooled('after', 'mutual_gaze')}.auc",
     (f"{_pooled('after', 'mutual_gaze')}.shuffled.p_value", f3), f"{_pooled(_TM, 'mutual_gaze')}.auc")
_add(_D, _GR, pct1, "the bundle does no harm: {} false alarms", "decision.bundle.false_alarm_rate")
_add(_D, _GR, f0, "{} short sessions\n({} s in all)", "data.participants", "data.seconds")

# ---------------------------------------------------------------- docs/calibration.md
_add("docs/calibration.md", _GR, f0, "On the {} badrobotsIRL participants (real OpenFace 2.x gaze of people facing a "
     "robot,\n`data/gaze_labels/badrobots`), Center is found in {}, {}–{} s after it\nstarts",
     "data.participants",
     (lambda r: "every session" if all(p["center_found_s"] is not None for p in r["participants"]) else "some sessions",
      str),
     _center_found(min), _center_found(max))
