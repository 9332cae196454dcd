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

    def text(self, data: Any) -> str:
        printed = []
        for item in self.keys:
            key, fmt = item if isinstance(item, tuple) else (item, self.fmt)
            printed.append(fmt(lookup(data, key)))
        return self.template.format(*printed)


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

# ---------------------------------------------------------------- what the scan reads and leaves
#: Sections of each doc holding measurements; the scan reads these ("" = before the first ``##``).
MEASURED_SECTIONS: dict[str, list[str]] = {
    "docs/simulator.md": ["", "## 6. How close it comes to the paper"],
    "docs/perception.md": ["## Audio (`helpcue.audio`)"],
    "docs/text_model.md": ["## Results of the corpus-only models (before the written set and source weights)",
                           "## Recommendation"],
}

#: Text in those sections whose figures are not measurements: definitions, limits, targets,
#: configuration, and the paper's own numbers.
NOT_MEASURED: list[tuple[str, str]] = [
    ("docs/simulator.md", "gaze at 30 Hz"),  # the simulated camera rate (a parameter)
    ("docs/text_model.md", "held-out CI = 95 % bootstrap"),  # the interval's definition
    ("docs/text_model.md", "[95 % CI]"),
    ("docs/text_model.md", "a 90 MB model"),  # the size of the shipped file, not a benchmark
]

#: Results quoted although they do not record the machine, with the reason.
NO_PROVENANCE: dict[str, str] = {
    _ASR: "written by benchmarks/asr.py, which records the Python version, the core and the load average but "
          "not the CPU model or the commit",
    _TM: "written by helpcue_export.text_report, a bundle input (editing it rebuilds the bundle); "
         "it records the data's sha256, the seed and the threshold",
}
