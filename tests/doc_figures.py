"""Every measured figure the docs quote, and the saved result it comes from.

A :class:`Figure` names a doc, an exact piece of its text (``context``) that holds the
figure, the result file a script in the repository saved (``source``, under
``benchmarks/results/`` or ``reports/``), where in that file the value is (``key``: a
dotted path, list items by index, or a function of the whole file for a value derived
from it, such as an always-help F1 from the class counts) and how the doc prints it
(``fmt``). ``tests/test_doc_figures.py`` checks that each context is in its doc and holds
the formatted value, and that every measurement-like figure in the docs' measurement
sections (:data:`MEASURED_SECTIONS`) is either registered here or on the short
:data:`NOT_MEASURED` list (definitions, limits, targets and configuration, not
measurements).

The figures come in blocks, one per result file; the block's docstring-like comment says
which script writes the file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

__all__ = ["FIGURES", "MEASURED_SECTIONS", "NOT_MEASURED", "NO_PROVENANCE", "Figure", "lookup"]

Format = Callable[[Any], str]


def f0(x: float) -> str:
    return f"{x:.0f}"


def f1(x: float) -> str:
    return f"{x:.1f}"


def f2(x: float) -> str:
    return f"{x:.2f}"


def f3(x: float) -> str:
    return f"{x:.3f}"


def dot2(x: float) -> str:
    """0.83 → ".83" (the docs' style for F1, precision and recall)."""
    return f"{x:.2f}".replace("0.", ".", 1) if 0 <= x < 1 else f"{x:.2f}"


def dot3(x: float) -> str:
    """0.873 → ".873"."""
    return f"{x:.3f}".replace("0.", ".", 1) if 0 <= x < 1 else f"{x:.3f}"


def pct0(x: float) -> str:
    return f"{100 * x:.0f} %"


def pct1(x: float) -> str:
    return f"{100 * x:.1f} %"


def thousands(x: float) -> str:
    """15650 → "15,650"."""
    return f"{x:,.0f}"


def runs(xs: list[float]) -> str:
    """Values of several runs or rounds: "2.91, 1.60, 0.96"."""
    return ", ".join(f"{x:.2f}" for x in xs)


def ms(x: float) -> str:
    """Seconds → milliseconds, 1 decimal."""
    return f"{1000 * x:.1f}"


def ms0(x: float) -> str:
    """Seconds → whole milliseconds."""
    return f"{1000 * x:.0f}"


Key = str | Callable[[Any], Any]
Item = Key | tuple[Key, Format]


@dataclasses.dataclass(frozen=True)
class Figure:
    """``template.format(*values)`` is in ``doc``: each ``{}`` is a key's value as printed.

    An item of ``keys`` is a key (printed with ``fmt``) or a ``(key, format)`` pair.
    """

    doc: str
    template: str
    source: str
    keys: tuple[Item, ...]
    fmt: Format = f2

    def text(self, load: Callable[[str], Any]) -> str:
        """The text as the doc must have it; ``load`` reads a saved result by its path.

        A key ``"other/file.json#a.b"`` reads ``a.b`` of that file instead of ``source``.
        """
        printed = []
        for item in self.keys:
            key, fmt = item if isinstance(item, tuple) else (item, self.fmt)
            if isinstance(key, str) and "#" in key:
                other, path = key.split("#", 1)
                printed.append(fmt(lookup(load(other), path)))
            else:
                printed.append(fmt(lookup(load(self.source), key)))
        return self.template.format(*printed)

    def sources(self) -> set[str]:
        return {self.source} | {k.split("#", 1)[0] for k in self.keys if isinstance(k, str) and "#" in k}


def lookup(data: Any, key: Key) -> Any:
    if callable(key):
        return key(data)
    for part in key.split("."):
        data = data[int(part)] if isinstance(data, list) else data[part]
    return data


def always_help_f1(counts: dict[str, int]) -> float:
    """F1 of answering "help" every time: recall 1, precision the positive share."""
    p = counts["1"] / (counts["0"] + counts["1"])
    return 2 * p / (1 + p)


FIGURES: list[Figure] = []


def _add(doc: str, source: str, fmt: Format, template: str, *keys: Item) -> None:
    FIGURES.append(Figure(doc, template, source, keys, fmt))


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
     "| faster-whisper tiny.en | {} | {} / {} s | {} / {} s | {} real speech; {} espeak-ng speech "
     "({} with hot words) |",
     f"{_FW}.rtf_cpu", f"{_FW}.streaming.wall_delay_p50_s", f"{_FW}.streaming.wall_delay_p95_s",
     f"{_FW}.streaming.delay_p50_s", f"{_FW}.streaming.delay_p95_s", (f"{_FW}.wer_real", pct1),
     (f"{_FW}.wer_synthetic", pct1), (f"{_FW}.wer_synthetic_hotwords", pct1))
