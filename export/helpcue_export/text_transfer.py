"""Does the text model carry to tasks it was not trained on? Leave-one-corpus-out, probes, ablation.

    python -m helpcue_export.text_transfer --out reports/text_transfer.json   (about 15 min, one core)

Corpora (:data:`CORPORA`): the five sources of ``data/text/utterances.csv`` (MSDC, IGLU,
our Lego set, TEACh, CookDial) and the written set ``data/text/help_talk.csv`` (written
for this project: help talk in everyday tasks and calm task statements of many domains,
as typed and as our own speech stage transcribed espeak-ng renderings of them), which is
trained on only where a variant says so. Probes: ``data/text/probes.csv`` (written for
this project, never trained on: fragments, backchannels and acknowledgements, which
should score below 0.5, and indirect requests, which should score above it).

Measures, all at the fixed threshold 0.5 (nothing tuned on a test set):

* ``leave_one_corpus_out``: trained on the train split of every other corpus the variant
  uses, without any text that occurs in the left-out corpus, tested on every row of the
  left-out corpus: F1 (precision, recall), the share of its calm (label-0) rows flagged
  (P >= 0.5), and beside them the trivial baseline on the same rows, always-help F1 (and
  the help-seeking share), and the margin F1 − always-help F1 (the issue's target is
  >= :data:`TARGET_MARGIN` on every corpus). IGLU has help-seeking rows only: its
  always-help F1 is 1, it has no calm rows, and only its recall says anything. TEACh is
  also reported by role (follower, commander) and the written set by origin (typed, asr).
* ``in_corpus``: trained on every train split (the written set's: all but the held-out
  batches), tested on each corpus's held-out split, with the same measures.
* ``probes``: P(help) of every probe for the in-corpus model, and the share of each kind
  on the right side of 0.5.

Variants (:data:`VARIANTS`, each a :class:`Variant`):

* ``*_old``: trained on the corpora of before (MSDC, IGLU, Lego; the written set where the
  name says so): how the earlier recipes carry to TEACh and CookDial;
* ``nb_words`` / ``nb_both``: the paper's Naive Bayes without / with the question-word and
  negation counts;
* ``minilm``: MiniLM embeddings + class-balanced logistic regression;
* ``_written``: with the written set's train rows;
* ``_srcbal``: every source (corpus or the written set) has the same total weight, classes
  balanced within it (:func:`helpcue_export.text_models.source_balanced_weights`);
* ``_len``: two utterance-length features beside the embedding (log word count, at most
  two words);
* ``_c0.3`` / ``_c3`` / ``_c10``: the logistic head's C (inverse L2 strength; 1 otherwise);
* ``_tail``: the embedding's second half, the mean of the turn's last tokens
  (:data:`helpcue_export.text_minilm.TAIL_TOKENS`); without it, the mean alone (the
  embedding before).

:data:`DEFAULT_VARIANT` is the bundle's default text model.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from helpcue_export.provenance import load_average, provenance
from helpcue_export.text_data import (
    PROBES_PATH,
    WRITTEN_HELDOUT_BATCHES,
    LabelledUtterance,
    load_probes,
    load_utterances,
    load_written,
)
from helpcue_export.text_models import fit_nb, source_balanced_weights

__all__ = ["CORPORA", "DEFAULT_VARIANT", "PROBES_PATH", "VARIANTS", "Variant", "evaluate_transfer", "length_features",
           "load_probes", "markdown_report", "select_variant"]

logger = logging.getLogger(__name__)

#: Every corpus the text model is trained on; each is left out in turn. ``written`` is our
#: written set (``data/text/help_talk.csv``, typed rows and the transcripts of their speech).
CORPORA = ("msdc", "iglu", "lego", "teach", "cookdial", "written")
#: The corpora of ``utterances.csv`` before TEACh and CookDial were added.
OLD_CORPORA = ("msdc", "iglu", "lego")
THRESHOLD = 0.5
#: What the issue asks of every corpus left out: F1 at least always-help's + this.
TARGET_MARGIN = 0.05
#: The mean-pooled half of the MiniLM embedding (the whole embedding before the tail).
MEAN_WIDTH = 384


@dataclass(frozen=True, kw_only=True)
class Variant:
    """A text model and its training data: ``model`` ``nb_words``, ``nb_both`` or
    ``minilm``; ``tail``: the MiniLM embedding with its second half (the mean of the last
    tokens, :data:`helpcue_export.text_minilm.TAIL_TOKENS`), else the mean alone;
    ``written``: with the written set's train rows; ``length``: two length features
    beside the embedding; ``srcbal``: source-balanced weights; ``head_c``: the logistic
    head's inverse L2 strength; ``corpora``: the corpora it may train on."""

    model: str
    tail: bool = False
    written: bool = False
    length: bool = False
    srcbal: bool = False
    head_c: float = 1.0
    corpora: tuple[str, ...] = CORPORA


