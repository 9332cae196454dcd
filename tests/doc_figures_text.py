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