_add("docs/perception.md", _ASR, f2, "| vosk (Korean model) | {} | {} / {} s | {} / {} s | speed only",
     f"{_VK}.rtf_cpu", f"{_VK}.streaming.wall_delay_p50_s", f"{_VK}.streaming.wall_delay_p95_s",
     f"{_VK}.streaming.delay_p50_s", f"{_VK}.streaming.delay_p95_s")
_add("docs/perception.md", _ASR, f2, "| pocketsphinx | {} | {} / {} s | {} / {} s | {} real, {} synthetic |",
     f"{_PS}.rtf_cpu", f"{_PS}.streaming.wall_delay_p50_s", f"{_PS}.streaming.wall_delay_p95_s",
     f"{_PS}.streaming.delay_p50_s", f"{_PS}.streaming.delay_p95_s", (f"{_PS}.wer_real", pct0),
     (f"{_PS}.wer_synthetic", pct0))


# ---------------------------------------------------------------- docs/server.md: under attack
# benchmarks/attacks.py → benchmarks/results/attacks.json; attacks_before.json: the same script
# against the server before its protections (commit dc7cbff)
_ATT, _BEFORE = "benchmarks/results/attacks.json", "benchmarks/results/attacks_before.json"


def lat(x: float) -> str:
    """Milliseconds as the attack table prints them: one decimal below 100, else whole with
    a space between thousands (30 739)."""
    return f"{x:.1f}" if x < 100 else f"{x:,.0f}".replace(",", " ")


def mb(x: float) -> str:
    return f"{x:,.0f}".replace(",", " ") if x >= 100 else f"{x:.1f}"


_ROWS = (("none", "none"), ("late utterances of 128 tokens, as fast as taken", "late_utterances"),
         ("gaze jumps of 599 s to the one-week limit", "gaze_jumps"),
         ("ScoreUtterance from 8 threads", "score_utterance"),
         ("10 s chunks of speech, without pause (BACKPRESSURE)", "audio_flood"),
         ("PNG frames of 8192 × 8192 pixels (71 KB) at 30 fps", "png_bombs"))
for _label, _k in _ROWS:
    _v = f"{_k}.victim"
    _add("docs/server.md", _ATT, lat, f"| {_label} | {{}} / {{}} | {{}} / {{}} | {{}} |",
         f"{_BEFORE}#{_v}.client_latency.p50_ms", f"{_BEFORE}#{_v}.client_latency.p99_ms",
         f"{_v}.client_latency.p50_ms", f"{_v}.client_latency.p99_ms", f"{_v}.server_latency.p99_ms")

_add("docs/server.md", _ATT, lat, "| … a LIVE victim with real-time audio (silence) and gaze | ended "
     "RESOURCE_EXHAUSTED (`max_audio_queue_s`), 0 estimates | {} of {} estimates | {} |",
     ("audio_flood.victim_with_audio.estimates", f0), ("duration_s", f0),
     "audio_flood.victim_with_audio.server_latency.p99_ms")
_add("docs/server.md", _ATT, lat, "| 300 streams that never send a config, reopened at once | every victim refused "
     "(`Concurrent RPC limit exceeded!`) | {} / **{}** | {} |",
     "unconfigured_streams.victim.client_latency.p50_ms", "unconfigured_streams.victim.client_latency.p99_ms",
     "unconfigured_streams.victim.server_latency.p99_ms")
_add("docs/server.md", _ATT, mb, "| 200 cancelled video sessions | +{} MB | +{} MB |",
     f"{_BEFORE}#video_memory.grown_mb", "video_memory.grown_mb")
_add("docs/server.md", _ATT, mb, "| 50 failed loads | +{} MB | +{} MB |",
     f"{_BEFORE}#load_memory.grown_mb", "load_memory.grown_mb")
