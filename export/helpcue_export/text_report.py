"""Evaluation of the text models: grouped CV, held-out split, cross-task, acknowledgements.

Models compared (all at the fixed threshold 0.5, nothing tuned on any test data):

- ``nb_words``, ``nb_question``, ``nb_negation``, ``nb_both``: Naive Bayes over words,
  plus the question-word and/or negation aggregate counts (the paper's ablation);
- ``minilm``: MiniLM sentence embeddings + logistic head.

Measures:

- ``cv``: 10-fold cross-validation on the ``train`` split, folds grouped by ``group``
  (MSDC builder, IGLU target structure, Lego writing batch) and stratified by label;
  precision/recall/F1 mean and sd over folds.
- ``heldout``: trained on the whole ``train`` split, scored on the ``heldout`` split;
  P/R/F1 with 95 % bootstrap intervals resampling whole groups (1000 resamples), also
  per source.
- ``cross_task``: leave one source out (train on the other sources' train split, test
  on every row of the left-out source): the closest we have to "utterances from a task
  the model never saw". IGLU has positives only, so only its recall is meaningful.
- ``acknowledgements``: P(help) of short acknowledgements ("okay", "right", "mm hmm",
  ...): on a fixed probe list (those words are in the training data too, so this checks
  the model did not learn them as help) and as the false-positive rate over the
  held-out rows of kind ``acknowledgement``.

Predictions come from the scikit-learn pipeline and the logistic head on embeddings
computed once with the torch encoder; the exported ONNX graphs equal them within 1e-5
(see tests/test_text_model.py).

``python -m helpcue_export.text_report --out benchmarks/results/text_models.json``
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from sklearn.model_selection import StratifiedGroupKFold

from helpcue_export.text_data import LabelledUtterance, count_table, load_utterances, utterances_sha256
from helpcue_export.text_models import fit_nb

__all__ = ["ACK_PROBES", "MODELS", "evaluate_text_models", "markdown_table", "prf"]

logger = logging.getLogger(__name__)

ACK_PROBES = ("okay", "ok", "right", "mm hmm", "mhm", "yeah", "yes", "yep", "alright", "uh huh",
              "got it", "sure", "thanks", "okay thanks", "right okay", "yeah okay", "oh okay", "hmm okay")
MODELS = ("nb_words", "nb_question", "nb_negation", "nb_both", "minilm")
THRESHOLD = 0.5
N_BOOT = 1000
_NB_FLAGS = {"nb_words": (False, False), "nb_question": (True, False), "nb_negation": (False, True),
             "nb_both": (True, True)}

Predictor = Callable[[Sequence[LabelledUtterance], Sequence[str]], npt.NDArray[np.float64]]


def prf(y: npt.NDArray[np.int64], pred: npt.NDArray[np.bool_]) -> tuple[float, float, float]:
    """Precision, recall, F1 of the positive class (0 where undefined)."""
    tp = float(np.sum(pred & (y == 1)))
    fp = float(np.sum(pred & (y == 0)))
    fn = float(np.sum(~pred & (y == 1)))
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    return p, r, (2 * p * r / (p + r) if p + r else 0.0)


def _predictors(rows: Sequence[LabelledUtterance], seed: int) -> dict[str, Predictor]:
    from helpcue_export.text_minilm import embed_texts, fit_head

    t0 = time.perf_counter()
    texts = sorted({r.text for r in rows} | set(ACK_PROBES))
    emb = embed_texts(texts)
    index = {t: i for i, t in enumerate(texts)}
    logger.info("embedded %d texts in %.1f s", len(texts), time.perf_counter() - t0)

    def nb(q: bool, n: bool) -> Predictor:
        def run(train: Sequence[LabelledUtterance], test: Sequence[str]) -> npt.NDArray[np.float64]:
            pipe = fit_nb([r.text for r in train], [r.label for r in train], question_words=q, negations=n)
            return np.asarray(pipe.predict_proba(list(test))[:, 1], dtype=np.float64)
        return run

    def minilm(train: Sequence[LabelledUtterance], test: Sequence[str]) -> npt.NDArray[np.float64]:
        x = emb[[index[r.text] for r in train]]
        head = fit_head(x, [r.label for r in train], seed=seed)
        return np.asarray(head.predict_proba(emb[[index[t] for t in test]].astype(np.float64))[:, 1])

    out: dict[str, Predictor] = {name: nb(*flags) for name, flags in _NB_FLAGS.items()}
    out["minilm"] = minilm
    return out


def _score(y: npt.NDArray[np.int64], p: npt.NDArray[np.float64]) -> dict[str, float]:
    pr, rc, f1 = prf(y, p >= THRESHOLD)
    return {"precision": pr, "recall": rc, "f1": f1, "n": len(y), "n_pos": int(y.sum())}


def _cv(train: Sequence[LabelledUtterance], predict: Predictor, seed: int) -> dict[str, Any]:
    y = np.array([r.label for r in train])
    groups = np.array([r.group for r in train])
    folds = StratifiedGroupKFold(n_splits=10, shuffle=True, random_state=seed)
    per_fold: list[dict[str, float]] = []
    for tr, te in folds.split(np.zeros(len(y)), y, groups):
        p = predict([train[i] for i in tr], [train[i].text for i in te])
        per_fold.append(_score(y[te], p))
    out: dict[str, Any] = {}
    for m in ("precision", "recall", "f1"):
        v = np.array([f[m] for f in per_fold])
        out[m] = {"mean": float(v.mean()), "sd": float(v.std(ddof=1))}
    out["folds"] = per_fold
    return out


def _bootstrap(y: npt.NDArray[np.int64], p: npt.NDArray[np.float64], groups: Sequence[str],
               seed: int) -> dict[str, list[float]]:
    rng = np.random.default_rng(seed)
    names = sorted(set(groups))
    members = {g: np.array([i for i, x in enumerate(groups) if x == g]) for g in names}
    stats: list[tuple[float, float, float]] = []
    for _ in range(N_BOOT):
        pick = rng.integers(0, len(names), len(names))
        idx = np.concatenate([members[names[k]] for k in pick])
        stats.append(prf(y[idx], p[idx] >= THRESHOLD))
    arr = np.array(stats)
    lo, hi = np.percentile(arr, [2.5, 97.5], axis=0)
    return {m: [float(lo[i]), float(hi[i])] for i, m in enumerate(("precision", "recall", "f1"))}


def _heldout(train: Sequence[LabelledUtterance], held: Sequence[LabelledUtterance], predict: Predictor,
             seed: int) -> tuple[dict[str, Any], npt.NDArray[np.float64]]:
    y = np.array([r.label for r in held])
    p = predict(train, [r.text for r in held])
    out: dict[str, Any] = {**_score(y, p), "ci95": _bootstrap(y, p, [r.group for r in held], seed)}
    out["per_source"] = {}
    for src in sorted({r.source for r in held}):
        mask = np.array([r.source == src for r in held])
        out["per_source"][src] = _score(y[mask], p[mask])
    ack = np.array([r.kind == "acknowledgement" for r in held])
    out["acknowledgement_fp_rate"] = float(np.mean(p[ack] >= THRESHOLD)) if ack.any() else None
    return out, p


def _cross_task(rows: Sequence[LabelledUtterance], predict: Predictor) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for src in sorted({r.source for r in rows}):
        train = [r for r in rows if r.source != src and r.split == "train"]
        test = [r for r in rows if r.source == src]
        y = np.array([r.label for r in test])
        out[f"without_{src}"] = _score(y, predict(train, [r.text for r in test]))
    return out


def evaluate_text_models(seed: int = 0) -> dict[str, Any]:
    """Run every measure for every model in :data:`MODELS`; JSON-serialisable result."""
    import torch

    torch.set_num_threads(1)
    rows = load_utterances()
    train = [r for r in rows if r.split == "train"]
    held = [r for r in rows if r.split == "heldout"]
    predictors = _predictors(rows, seed)
    report: dict[str, Any] = {
        "data": {"counts": count_table(rows), "sha256": utterances_sha256(rows)},
        "threshold": THRESHOLD, "seed": seed, "models": {},
    }

    def measures(predict: Predictor) -> dict[str, Any]:
        held_out, _ = _heldout(train, held, predict, seed)
        probes = predict(train, list(ACK_PROBES))
        return {
            "cv": _cv(train, predict, seed),
            "heldout": held_out,
            "cross_task": _cross_task(rows, predict),
            "acknowledgement_probes": {"p_help": dict(zip(ACK_PROBES, map(float, probes), strict=True)),
                                       "mean": float(probes.mean()), "max": float(probes.max()),
                                       "share_above_threshold": float(np.mean(probes >= THRESHOLD))},
        }

    for name in MODELS:
        t0 = time.perf_counter()
        report["models"][name] = measures(predictors[name])
        logger.info("%s evaluated in %.1f s", name, time.perf_counter() - t0)

    # The trivial baseline every F1 above is read against: "always help-seeking".
    def always(_train: Sequence[LabelledUtterance], test: Sequence[str]) -> npt.NDArray[np.float64]:
        return np.ones(len(test))

    report["baselines"] = {"always_help": measures(always)}
    return report


def _row(name: str, m: dict[str, Any]) -> str:
    cv, h, x, a = m["cv"], m["heldout"], m["cross_task"], m["acknowledgement_probes"]
    lo, hi = h["ci95"]["f1"]
    return (f"| {name} | {cv['f1']['mean']:.3f} ± {cv['f1']['sd']:.3f} | {h['precision']:.3f} "
            f"| {h['recall']:.3f} | {h['f1']:.3f} [{lo:.3f}, {hi:.3f}] | {x['without_lego']['f1']:.3f} "
            f"| {x['without_msdc']['f1']:.3f} | {x['without_iglu']['recall']:.3f} | {a['mean']:.3f} / {a['max']:.3f} |")


def markdown_table(report: dict[str, Any]) -> str:
    """The report's main numbers as a markdown table, the baselines last."""
    lines = ["| model | CV F1 (mean ± sd) | held-out P | held-out R | held-out F1 [95 % CI] "
             "| Lego F1 (w/o Lego) | MSDC F1 (w/o MSDC) | IGLU R (w/o IGLU) | ack probes mean / max P |",
             "|---|---|---|---|---|---|---|---|---|"]
    lines += [_row(name, m) for name, m in report["models"].items()]
    lines += [_row(f"baseline: {name.replace('_', ' ')}", m) for name, m in report.get("baselines", {}).items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Evaluate the text models (CV, held-out, cross-task).")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/text_models.json"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    report = evaluate_text_models(args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    sys.stdout.write(markdown_table(report) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
