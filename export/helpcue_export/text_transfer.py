"""Does the text model carry to tasks it was not trained on? Leave-one-corpus-out, probes, ablation.

    python -m helpcue_export.text_transfer --out reports/text_transfer.json   (about 2 min, one core)

Corpora: the three sources of ``data/text/utterances.csv`` (MSDC, IGLU, our Lego set).
Written data: ``data/text/help_talk.csv`` (written for this project: help-seeking and
not, in everyday tasks other than building — furniture, cooking, puzzles, computers,
bikes, origami — with short and indirect requests, acknowledgements, narration and
fragments), used for training only where a variant says so. Probes:
``data/text/probes.csv`` (written for this project, never trained on: fragments,
backchannels and acknowledgements, which should score below 0.5, and indirect requests,
which should score above it).

Measures, all at the fixed threshold 0.5 (nothing tuned on a test set):

* ``leave_one_corpus_out``: trained on the train split of the two other corpora (plus the
  written set, for variants that use it, without any of its texts that occur in the test
  corpus), tested on every row of the left-out corpus; beside it the trivial baselines on
  the same rows: always-help F1 and the share of help-seeking rows. IGLU has help-seeking
  rows only, so its always-help F1 is 1 and only recall says anything there.
* ``in_corpus``: trained on the train split of all three (plus the written set), tested on
  each corpus's held-out split, with the same baselines.
* ``probes``: P(help) of every probe for a model trained on all train splits (plus the
  written set), and the share of each kind on the right side of 0.5.

Variants (:data:`VARIANTS`), each a text model and its training data:

* ``nb_words`` / ``nb_both``: the paper's Naive Bayes without / with the question-word and
  negation counts, on the corpora;
* ``minilm``: MiniLM embeddings + class-balanced logistic regression, on the corpora (the
  bundle's model before these measures);
* ``minilm_len``: the same with two utterance-length features (log word count, and
  whether it has at most two words), for fragments;
* ``minilm_written`` / ``minilm_len_written`` / ``nb_both_written``: those, trained on the
  corpora and the written set;
* ``*_srcbal``: a cross-corpus objective: every source (corpus or the written set) has
  the same total weight, classes balanced within it
  (:func:`helpcue_export.text_models.source_balanced_weights`); ``minilm_written_srcbal``
  is the bundle's default text model.
"""

from __future__ import annotations

import argparse
import csv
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
from helpcue.text import normalize_text

from helpcue_export.text_data import DATA_DIR, LabelledUtterance, load_utterances, load_written
from helpcue_export.text_models import fit_nb, source_balanced_weights

__all__ = ["CORPORA", "PROBES_PATH", "VARIANTS", "evaluate_transfer", "length_features", "load_probes",
           "markdown_report"]

logger = logging.getLogger(__name__)

CORPORA = ("msdc", "iglu", "lego")
PROBES_PATH = DATA_DIR / "probes.csv"
THRESHOLD = 0.5
#: name → (model, trained with the written set, length features, source-balanced weights)
VARIANTS: dict[str, tuple[str, bool, bool, bool]] = {
    "nb_words": ("nb_words", False, False, False),
    "nb_both": ("nb_both", False, False, False),
    "nb_both_written": ("nb_both", True, False, False),
    "minilm": ("minilm", False, False, False),
    "minilm_len": ("minilm", False, True, False),
    "minilm_written": ("minilm", True, False, False),
    "minilm_len_written": ("minilm", True, True, False),
    "minilm_written_srcbal": ("minilm", True, False, True),
    "minilm_len_written_srcbal": ("minilm", True, True, True),
    "nb_both_written_srcbal": ("nb_both", True, False, True),
}


@dataclass(frozen=True)
class Probe:
    text: str
    label: int
    kind: str


def load_probes(path: Path = PROBES_PATH) -> list[Probe]:
    with path.open(encoding="utf-8", newline="") as f:
        return [Probe(normalize_text(r["text"]), int(r["label"]), r["kind"]) for r in csv.DictReader(f)]


def length_features(texts: Sequence[str]) -> npt.NDArray[np.float64]:
    """(n, 2): log(1 + words) / log(32) and 1.0 for texts of at most two words."""
    n = np.array([len(t.split()) for t in texts], dtype=np.float64)
    return np.stack([np.log1p(n) / math.log(32.0), (n <= 2).astype(np.float64)], axis=1)


Predictor = Callable[[Sequence[LabelledUtterance], Sequence[str]], npt.NDArray[np.float64]]


def _predictors(texts: Sequence[str], seed: int) -> dict[str, Predictor]:
    from sklearn.linear_model import LogisticRegression

    from helpcue_export.text_minilm import HEAD_C, embed_texts

    unique = sorted(set(texts))
    emb = embed_texts(unique).astype(np.float64)
    index = {t: i for i, t in enumerate(unique)}

    def features(ts: Sequence[str], with_len: bool) -> npt.NDArray[np.float64]:
        x = emb[[index[t] for t in ts]]
        return np.hstack([x, length_features(ts)]) if with_len else x

    def minilm(with_len: bool, srcbal: bool) -> Predictor:
        def run(train: Sequence[LabelledUtterance], test: Sequence[str]) -> npt.NDArray[np.float64]:
            y = np.array([r.label for r in train])
            head = LogisticRegression(C=HEAD_C, class_weight=None if srcbal else "balanced", max_iter=3000,
                                      random_state=seed)
            head.fit(features([r.text for r in train], with_len), y,
                     sample_weight=source_balanced_weights(train) if srcbal else None)
            return np.asarray(head.predict_proba(features(test, with_len))[:, 1])
        return run

    def nb(both: bool, srcbal: bool) -> Predictor:
        def run(train: Sequence[LabelledUtterance], test: Sequence[str]) -> npt.NDArray[np.float64]:
            pipe = fit_nb([r.text for r in train], [r.label for r in train], question_words=both, negations=both,
                          sample_weight=source_balanced_weights(train) if srcbal else None)
            return np.asarray(pipe.predict_proba(list(test))[:, 1], dtype=np.float64)
        return run

    out: dict[str, Predictor] = {}
    for name, (model, _written, with_len, srcbal) in VARIANTS.items():
        out[name] = nb(model == "nb_both", srcbal) if model.startswith("nb") else minilm(with_len, srcbal)
    return out