_add("docs/server.md", _ATT, f0, "floods it for {} s while four victim sessions stream gaze",
     lambda r: r["duration_s"] + 2)
_add("docs/server.md", _ATT, f0, "over their {} estimates; p50 / p99 in\nms)", ("none.victim.estimates", f0))
_add("docs/server.md", _ATT, f0, "(commit {}, one victim session, {} estimates)",
     (f"{_BEFORE}#commit", lambda c: str(c)[:7]), f"{_BEFORE}#none.victim.estimates")
_add("docs/server.md", _ATT, lat, "(about {} a second from\none process on the same two cores) the victims' p99 at the "
     "client is {} ms, while the\nserver's own p99 from a message's arrival to its estimate is {} ms",
     (lambda r: r["unconfigured_streams"]["attack"]["sent"] / (r["duration_s"] + 2), lambda x: f"{x:.0f}"),
     "unconfigured_streams.victim.client_latency.p99_ms", "unconfigured_streams.victim.server_latency.p99_ms")


# ---------------------------------------------------------------- docs/models.md
# benchmarks/swap.py → benchmarks/results/swap.json
_SWAP = "benchmarks/results/swap.json"
_add("docs/models.md", _SWAP, f2, "load average {} at the start of this run and {}\nat the end",
     "machine.load_average.0", "load_average_end.0")
_add("docs/models.md", _SWAP, f1, "| before the swaps | {} | {} ms | {} ms |",
     ("latency_baseline.n", f0), "latency_baseline.p50_ms", "latency_baseline.p99_ms")
_add("docs/models.md", _SWAP, f1, "| during the {} swaps | {} | {} ms | {} ms |",
     ("setup.swaps", f0), ("latency_during_swaps.n", f0), "latency_during_swaps.p50_ms", "latency_during_swaps.p99_ms")
_add("docs/models.md", _SWAP, f1, "| during MiniLM loads | {} | {} ms | {} ms |",
     ("latency_during_heavy_loads.n", f0), "latency_during_heavy_loads.p50_ms", "latency_during_heavy_loads.p99_ms")
_add("docs/models.md", _SWAP, f0, "{} sessions streaming\ngaze at {} Hz (fusion at {} Hz) for {} swaps",
     "setup.sessions", "setup.gaze_hz", "setup.fusion_rate_hz", "setup.swaps")
_add("docs/models.md", _SWAP, f0, "a probe session that got the new default ({} of {})",
     "swaps.probes_on_new_default", "setup.swaps")
_add("docs/models.md", _SWAP, f0, "then {} loads and unloads of the default MiniLM bundle", "heavy.loads")
_add("docs/models.md", _SWAP, f0, "Failed streams {}, gaps in estimates {}, all {} estimates of the streaming "
     "sessions from\nversion 1", "failed_streams", "estimate_gaps",
     ("versions_seen_by_streaming_sessions.1", thousands))
_add("docs/models.md", _SWAP, f2, "Load + warm-up: {} ms (p50) for a Naive Bayes bundle; {}–{} s to load and\n{}–{} ms "
     "to warm up the MiniLM bundle", ("swaps.load_warm_ms_p50", f1), lambda r: min(r["heavy"]["load_s"]),
     lambda r: max(r["heavy"]["load_s"]), (lambda r: min(r["heavy"]["warm_s"]), ms0),
     (lambda r: max(r["heavy"]["warm_s"]), ms0))


# ---------------------------------------------------------------- docs/scoring.md
# benchmarks/score.py → benchmarks/results/score.json
_SCORE = "benchmarks/results/score.json"
_OF, _V15, _VALL = "openface_transcript", "video_audio.max_fps_15", "video_audio.every_frame"


_add("docs/scoring.md", _SCORE, f2, "load average {} at the start and {} at the end of this run",
     "machine.load_average.0", "load_average_end.0")
_add("docs/scoring.md", _SCORE, f0, "| OpenFace CSV + transcript, {} simulated sessions ({} min) | {}× scoring alone "
     "(target {}×); {}× with the timeline files; {}× with a PNG plot of each recording too ({} s a plot) |",
     f"{_OF}.recordings", (lambda r: r["openface_transcript"]["recorded_s"] / 60, f0), f"{_OF}.x_real_time_scoring",
     f"{_OF}.target_x", f"{_OF}.x_real_time_with_files", f"{_OF}.x_real_time_with_files_and_plots",
     (f"{_OF}.plot_s_per_recording", f2))