_OLD = tuple(c for c in CORPORA if c not in ("teach", "cookdial"))
VARIANTS: dict[str, Variant] = {
    # the corpora of before (MSDC, IGLU, Lego): how the old recipes carry to TEACh and CookDial
    "nb_both_old": Variant(model="nb_both", corpora=_OLD),
    "minilm_old": Variant(model="minilm", corpora=_OLD),
    "minilm_written_srcbal_old": Variant(model="minilm", written=True, srcbal=True, corpora=_OLD),
    # every corpus
    "nb_words": Variant(model="nb_words"),
    "nb_both": Variant(model="nb_both"),
    "nb_both_written_srcbal": Variant(model="nb_both", written=True, srcbal=True),
    "minilm": Variant(model="minilm"),
    "minilm_written": Variant(model="minilm", written=True),
    "minilm_written_srcbal": Variant(model="minilm", written=True, srcbal=True),
    "minilm_len_written_srcbal": Variant(model="minilm", written=True, length=True, srcbal=True),
    "minilm_written_srcbal_c3": Variant(model="minilm", written=True, srcbal=True, head_c=3.0),
    "minilm_written_srcbal_c10": Variant(model="minilm", written=True, srcbal=True, head_c=10.0),
    # the embedding's second half: the last tokens of the turn
    "minilm_tail_srcbal_c3": Variant(model="minilm", tail=True, srcbal=True, head_c=3.0),
    "minilm_tail_written_srcbal_c0.3": Variant(model="minilm", tail=True, written=True, srcbal=True, head_c=0.3),
    "minilm_tail_written_srcbal": Variant(model="minilm", tail=True, written=True, srcbal=True),
    "minilm_tail_written_srcbal_c3": Variant(model="minilm", tail=True, written=True, srcbal=True, head_c=3.0),
    "minilm_tail_written_srcbal_c10": Variant(model="minilm", tail=True, written=True, srcbal=True, head_c=10.0),
}
#: The variant the bundle's default text model is (``TextModelSpec(kind="minilm")``:
#: :data:`helpcue_export.text_minilm.HEAD_C`, ``TAIL_TOKENS``; a test keeps them equal).
#: It is the one :func:`select_variant` picks from the leave-one-corpus-out figures.
DEFAULT_VARIANT = "minilm_tail_written_srcbal"


def length_features(texts: Sequence[str]) -> npt.NDArray[np.float64]:
    """(n, 2): log(1 + words) / log(32) and 1.0 for texts of at most two words."""
    n = np.array([len(t.split()) for t in texts], dtype=np.float64)
    return np.stack([np.log1p(n) / math.log(32.0), (n <= 2).astype(np.float64)], axis=1)


Predictor = Callable[[Sequence[LabelledUtterance], Sequence[str]], npt.NDArray[np.float64]]


def _predictors(texts: Sequence[str], seed: int) -> dict[str, Predictor]:
    from sklearn.linear_model import LogisticRegression

    from helpcue_export.text_minilm import embed_texts, load_encoder

    unique = sorted(set(texts))
    emb = embed_texts(unique, load_encoder()).astype(np.float64)  # mean, then the tail
    index = {t: i for i, t in enumerate(unique)}

    def features(ts: Sequence[str], v: Variant) -> npt.NDArray[np.float64]:
        x = emb[[index[t] for t in ts]]
        x = x if v.tail else x[:, :MEAN_WIDTH]
        return np.hstack([x, length_features(ts)]) if v.length else x

    def minilm(v: Variant) -> Predictor:
        def run(train: Sequence[LabelledUtterance], test: Sequence[str]) -> npt.NDArray[np.float64]:
            y = np.array([r.label for r in train])
            head = LogisticRegression(C=v.head_c, class_weight=None if v.srcbal else "balanced", max_iter=3000,
                                      random_state=seed)
            head.fit(features([r.text for r in train], v), y,
                     sample_weight=source_balanced_weights(train) if v.srcbal else None)
            return np.asarray(head.predict_proba(features(test, v))[:, 1])
        return run

    def nb(v: Variant) -> Predictor:
        both = v.model == "nb_both"

        def run(train: Sequence[LabelledUtterance], test: Sequence[str]) -> npt.NDArray[np.float64]:
            pipe = fit_nb([r.text for r in train], [r.label for r in train], question_words=both, negations=both,
                          sample_weight=source_balanced_weights(train) if v.srcbal else None)
            return np.asarray(pipe.predict_proba(list(test))[:, 1], dtype=np.float64)
        return run

    return {name: nb(v) if v.model.startswith("nb") else minilm(v) for name, v in VARIANTS.items()}