def _scores(y: npt.NDArray[np.int64], p: npt.NDArray[np.float64]) -> dict[str, float]:
    pred = p >= THRESHOLD
    tp, fp, fn = (float(np.sum(pred & (y == 1))), float(np.sum(pred & (y == 0))), float(np.sum(~pred & (y == 1))))
    prec = tp / (tp + fp) if tp + fp else 0.0
    rec = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * prec * rec / (prec + rec) if prec + rec else 0.0
    share = float(y.mean())
    return {"precision": prec, "recall": rec, "f1": f1, "n": len(y), "help_share": share,
            "always_help_f1": 2 * share / (1 + share) if share else 0.0}


def _train_rows(rows: Sequence[LabelledUtterance], written: Sequence[LabelledUtterance], sources: Sequence[str],
                use_written: bool, exclude: set[str]) -> list[LabelledUtterance]:
    base = [r for r in rows if r.split == "train" and r.source in sources]
    extra = [w for w in written if w.text not in exclude and w.text not in {r.text for r in base}] \
        if use_written else []
    return base + extra


def evaluate_transfer(seed: int = 0) -> dict[str, Any]:
    """Every measure of the module docstring, JSON-serialisable."""
    import torch

    torch.set_num_threads(1)
    rows = load_utterances()
    written = load_written()
    probes = load_probes()
    predictors = _predictors([r.text for r in rows] + [w.text for w in written] + [p.text for p in probes], seed)
    report: dict[str, Any] = {"threshold": THRESHOLD, "seed": seed, "variants": {}, "data": {
        "corpora": {c: {"rows": sum(r.source == c for r in rows),
                        "help_share": float(np.mean([r.label for r in rows if r.source == c]))} for c in CORPORA},
        "written_rows": len(written), "probes": len(probes)}}
    for name, (_model, use_written, _len, _bal) in VARIANTS.items():
        predict = predictors[name]
        loco: dict[str, Any] = {}
        for held in CORPORA:
            test = [r for r in rows if r.source == held]
            train = _train_rows(rows, written, [c for c in CORPORA if c != held], use_written, {r.text for r in test})
            y = np.array([r.label for r in test])
            loco[held] = _scores(y, predict(train, [r.text for r in test]))
        heldout = [r for r in rows if r.split == "heldout"]
        train_all = _train_rows(rows, written, CORPORA, use_written, {r.text for r in heldout})
        p_held = predict(train_all, [r.text for r in heldout])
        in_corpus = {c: _scores(np.array([r.label for r in heldout if r.source == c]),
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
        report["variants"][name] = {
            "leave_one_corpus_out": loco, "in_corpus": in_corpus,
            "probes": {"kinds": kinds, "share_right": float(np.mean(
                [(p_probe[i] >= THRESHOLD) == (p.label == 1) for i, p in enumerate(probes)])),
                "p_help": {p.text: float(p_probe[i]) for i, p in enumerate(probes)}},
        }
        logger.info("%s: LOCO F1 %s", name, {k: round(v["f1"], 3) for k, v in loco.items()})
    return report


def markdown_report(report: dict[str, Any]) -> str:
    """The report's tables (leave-one-corpus-out, in-corpus, probes) as markdown."""
    v = report["variants"]
    first = next(iter(v.values()))
    lines = ["Leave one corpus out (F1 at 0.5; train on the other two):", "",
             "| variant | MSDC F1 (P / R) | IGLU F1 (R) | Lego F1 (P / R) |", "|---|---|---|---|"]
    base = first["leave_one_corpus_out"]
    lines.append("| baseline: always help | " + " | ".join(
        f"{base[c]['always_help_f1']:.3f} (help share {base[c]['help_share']:.2f})" for c in CORPORA) + " |")
    for name, r in v.items():
        x = r["leave_one_corpus_out"]
        lines.append(f"| {name} | {x['msdc']['f1']:.3f} ({x['msdc']['precision']:.2f} / {x['msdc']['recall']:.2f}) "
                     f"| {x['iglu']['f1']:.3f} ({x['iglu']['recall']:.2f}) "
                     f"| {x['lego']['f1']:.3f} ({x['lego']['precision']:.2f} / {x['lego']['recall']:.2f}) |")
    lines += ["", "In corpus (held-out split of each corpus; trained on all train splits):", "",
              "| variant | MSDC F1 | IGLU F1 | Lego F1 |", "|---|---|---|---|"]
    base = first["in_corpus"]
    lines.append("| baseline: always help | " + " | ".join(
        f"{base[c]['always_help_f1']:.3f} (help share {base[c]['help_share']:.2f})" for c in CORPORA) + " |")
    for name, r in v.items():
        x = r["in_corpus"]
        lines.append(f"| {name} | " + " | ".join(f"{x[c]['f1']:.3f}" for c in CORPORA) + " |")
    kinds = sorted(first["probes"]["kinds"])
    pk = first["probes"]["kinds"]
    lines += ["", "Probes (share on the right side of 0.5; mean P(help)):", "",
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