_add("docs/scoring.md", _SCORE, f2, "| video + audio, 640×360 at 24 fps, 15 frames/s through vision | {}× (target {}×; "
     "the faster of {} runs: {}); CPU-bound on two idle cores: {}× |",
     f"{_V15}.x_real_time", ("video_audio.target_x", f0), ("repeats", f0), (f"{_V15}.x_real_time_every_run", runs),
     f"{_V15}.x_real_time_two_idle_cores_bound")
_add("docs/scoring.md", _SCORE, f2,
     "| the same, every frame | {}× (the faster of {} runs: {}); on two idle cores: {}× |",
     f"{_VALL}.x_real_time", ("repeats", f0), (f"{_VALL}.x_real_time_every_run", runs),
     f"{_VALL}.x_real_time_two_idle_cores_bound")

# ---------------------------------------------------------------- what the scan reads and leaves
#: Sections of each doc holding measurements; the scan reads these ("" = before the first ``##``).
MEASURED_SECTIONS: dict[str, list[str]] = {
    # README.md's "## Evaluation" is checked against reports/evaluation.json by test_evaluate.py.
    "README.md": ["", "## The pipeline, one module per stage", "## Commands", "## Model versions", "## Documentation",
                  "## Licence and data"],
    "docs/calibration.md": ["## Checked"],
    "docs/models.md": ["## Speed"],
    "docs/scoring.md": ["## Speed"],
    "docs/simulator.md": ["", "## 6. How close it comes to the paper"],
    "docs/perception.md": ["## Vision (`helpcue.vision`)", "## Audio (`helpcue.audio`)"],
    "docs/text_model.md": ["## Results of the corpus-only models (before the written set and source weights)",
                           "## Recommendation"],
}

#: Text in those sections whose figures are not measurements: definitions, limits, targets,
#: configuration, and the paper's own numbers.
NOT_MEASURED: list[tuple[str, str]] = [
    # sizes, limits and model arithmetic (properties of the models, not timings)
    ("docs/perception.md", "192×192 crop"),
    ("docs/perception.md", "64×64 crops"),
    ("docs/perception.md", "A time within 1 ms of"),
    ("docs/perception.md", "a side over 8192 px"),
    ("docs/perception.md", "2 × 51"),
    ("docs/perception.md", "640×480 JPEG frames"),
    ("docs/perception.md", "a 1×1 depthwise"),
    ("docs/perception.md", "within 0.2° of the converged fit"),  # test_vision_head_pose.py's bound
    ("docs/perception.md", "The target is at most 1.5× MediaPipe refine"),
    ("docs/models.md", "(90 MB)"),  # the size of the shipped file, not a benchmark
    # the tests' hand-built tracks and the bounds they assert
    ("docs/calibration.md", "+0.35 rad (camera on the robot's face, 0.12 rad above it, 0.15 rad below it)"),
    ("docs/calibration.md", "Center found within 0.05 rad"),
    ("docs/calibration.md", "within the first 10 s at a\n`y` between +0.15 and +0.45 rad (the test's bounds)"),
    ("docs/simulator.md", "gaze at 30 Hz"),  # the simulated camera rate (a parameter)
    ("docs/text_model.md", "held-out CI = 95 % bootstrap"),  # the interval's definition
    ("docs/text_model.md", "[95 % CI]"),
    ("docs/text_model.md", "a 90 MB model"),  # the size of the shipped file, not a benchmark
]

#: Results quoted although they do not record the machine, with the reason.
NO_PROVENANCE: dict[str, str] = {
    _BEFORE: "the run of benchmarks/attacks.py against the server before its protections (commit dc7cbff), which "
             "the current tree cannot repeat; it records the commit, versions, cores and load, not the CPU model",
    _ASR: "written by benchmarks/asr.py, which records the Python version, the core and the load average but "
          "not the CPU model or the commit",
    _TM: "written by helpcue_export.text_report, a bundle input (editing it rebuilds the bundle); "
         "it records the data's sha256, the seed and the threshold",
}
