"""The registered figures of docs/text_model.md, docs/simulator.md and docs/perception.md
(see ``doc_figures``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from doc_figures import Figure, adder, always_help_f1, dot2, dot3, f0, f1, f2, f3, pct0, pct1, runs, thousands

FIGURES: list[Figure] = []
_add = adder(FIGURES)

# ---------------------------------------------------------------- docs/text_model.md
# python -m helpcue_export.text_report --out benchmarks/results/text_models.json
_TM = "benchmarks/results/text_models.json"


def _counts(split: str, *sources: str) -> Callable[[Any], dict[str, int]]:
    def value(report: Any) -> dict[str, int]:
        c = report["data"]["counts"]
        splits = ("train", "heldout") if split == "both" else (split,)
        return {k: sum(c[s][sp][k] for s in sources for sp in splits) for k in ("0", "1")}

    return value


def _positive_share(split: str, *sources: str) -> Callable[[Any], float]:
    def value(report: Any) -> float:
        n = _counts(split, *sources)(report)
        return n["1"] / (n["0"] + n["1"])

    return value


def _always_help(split: str, *sources: str) -> Callable[[Any], float]:
    return lambda report: always_help_f1(_counts(split, *sources)(report))


for _label, _name in (("NB words", "nb_words"), ("NB + question", "nb_question"), ("NB + negation", "nb_negation"),
                      ("NB + both (paper)", "nb_both"), ("MiniLM + LR", "minilm")):
    _m = f"models.{_name}"
    _add("docs/text_model.md", _TM, dot3,
         f"| {_label} | " + " | ".join(["{} ± {}"] * 3 + ["{} [{}, {}]"] * 3) + " |",
         *(f"{_m}.cv.{k}.{s}" for k in ("precision", "recall", "f1") for s in ("mean", "sd")),
         *(f"{_m}.heldout.{k}" if i == 0 else f"{_m}.heldout.ci95.{k}.{i - 1}"
           for k in ("precision", "recall", "f1") for i in range(3)))
    _add("docs/text_model.md", _TM, dot3, f"| {_label} | {{}} | {{}} | {{}} | {{}} | {{}} / {{}} | {{}} |",
         f"{_m}.heldout.per_source.lego.f1", f"{_m}.cross_task.without_lego.f1",
         f"{_m}.cross_task.without_msdc.f1", f"{_m}.cross_task.without_iglu.recall",
         f"{_m}.acknowledgement_probes.mean", f"{_m}.acknowledgement_probes.max",
         (f"{_m}.heldout.acknowledgement_fp_rate", pct1))
_add("docs/text_model.md", _TM, dot3, "| always help (CV: the whole train split) | {} | 1 | {} | {} | 1 | {} |",
     _positive_share("train", "all"), _always_help("train", "all"), _positive_share("heldout", "all"),
     _always_help("heldout", "all"))
_add("docs/text_model.md", _TM, dot3, "| always help | {} | {} | {} | 1 | 1 / 1 | 100 % |",
     _always_help("heldout", "lego"), _always_help("both", "lego"), _always_help("both", "msdc"))
_add("docs/text_model.md", _TM, dot3,
     "The held-out split is {} help-seeking, so every\nheld-out F1 above is to be read against {}, not 0; on the "
     "Lego rows the baseline is\n{}, and on MSDC left out {}",
     (_positive_share("heldout", "all"), pct0), _always_help("heldout", "all"), _always_help("heldout", "lego"),
     _always_help("both", "msdc"))
_add("docs/text_model.md", _TM, dot2,
     "Lego utterances is {}–{} (always help: {}); trained without MSDC, F1 on MSDC is {}\n(NB) and {} (MiniLM, "
     "precision {} but recall {}; always help: {})",
     "models.nb_words.cross_task.without_lego.f1", "models.minilm.cross_task.without_lego.f1",
     (_always_help("both", "lego"), dot3), "models.nb_both.cross_task.without_msdc.f1",
     "models.minilm.cross_task.without_msdc.f1", "models.minilm.cross_task.without_msdc.precision",
     "models.minilm.cross_task.without_msdc.recall", (_always_help("both", "msdc"), dot3))
_add("docs/text_model.md", _TM, dot2,
     'for every model (NB\'s worst: "sure" {}, "right" {}; MiniLM\'s worst: "okay thanks" {},\n"yes" {})',
     "models.nb_both.acknowledgement_probes.p_help.sure", "models.nb_both.acknowledgement_probes.p_help.right",
     "models.minilm.acknowledgement_probes.p_help.okay thanks", "models.minilm.acknowledgement_probes.p_help.yes")
_add("docs/text_model.md", _TM, dot3,
     "Lego rows\n({} vs {}, always help {}; the closest to a robot-helper task), when the Lego set\nis left out "
     "entirely ({} vs {}, always help {})",
     "models.minilm.heldout.per_source.lego.f1", "models.nb_both.heldout.per_source.lego.f1",
     _always_help("heldout", "lego"), "models.minilm.cross_task.without_lego.f1",
     "models.nb_both.cross_task.without_lego.f1", _always_help("both", "lego"))

# ---------------------------------------------------------------- docs/simulator.md
# benchmarks/simulator.py → benchmarks/results/simulator.json
_SIM = "benchmarks/results/simulator.json"
_SD = "docs/simulator.md"


def minus2(x: float) -> str:
    """-0.6 → "−0.60" (the docs' minus sign)."""
    return f"{x:.2f}".replace("-", "−")


_add(_SD, _SIM, f1, "participants ({} min, {} gaze samples) took {} s on one core",
     ("seed_1.total_min", f0), ("seed_1.gaze_samples", thousands), ("simulate_seed_1.wall_s", f2))
_add(_SD, _SIM, f1, "| total minutes | 146.2 | {} | {} ± {} |",
     "seed_1.total_min", "cohorts.total_min.mean", "cohorts.total_min.sd")
_add(_SD, _SIM, f2, "| mean / sd of minutes | 7 / 4.2 | {} / {} | {} ± {} / {} ± {} |",
     "seed_1.mean_min", "seed_1.sd_min", "cohorts.mean_min.mean", "cohorts.mean_min.sd", "cohorts.sd_min.mean",
     "cohorts.sd_min.sd")
_add(_SD, _SIM, f1, "| minutes outside Flow | 74.3 (50.8 %) | {} ({}) | {} ± {} ({} pooled) |",
     "seed_1.some_need_min", ("seed_1.outside_flow_share", pct1), "cohorts.some_need_min.mean",
     "cohorts.some_need_min.sd", ("cohorts.outside_flow_share_pooled", pct1))
_add(_SD, _SIM, f1, "| minutes at levels 2–3 (binary positive) | not reported | {} | {} ± {} |",
     "seed_1.needs_help_min", "cohorts.needs_help_min.mean", "cohorts.needs_help_min.sd")
_add(_SD, _SIM, f1, "| never spoke | 4 | {} | {} ± {} |",
     ("seed_1.never_spoke", f0), "cohorts.never_spoke.mean", "cohorts.never_spoke.sd")
_add(_SD, _SIM, f2, "| average help: mean, sd | 0.32, 0.55 | {}, {} | {} ± {}, {} ± {} |",
     "seed_1.avg_help_mean", "seed_1.avg_help_sd", "cohorts.avg_help_mean.mean", "cohorts.avg_help_mean.sd",
     "cohorts.avg_help_sd.mean", "cohorts.avg_help_sd.sd")
_add(_SD, _SIM, minus2, "| average help: range | −0.49 … 2.24 | {} … {} | {} … {} (means) |",
     "seed_1.avg_help_min", "seed_1.avg_help_max", "cohorts.avg_help_min.mean", "cohorts.avg_help_max.mean")

# ---------------------------------------------------------------- docs/perception.md: vision
# benchmarks/vision.py → benchmarks/results/vision.json
_VIS = "benchmarks/results/vision.json"
_PD = "docs/perception.md"
_add(_PD, _VIS, f3, "(`mirror_consistency`) the correlation is {} with the attention mesh against {} with\nmesh + iris",
     "mirror_consistency.attention.gaze_x_correlation", "mirror_consistency.mesh_iris.gaze_x_correlation")
_add(_PD, _VIS, f2, "load average: {} at the start, {} at the\nend of this run",
     "machine.load_average.0", "load_average_end.0")
for _label, _k, _r in (("helpcue, mesh + iris (default)", "helpcue_onnx", "ratio"),
                       ("helpcue, attention mesh", "helpcue_onnx_attention", "ratio_attention")):
    _add(_PD, _VIS, f2, f"| {_label} | {{}} | {{}} | {{}} ({{}}) | {{}} | {{}} ({{}}) |",
         f"{_k}.median_ms", f"{_k}.p95_ms", f"{_r}_median_vs_mediapipe_refine",
         (f"{_r}_median_vs_mediapipe_refine_per_round", runs), f"{_k}.cpu_median_ms",
         f"{_r}_cpu_median_vs_mediapipe_refine", (f"{_r}_cpu_median_vs_mediapipe_refine_per_round", runs))
for _label, _k, _last in (("helpcue, detector on every frame", "helpcue_onnx_detect_every_frame", "—"),
                          ("MediaPipe, `refine_landmarks=True`", "mediapipe_refine", "1"),
                          ("MediaPipe, mesh only", "mediapipe_mesh_only", "—")):
    _add(_PD, _VIS, f2, f"| {_label} | {{}} | {{}} | {_last} | {{}} | {_last} |",
         f"{_k}.median_ms", f"{_k}.p95_ms", f"{_k}.cpu_median_ms")
_add(_PD, _VIS, f2, "In this run the default path's ratio is\n{} on the wall clock and {} on CPU time",
     "ratio_median_vs_mediapipe_refine", "ratio_cpu_median_vs_mediapipe_refine")
_add(_PD, _VIS, f2, "its rounds range from\n{} to {}",
     lambda r: min(r["ratio_median_vs_mediapipe_refine_per_round"]),
     lambda r: max(r["ratio_median_vs_mediapipe_refine_per_round"]))
_add(_PD, _VIS, f2, "ran at {} (CPU time {})",
     "ratio_attention_median_vs_mediapipe_refine", "ratio_attention_cpu_median_vs_mediapipe_refine")

# ---------------------------------------------------------------- docs/perception.md: speech
# benchmarks/asr.py → benchmarks/results/asr.json
_ASR = "benchmarks/results/asr.json"
_FW, _VK, _PS = "backends.faster_whisper", "backends.vosk", "backends.pocketsphinx"
_add("docs/perception.md", _ASR, f2,
     "| faster-whisper tiny.en | {} | {} / {} s | {} / {} s | {} / {} | {} / {} |",
     f"{_FW}.rtf_cpu", f"{_FW}.streaming.wall_delay_p50_s", f"{_FW}.streaming.wall_delay_p95_s",
     f"{_FW}.streaming.delay_p50_s", f"{_FW}.streaming.delay_p95_s", (f"{_FW}.wer_real", pct1),
     (f"{_FW}.wer_real_vocabulary", pct1), (f"{_FW}.wer_synthetic_task_speech", pct1),
     (f"{_FW}.wer_synthetic_task_speech_vocabulary", pct1))
_add("docs/perception.md", _ASR, f2, "| vosk (Korean model) | {} | {} / {} s | {} / {} s | speed only",
     f"{_VK}.rtf_cpu", f"{_VK}.streaming.wall_delay_p50_s", f"{_VK}.streaming.wall_delay_p95_s",
     f"{_VK}.streaming.delay_p50_s", f"{_VK}.streaming.delay_p95_s")
_add("docs/perception.md", _ASR, f2, "| pocketsphinx | {} | {} / {} s | {} / {} s | {} / {} | {} / {} |",
     f"{_PS}.rtf_cpu", f"{_PS}.streaming.wall_delay_p50_s", f"{_PS}.streaming.wall_delay_p95_s",
     f"{_PS}.streaming.delay_p50_s", f"{_PS}.streaming.delay_p95_s", (f"{_PS}.wer_real", pct0),
     (f"{_PS}.wer_real_vocabulary", pct0), (f"{_PS}.wer_synthetic_task_speech", pct0),
     (f"{_PS}.wer_synthetic_task_speech_vocabulary", pct0))
_add("docs/perception.md", _ASR, pct1, "WER on real speech ≤ 4 %\n(met without the vocabulary, {}; **not with it**, {}",
     f"{_FW}.wer_real", f"{_FW}.wer_real_vocabulary")
_add("docs/perception.md", _ASR, pct1, "the vocabulary ≤ 8 % (**not met**: {};",
     f"{_FW}.wer_synthetic_task_speech_vocabulary")
_add("docs/perception.md", _ASR, f2, "(met, {}; faster-whisper's own settings take {}, below)", f"{_FW}.rtf_cpu",
     lambda d: d["faster_whisper_settings"]["faster-whisper's own: 30 s window, beam 5"]["rtf_cpu"])
_add("docs/perception.md", _ASR, f2, "delay p95 ≤ 0.8 s (met,\n{} s on the wall clock)",
     f"{_FW}.streaming.wall_delay_p95_s")
_FWS = "faster_whisper_settings"
for _label, _key in (("default: 15 s window, beam 1, full-window fallback", "default (15 s window, beam 1, fallback)"),
                     ("faster-whisper's own: 30 s window, beam 5", "faster-whisper's own: 30 s window, beam 5"),
                     ("30 s window, beam 1", "30 s window, beam 1"), ("10 s window, beam 1", "10 s window, beam 1"),
                     ("15 s window, beam 5", "15 s window, beam 5"),
                     ("15 s window, beam 1, no fallback", "15 s window, beam 1, no fallback")):
    _add("docs/perception.md", _ASR, f2, f"| {_label} | {{}} | {{}} | {{}} |",
         (lambda d, k=_key: d[_FWS][k]["rtf_cpu"], f2),
         (lambda d, k=_key: d[_FWS][k]["wer_real_vocabulary"], pct1),
         (lambda d, k=_key: d[_FWS][k]["wer_synthetic_task_speech_vocabulary"], pct1))
_B5 = "15 s window, beam 5"
_add("docs/perception.md", _ASR, pct1, "gains on task speech ({} at beam 5), but loses on the real\nclips without the "
     "vocabulary ({} against {})", lambda d: d[_FWS][_B5]["wer_synthetic_task_speech_vocabulary"],
     lambda d: d[_FWS][_B5]["wer_real"], f"{_FW}.wer_real")

# ---------------------------------------------------------------- docs/text_model.md: carrying to new tasks
# python -m helpcue_export.text_transfer --out reports/text_transfer.json
_TT = "reports/text_transfer.json"
_TTD = "docs/text_model.md"
_CORPORA = ("msdc", "iglu", "lego", "teach", "cookdial", "written")
_NOT_IGLU = tuple(c for c in _CORPORA if c != "iglu")
#: The rows the doc's tables show: its label there, and the report's variant.
TRANSFER_ROWS = (
    ("Naive Bayes (the paper's), corpora before", "nb_both_old"),
    ("MiniLM, written set, source weights: the default before, on the corpora before", "minilm_written_srcbal_old"),
    ("Naive Bayes, written set, source weights", "nb_both_written_srcbal"),
    ("MiniLM (mean only), written set, source weights", "minilm_written_srcbal"),
    ("MiniLM + tail, source weights, no written set (C=3)", "minilm_tail_srcbal_c3"),
    ("**MiniLM + tail, written set, source weights (default)**", "minilm_tail_written_srcbal"),
    ("MiniLM + tail, written set, source weights, C=3", "minilm_tail_written_srcbal_c3"),
)


def signed3(x: float) -> str:
    """-0.071 → "−.071", 0.244 → "+.244" (margins)."""
    return f"{x:+.3f}".replace("0.", ".", 1).replace("-", "−")


def _tv(variant: str, *path: str) -> Callable[[Any], Any]:
    def value(report: Any) -> Any:
        x = report["variants"][variant]
        for part in path:
            x = x[part]
        return x

    return value


def _cells(variant: str, part: str) -> tuple[list[str], list[Any]]:
    cells, keys = [], []
    for c in _CORPORA:
        if c == "iglu":
            cells.append("{} (R {})")
            keys += [(_tv(variant, part, c, "f1"), dot3), (_tv(variant, part, c, "recall"), dot2)]
        else:
            cells.append("{} / {}")
            keys += [(_tv(variant, part, c, "f1"), dot3), (_tv(variant, part, c, "calm_flagged"), dot2)]
    return cells, keys


for _part in ("leave_one_corpus_out", "in_corpus"):
    _base = "minilm_tail_written_srcbal"
    _add(_TTD, _TT, dot3, "| always help: F1 (help share) | " + " | ".join(["{} ({})"] * 6) + " |",
         *[k for c in _CORPORA for k in ((_tv(_base, _part, c, "always_help_f1"), dot3),
                                         (_tv(_base, _part, c, "help_share"), dot2))])
    for _label, _variant in TRANSFER_ROWS:
        _tcells, _tkeys = _cells(_variant, _part)
        _add(_TTD, _TT, dot3, f"| {_label} | " + " | ".join(_tcells) + " |", *_tkeys)
for _label, _variant in TRANSFER_ROWS:
    _add(_TTD, _TT, signed3, f"| {_label} | " + " | ".join(["{}"] * 5) + " | {} of 5 |",
         *[_tv(_variant, "leave_one_corpus_out", c, "margin_over_always_help") for c in _NOT_IGLU],
         (lambda r, v=_variant: len(r["variants"][v]["loco_corpora_meeting_target"]), f0))
    _add(_TTD, _TT, dot2, f"| {_label} | " + " | ".join(["{} ({})"] * 4) + " | {} |",
         *[k for kind in ("fragment", "backchannel", "acknowledgement", "indirect_request")
           for k in (_tv(_variant, "probes", "kinds", kind, "share_right"), _tv(_variant, "probes", "kinds", kind,
                                                                                "mean_p"))],
         _tv(_variant, "probes", "share_right"))
_DP = ("minilm_tail_written_srcbal", "leave_one_corpus_out")
_add(_TTD, _TT, dot3, "| TEACh | commander (descriptions, answers, acknowledgements) | — | {} | — | {} |",
     (_tv(*_DP, "teach", "parts", "commander", "calm_flagged"), dot2),
     (_tv(*_DP, "teach", "parts", "commander", "n"), f0))
for _corpus, _name, _part in (("teach", "TEACh", "follower"), ("written", "written", "typed"),
                              ("written", "written", "asr")):
    _add(_TTD, _TT, dot3, f"| {_name} | {_part} | {{}} | {{}} | {{}} | {{}} ({{}}) |",
         _tv(*_DP, _corpus, "parts", _part, "f1"), (_tv(*_DP, _corpus, "parts", _part, "calm_flagged"), dot2),
         _tv(*_DP, _corpus, "parts", _part, "always_help_f1"), (_tv(*_DP, _corpus, "parts", _part, "n"), f0),
         (_tv(*_DP, _corpus, "parts", _part, "n_calm"), f0))
_L = ("minilm_tail_written_srcbal", "leave_one_corpus_out")
_O = ("minilm_written_srcbal_old", "leave_one_corpus_out")
_add(_TTD, _TT, dot3,
     "Left out, the default beats always-help + .05 on Lego (F1 {} vs {}), TEACh ({} vs {}) and the written set\n"
     "  ({} vs {}); it stays below always-help on MSDC ({} vs {}) and CookDial ({} vs {}).",
     *[k for c in ("lego", "teach", "written", "msdc", "cookdial")
       for k in (_tv(*_L, c, "f1"), _tv(*_L, c, "always_help_f1"))])
_add(_TTD, _TT, dot2, "so always-help scores 1.0 there and what is\n  measured is recall: {} of its questions are "
     "recognised", _tv(*_L, "iglu", "recall"))
_add(_TTD, _TT, dot2,
     "with the written set left out, {} of its calm rows are flagged\n  ({} with the recipe of before on the corpora "
     "of before), {} of the typed ones and {} of\n  their transcripts; {} of TEACh's commander descriptions when TEACh "
     "is left out ({}\n  before); in corpus, {} of the calm rows of the written held-out batches ({} before).",
     _tv(*_L, "written", "calm_flagged"), _tv(*_O, "written", "calm_flagged"),
     _tv(*_L, "written", "parts", "typed", "calm_flagged"), _tv(*_L, "written", "parts", "asr", "calm_flagged"),
     _tv(*_L, "teach", "parts", "commander", "calm_flagged"),
     _tv(*_O, "teach", "parts", "commander", "calm_flagged"),
     _tv("minilm_tail_written_srcbal", "in_corpus", "written", "calm_flagged"),
     _tv("minilm_written_srcbal_old", "in_corpus", "written", "calm_flagged"))
_add(_TTD, _TT, dot3,
     "CookDial, whose help turns narrate and then ask, left out: F1 {} against {} for the\n  mean alone "
     "(and {} with the recipe of before on the corpora of before). Its bar is high: {} of\n  its rows are "
     "help-seeking, so always-help has F1 {}.",
     _tv(*_L, "cookdial", "f1"), _tv("minilm_written_srcbal", "leave_one_corpus_out", "cookdial", "f1"),
     _tv(*_O, "cookdial", "f1"), (_tv(*_L, "cookdial", "help_share"), pct0), _tv(*_L, "cookdial", "always_help_f1"))
_add(_TTD, _TT, signed3,
     "No variant beats always-help on MSDC (the\n  closest, Naive Bayes with the written set and source weights, {}; "
     "the default {})",
     _tv("nb_both_written_srcbal", "leave_one_corpus_out", "msdc", "margin_over_always_help"),
     _tv(*_L, "msdc", "margin_over_always_help"))


def _right(variant: str, kind: str) -> Callable[[Any], float]:
    return lambda r: round(r["variants"][variant]["probes"]["kinds"][kind]["share_right"]
                           * r["variants"][variant]["probes"]["kinds"][kind]["n"])


_add(_TTD, _TT, f0,
     "{} of 20 fragments and {} of 30 indirect requests are on the right side, fewer than with\n  the default "
     "before on the corpora before ({} and {})",
     _right("minilm_tail_written_srcbal", "fragment"), _right("minilm_tail_written_srcbal", "indirect_request"),
     _right("minilm_written_srcbal_old", "fragment"), _right("minilm_written_srcbal_old", "indirect_request"))
_add(_TTD, _TT, signed3,
     "C=3 does better on Lego and TEACh and worse on MSDC: its worst margin is {}, the\n  default's {}",
     _tv("minilm_tail_written_srcbal_c3", "loco_min_margin_without_iglu"), _tv("minilm_tail_written_srcbal",
                                                                              "loco_min_margin_without_iglu"))