def _scores(y: npt.NDArray[np.int64], p: npt.NDArray[np.float64]) -> dict[str, Any]:
    """F1 and its parts at the threshold, the share of calm rows flagged, and the
    trivial baseline on the same rows (always help: recall 1, precision = help share)."""
    pred = p >= THRESHOLD
    tp, fp, fn = (float(np.sum(pred & (y == 1))), float(np.sum(pred & (y == 0))), float(np.sum(~pred & (y == 1))))
    prec = tp / (tp + fp) if tp + fp else 0.0
    rec = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * prec * rec / (prec + rec) if prec + rec else 0.0
    share = float(y.mean()) if len(y) else 0.0
    calm = y == 0
    always = 2 * share / (1 + share) if share else 0.0
    return {"precision": prec, "recall": rec, "f1": f1, "n": len(y), "n_calm": int(calm.sum()), "help_share": share,
            "calm_flagged": float(np.mean(pred[calm])) if calm.any() else None,
            "always_help_f1": always, "margin_over_always_help": f1 - always}


def _part_of(r: LabelledUtterance) -> str | None:
    """The part of its corpus a row is reported in apart: TEACh's two roles, the written
    set's typed rows and transcripts."""
    if r.source == "teach":
        return r.group.rsplit(":", 1)[-1]
    if r.source == "written":
        return "asr" if r.group.endswith(":asr") else "typed"
    return None


def _scored(rows: Sequence[LabelledUtterance], p: npt.NDArray[np.float64]) -> dict[str, Any]:
    y = np.array([r.label for r in rows], dtype=np.int64)
    out = _scores(y, p)
    parts = sorted({x for x in map(_part_of, rows) if x is not None})
    if parts:
        out["parts"] = {part: _scores(y[idx], p[idx]) for part in parts
                        for idx in [np.array([_part_of(r) == part for r in rows])]}
    return out


def _train_rows(rows: Sequence[LabelledUtterance], sources: Sequence[str],
                exclude: set[str]) -> list[LabelledUtterance]:
    """The train split of ``sources``, without any text in ``exclude`` (a test set's) or of a
    probe, and one row per text (the written set may repeat a corpus text: the corpus row is
    kept)."""
    out: list[LabelledUtterance] = []
    seen = set(exclude) | {p.text for p in load_probes()}
    for r in rows:
        if r.split == "train" and r.source in sources and r.text not in seen:
            seen.add(r.text)
            out.append(r)
    return out


def select_variant(report: dict[str, Any]) -> str:
    """The variant leave one corpus out supports, among those trained on every corpus: the
    most corpora meeting the target (F1 >= always-help + :data:`TARGET_MARGIN`; IGLU not
    counted, its always-help F1 is 1), then the best worst margin — the issue's target is
    per corpus, so the corpus a variant does worst on decides. Held-out splits and probes
    play no part."""
    candidates: dict[str, dict[str, Any]] = {
        str(n): r for n, r in report["variants"].items() if set(r["trained_on"]) == set(CORPORA)}
    return max(candidates, key=lambda n: (len(candidates[n]["loco_corpora_meeting_target"]),
                                          float(candidates[n]["loco_min_margin_without_iglu"])))


