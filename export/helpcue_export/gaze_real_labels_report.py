"""The markdown form of :mod:`helpcue_export.gaze_real_labels`'s report (``reports/gaze_real_labels.md``)."""

from __future__ import annotations

from typing import Any

__all__ = ["SCORE_LABELS", "render_markdown", "verdict_text"]

#: How the tables name each score.
SCORE_LABELS: dict[str, str] = {
    "bundle_p_need": "bundle P(need), gaze alone",
    "mutual_gaze": "mutual-gaze model",
    "confirmatory_gaze": "confirmatory-gaze model",
    "gaze_model": "gaze-only model (LOPO)",
    "elapsed_time": "control: elapsed time",
    "time_model": "control: time-only model (LOPO)",
}


def _f(x: float | None, digits: int = 2) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def _ci(ci: list[float] | None) -> str:
    return "—" if ci is None else f"[{ci[0]:.2f}, {ci[1]:.2f}]"


def verdict_text(report: dict[str, Any]) -> str:
    """Plain sentences: does any gaze score beat both controls, and does gaze rank need
    above calm at the same time of the session?"""
    v = report["verdict"]
    lines = []
    after = f"after the first {report['settings']['after_s']:.0f} s"
    for part, label in (("whole", "over the whole session"), ("after", after)):
        shuffled = [SCORE_LABELS[s] for s, r in v[part].items() if r["beats_shuffled"]]
        timed = [SCORE_LABELS[s] for s, r in v[part].items() if r["beats_time_model"]]
        both = [SCORE_LABELS[s] for s, r in v[part].items() if r["beats_shuffled"] and r["beats_time_model"]]
        lines.append(f"- {label.capitalize()}: "
                     + (f"{', '.join(both)} beat both controls." if both else "no gaze score beats both controls")
                     + ("" if both else
                        f" (beats the shuffled labels: {', '.join(shuffled) or 'none'}; "
                        f"beats the time-only model: {', '.join(timed) or 'none'})."))
    beyond = [SCORE_LABELS[s] for s, r in v["time_matched"].items() if r["beats_shuffled"] and r["above_chance"]]
    lines.append("- At the same time of the session (time-matched AUC): "
                 + (f"{', '.join(beyond)} rank need above calm beyond chance and the shuffled labels."
                    if beyond else "no gaze score ranks need above calm beyond chance and the shuffled labels."))
    return "\n".join(lines)


def render_markdown(report: dict[str, Any]) -> str:
    b, d, st = report["bundle"], report["data"], report["settings"]
    after = f"{st['after_s']:.0f} s"
    out = [
        "# Gaze on real need labels, beside a time-only and a shuffled-label control",
        "",
        f"Bundle `{b['name']}` version {b['version']} (digest `{b['digest'][:12]}`), gaze alone, no speech; "
        f"{d['set']}: {d['participants']} participants, {d['seconds']:.0f} s, {d['ticks']} ticks at "
        f"{b['rate_hz']:g} Hz ({100 * d['need_share']:.0f} % need), {d['after_ticks']} of them after the first "
        f"{after}. "
        f"AUC intervals: 95 %, {st['n_boot']} resamples of participants. Shuffled labels: {st['shuffle']}, "
        f"{st['n_shifts']} shifts of at least {st['min_shift_ticks']} ticks; p = share of shifts scoring as high.",
        "",
        "## Verdict",
        "",
        verdict_text(report),
        "",
        "## Pooled AUC",
        "",
        f"| score | whole session [95 % CI] | shuffled: mean ± sd | p | after {after} [95 % CI] "
        "| shuffled: mean ± sd | p |",
        "|---|---|---|---|---|---|---|",
    ]
    pooled = report["pooled"]
    for s, label in SCORE_LABELS.items():
        cells = []
        for part in ("whole", "after"):
            r = pooled[part][s]
            sh = r["shuffled"]
            cells += [f"{_f(r['auc'])} {_ci(r['auc_ci95'])}", f"{_f(sh['mean'])} ± {_f(sh['sd'])}",
                      _f(sh["p_value"], 3)]
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    bw = st["time_bandwidth_s"]
    out += ["", f"Time-matched AUC: only the (need, calm) pairs of ticks at most {bw:g} s apart in elapsed time, "
            "pooled over participants, so time itself cannot rank them (whole session):", "",
            "| score | time-matched AUC [95 % CI] | shuffled: mean ± sd | p |", "|---|---|---|---|"]
    for s, label in SCORE_LABELS.items():
        if s == "time_model":
            continue  # a function of time alone: matched pairs leave it only its leave-one-out bias
        r = pooled["time_matched"][s]
        sh = r["shuffled"]
        out.append(f"| {label} | {_f(r['auc'])} {_ci(r['auc_ci95'])} | {_f(sh['mean'])} ± {_f(sh['sd'])} "
                   f"| {_f(sh['p_value'], 3)} |")
    out += ["", "Gaze minus the time-only model (pooled AUC, paired over the same participant resamples):", "",
            f"| score | whole session | after {after} |", "|---|---|---|"]
    for s in ("bundle_p_need", "mutual_gaze", "confirmatory_gaze", "gaze_model"):
        w, a = pooled["whole"][s], pooled["after"][s]
        out.append(f"| {SCORE_LABELS[s]} | {_f(w['auc'] - pooled['whole']['time_model']['auc'])} "
                   f"{_ci(w['minus_time_model_ci95'])} | {_f(a['auc'] - pooled['after']['time_model']['auc'])} "
                   f"{_ci(a['minus_time_model_ci95'])} |")
    dec = report["decision"]
    bd, ah = dec["bundle"], dec["always_help"]
    out += ["", "## The bundle's decision, gaze alone", "",
            "| | F1 [95 % CI] | flagged ticks | false alarms on calm ticks (max per participant) |",
            "|---|---|---|---|",
            f"| bundle | {_f(bd['f1'])} {_ci(bd['f1_ci95'])} | {bd['flagged']} | "
            f"{100 * bd['false_alarm_rate']:.1f} % ({100 * bd['false_alarm_rate_max']:.1f} %) |",
            f"| always help | {_f(ah['f1'])} {_ci(ah['f1_ci95'])} | {ah['n']} | 100 % |", "",
            f"False-alarm budget {100 * dec['false_alarm_budget']:.0f} % of calm ticks: "
            + ("met." if dec["false_alarm_budget_met"] else "**exceeded**."),
            "", "## Per participant", "",
            "AUC over the whole session / after the first " + after + " (— where a part has one class only).", "",
            "| participant | ticks (need) | Center found at | bundle P(need) | gaze model | time model | elapsed time "
            "| bundle F1 | false alarms | always-help F1 |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for p in report["participants"]:
        a = p["auc"]
        pair = [f"{_f(a[s]['whole'])} / {_f(a[s]['after'])}" for s in ("bundle_p_need", "gaze_model", "time_model",
                                                                         "elapsed_time")]
        found = "never" if p["center_found_s"] is None else f"{p['center_found_s']:.0f} s"
        dd = p["decision"]
        out.append(f"| {p['name']} | {p['ticks']} ({p['need_ticks']}) | {found} | " + " | ".join(pair)
                   + f" | {_f(dd['f1'])} | {100 * dd['false_alarm_rate']:.0f} % | {_f(dd['always_help_f1'])} |")
    return "\n".join(out) + "\n"