def evaluate_transfer(seed: int = 0) -> dict[str, Any]:
    """Every measure of the module docstring, JSON-serialisable."""
    import torch

    machine = provenance()
    torch.set_num_threads(1)
    rows = [*load_utterances(), *load_written()]  # corpora first: a text in both stays the corpus's
    probes = load_probes()
    predictors = _predictors([r.text for r in rows] + [p.text for p in probes], seed)
    report: dict[str, Any] = {"machine": machine, "threshold": THRESHOLD, "seed": seed, "target_margin": TARGET_MARGIN,
                              "default_variant": DEFAULT_VARIANT, "variants": {}, "data": {
        "corpora": {c: {"rows": sum(r.source == c for r in rows),
                        "heldout_rows": sum(r.source == c and r.split == "heldout" for r in rows),
                        "help_share": float(np.mean([r.label for r in rows if r.source == c]))} for c in CORPORA},
        "written_parts": {part: sum(r.source == "written" and _part_of(r) == part for r in rows)
                          for part in ("typed", "asr")},
        "probes": len(probes)}}
    for name, v in VARIANTS.items():
        predict = predictors[name]
        allowed = [c for c in v.corpora if c != "written" or v.written]
        loco: dict[str, Any] = {}
        for held in CORPORA:
            test = [r for r in rows if r.source == held]
            train = _train_rows(rows, [c for c in allowed if c != held], {r.text for r in test})
            loco[held] = _scored(test, predict(train, [r.text for r in test]))
        heldout = [r for r in rows if r.split == "heldout"]
        train_all = _train_rows(rows, allowed, {r.text for r in heldout})
        p_held = predict(train_all, [r.text for r in heldout])
        in_corpus = {c: _scored([r for r in heldout if r.source == c],
                                p_held[[i for i, r in enumerate(heldout) if r.source == c]]) for c in CORPORA}
        p_probe = predict(train_all, [p.text for p in probes])
        kinds: dict[str, Any] = {}
        for kind in sorted({p.kind for p in probes}):
            idx = [i for i, p in enumerate(probes) if p.kind == kind]
            want = probes[idx[0]].label
            ok = [(p_probe[i] >= THRESHOLD) == (want == 1) for i in idx]
            kinds[kind] = {"n": len(idx), "want": "above 0.5" if want else "below 0.5",
                           "share_right": float(np.mean(ok)), "mean_p": float(np.mean(p_probe[idx])),
                           "wrong": sorted(probes[i].text for i, good in zip(idx, ok, strict=True) if not good)}
        margins = [loco[c]["margin_over_always_help"] for c in CORPORA if c != "iglu"]
        report["variants"][name] = {
            "trained_on": allowed, "head_c": v.head_c, "tail": v.tail, "length_features": v.length,
            "source_balanced": v.srcbal,
            "leave_one_corpus_out": loco, "in_corpus": in_corpus,
            "loco_min_margin_without_iglu": float(min(margins)),
            "loco_corpora_meeting_target": sorted(c for c in CORPORA if c != "iglu"
                                                  and loco[c]["margin_over_always_help"] >= TARGET_MARGIN),
            "probes": {"kinds": kinds, "share_right": float(np.mean(
                [(p_probe[i] >= THRESHOLD) == (p.label == 1) for i, p in enumerate(probes)])),
                "p_help": {p.text: float(p_probe[i]) for i, p in enumerate(probes)}},
        }
        logger.info("%s: LOCO F1 %s", name, {k: round(x["f1"], 3) for k, x in loco.items()})
    report["selected_variant"] = select_variant(report)
    report["load_average_end"] = load_average()
    return report


_NAMES = {"msdc": "MSDC", "iglu": "IGLU", "lego": "Lego", "teach": "TEACh", "cookdial": "CookDial",
          "written": "written"}


def _cell(x: dict[str, Any], corpus: str) -> str:
    if corpus == "iglu":  # help-seeking rows only: F1 is recall's function, no calm rows
        return f"{x['f1']:.3f} (R {x['recall']:.2f})"
    return f"{x['f1']:.3f} / {x['calm_flagged']:.2f}"


def _table(report: dict[str, Any], key: str) -> list[str]:
    v = _in_order(report["variants"])
    base = v[report["default_variant"]][key]
    lines = ["| variant | " + " | ".join(_NAMES[c] for c in CORPORA) + " |", "|---|" + "---|" * len(CORPORA),
             "| baseline: always help (F1 / help share) | " + " | ".join(
                 f"{base[c]['always_help_f1']:.3f} / {base[c]['help_share']:.2f}" for c in CORPORA) + " |"]
    for name, r in v.items():
        bold = "**" if name == report["default_variant"] else ""
        lines.append(f"| {bold}{name}{bold} | " + " | ".join(_cell(r[key][c], c) for c in CORPORA) + " |")
    return lines


def _in_order(variants: dict[str, Any]) -> dict[str, Any]:
    """The variants in :data:`VARIANTS`' order (the saved JSON sorts its keys)."""
    return {n: variants[n] for n in [*[n for n in VARIANTS if n in variants],
                                     *sorted(n for n in variants if n not in VARIANTS)]}


def markdown_report(report: dict[str, Any]) -> str:
    """The report's tables (leave-one-corpus-out, its parts, in-corpus, probes) as markdown."""
    v = _in_order(report["variants"])
    default = report["default_variant"]
    first = v[default]
    lines = ["Leave one corpus out: trained on the train split of every other corpus (the `_old` variants: of "
             "MSDC, IGLU, Lego and the written set only), tested on every row of the corpus left out. Cells: F1 at "
             "0.5 / share of calm rows flagged (P >= 0.5); IGLU has help-seeking rows only, so its cell is F1 "
             "(recall). Rows: n = " + ", ".join(
                 f"{_NAMES[c]} {first['leave_one_corpus_out'][c]['n']}" for c in CORPORA) + ".", ""]
    lines += _table(report, "leave_one_corpus_out")
    lines += ["", f"Margin over always-help, leave one corpus out (target: >= {report['target_margin']:.2f} on "
              "every corpus; IGLU: always-help is 1.0 there, not counted):", "",
              "| variant | " + " | ".join(_NAMES[c] for c in CORPORA if c != "iglu") + " | corpora meeting it |",
              "|---|" + "---|" * len(CORPORA)]
    for name, r in v.items():
        x = r["leave_one_corpus_out"]
        name = f"**{name}**" if name == report["selected_variant"] else name
        lines.append(f"| {name} | " + " | ".join(f"{x[c]['margin_over_always_help']:+.3f}" for c in CORPORA
                                                 if c != "iglu")
                     + f" | {len(r['loco_corpora_meeting_target'])} of {len(CORPORA) - 1} |")
    lines += ["", f"Selected by leave one corpus out (`select_variant`: the most corpora meeting the target, then "
              f"the best worst margin, among the variants trained on every corpus): `{report['selected_variant']}`; "
              f"the bundle's default text model is `{default}`.", "",
              f"Parts, leave one corpus out, `{default}` (calm flagged = share of its label-0 rows at P >= 0.5; "
              "a part with no help-seeking rows has no F1):", "",
              "| corpus | part | F1 | calm flagged | always-help F1 | n (calm) |", "|---|---|---|---|---|---|"]
    for c in ("teach", "written"):
        for part, x in first["leave_one_corpus_out"][c]["parts"].items():
            calm = "—" if x["calm_flagged"] is None else f"{x['calm_flagged']:.2f}"
            f1, always = ("—", "—") if x["n_calm"] == x["n"] else (f"{x['f1']:.3f}", f"{x['always_help_f1']:.3f}")
            lines.append(f"| {_NAMES[c]} | {part} | {f1} | {calm} | {always} | {x['n']} ({x['n_calm']}) |")
    lines += ["", "In corpus: trained on every train split, tested on each corpus's held-out split (the written "
              "set: batches " + "/".join(WRITTEN_HELDOUT_BATCHES) + " and their transcripts). Cells as above; "
              "rows: n = " + ", ".join(f"{_NAMES[c]} {first['in_corpus'][c]['n']}" for c in CORPORA) + ".", ""]
    lines += _table(report, "in_corpus")
    kinds = sorted(first["probes"]["kinds"])
    pk = first["probes"]["kinds"]
    lines += ["", "Probes (never trained on; trained on every train split). Share on the right side of 0.5; "
              "mean P(help):", "",
              "| variant | " + " | ".join(f"{k} ({pk[k]['want']}, n={pk[k]['n']})" for k in kinds) + " | all |",
              "|---|" + "---|" * (len(kinds) + 1)]
    for name, r in v.items():
        ks = r["probes"]["kinds"]
        lines.append(f"| {name} | " + " | ".join(f"{ks[k]['share_right']:.2f} ({ks[k]['mean_p']:.2f})" for k in kinds)
                     + f" | {r['probes']['share_right']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m helpcue_export.text_transfer", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("reports/text_transfer.json"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    report = evaluate_transfer(args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    md = markdown_report(report)
    args.out.with_suffix(".md").write_text(md, encoding="utf-8")
    sys.stdout.write(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
