"""Stage 1 of training: the text model, trained and exported to ONNX.

The paper's model is multinomial Naive Bayes over word counts plus two aggregate
count features, the number of question words and the number of negations in the
utterance (lists in :mod:`helpcue.text`), each switchable. Here it is one
scikit-learn pipeline::

    FeatureUnion(words:          CountVectorizer(token_pattern=TOKEN_PATTERN)
                 question_words: CountVectorizer(vocabulary=QUESTION_WORDS) -> SumColumns
                 negations:      CountVectorizer(vocabulary=NEGATIONS) -> SumColumns)
    -> MultinomialNB(alpha=1)

converted with skl2onnx (``SumColumns`` has its own small converter: one ReduceSum).
The token pattern keeps apostrophes inside tokens, so "can't" is one token that the
negation vocabulary matches, and it is RE2-compatible, so onnxruntime's Tokenizer splits
exactly as scikit-learn does.

Training data and weights (:class:`TextModelSpec`): the ``train`` split of the labelled
set, plus (``written_data``, the default) the written help-talk set
(``data/text/help_talk.csv``: help-seeking and not in everyday tasks other than
building). The labelled set has more help-seeking texts than others (the IGLU questions
are all positive), while real sessions have far fewer. ``weighting="source_balanced"``
(the default) gives every source (MSDC, IGLU, Lego, written) the same total weight,
split equally between the classes it has, so no one corpus's style — MSDC's terse
context-bound fragments, IGLU's long questions — decides what help sounds like; this is
what carries best to a corpus left out (``helpcue_export.text_transfer``).
``"class_balanced"`` weights each class to the same total over all rows, as the models
did before. Either way the prior is 0.5 and the threshold 0.5 means "more like help than
not".

``train_and_export_text_model`` is the entry point the bundle builder calls; the
stronger MiniLM variant lives in :mod:`helpcue_export.text_minilm`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from helpcue.text import NEGATIONS, QUESTION_WORDS, TOKEN_PATTERN
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.feature_extraction.text import CountVectorizer
from sklearn.naive_bayes import MultinomialNB
from sklearn.pipeline import FeatureUnion, Pipeline
from sklearn.utils.class_weight import compute_sample_weight

from helpcue_export.text_data import LabelledUtterance, load_probes, load_utterances, load_written, utterances_sha256

__all__ = [
    "NB_ALPHA",
    "ONNX_OPSET",
    "SumColumns",
    "TextModelSpec",
    "build_nb_pipeline",
    "export_nb_onnx",
    "fit_nb",
    "source_balanced_weights",
    "train_and_export_text_model",
    "training_rows",
]

logger = logging.getLogger(__name__)

#: Laplace smoothing of the Naive Bayes word counts (the scikit-learn default; not tuned).
NB_ALPHA = 1.0
#: ONNX opset of the exported graphs (ai.onnx domain).
ONNX_OPSET = 17
MODEL_FILE = "text.onnx"


@dataclass(frozen=True, kw_only=True)
class TextModelSpec:
    """Which text model to train. ``question_words``/``negations`` switch the two
    aggregate count features (Naive Bayes only); ``written_data`` adds the written
    help-talk set; ``weighting`` is ``"source_balanced"`` or ``"class_balanced"`` (module
    docstring); ``seed`` fixes any randomness."""

    kind: Literal["naive_bayes", "minilm"] = "naive_bayes"
    question_words: bool = True
    negations: bool = True
    written_data: bool = True
    weighting: Literal["source_balanced", "class_balanced"] = "source_balanced"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("naive_bayes", "minilm"):
            raise ValueError(f"kind: expected 'naive_bayes' or 'minilm', got {self.kind!r}")
        if self.weighting not in ("source_balanced", "class_balanced"):
            raise ValueError(f"weighting: expected 'source_balanced' or 'class_balanced', got {self.weighting!r}")


class SumColumns(BaseEstimator, TransformerMixin):  # type: ignore[misc]
    """Sum the columns of a count matrix into one column: the aggregate feature."""

    def fit(self, x: Any, y: Any = None) -> SumColumns:
        return self

    def __sklearn_is_fitted__(self) -> bool:
        return True  # stateless

    def transform(self, x: Any) -> npt.NDArray[np.float64]:
        return np.asarray(x.sum(axis=1), dtype=np.float64).reshape(-1, 1)


def _sum_shape(operator: Any) -> None:
    from skl2onnx.common.data_types import FloatTensorType

    n = operator.inputs[0].get_first_dimension()
    operator.outputs[0].type = FloatTensorType([n, 1])


def _sum_converter(scope: Any, operator: Any, container: Any) -> None:
    from skl2onnx.algebra.onnx_ops import OnnxReduceSumApi11

    op_version = container.target_opset
    node = OnnxReduceSumApi11(operator.inputs[0], axes=[1], keepdims=1, op_version=op_version,
                              output_names=operator.outputs[:1])
    node.add_to(scope, container)


def _register_converters() -> None:
    from skl2onnx import update_registered_converter

    update_registered_converter(SumColumns, "HelpcueSumColumns", _sum_shape, _sum_converter)


def _count_vectorizer(vocabulary: Sequence[str] | None = None) -> CountVectorizer:
    return CountVectorizer(token_pattern=TOKEN_PATTERN, lowercase=True,
                           vocabulary=list(vocabulary) if vocabulary is not None else None)


def build_nb_pipeline(*, question_words: bool = True, negations: bool = True) -> Pipeline:
    """The unfitted Naive Bayes pipeline (input: normalised texts)."""
    parts: list[tuple[str, Any]] = [("words", _count_vectorizer())]
    if question_words:
        parts.append(("question_words", Pipeline([("count", _count_vectorizer(QUESTION_WORDS)),
                                                   ("sum", SumColumns())])))
    if negations:
        parts.append(("negations", Pipeline([("count", _count_vectorizer(NEGATIONS)),
                                              ("sum", SumColumns())])))
    return Pipeline([("features", FeatureUnion(parts)), ("nb", MultinomialNB(alpha=NB_ALPHA))])


def fit_nb(texts: Sequence[str], labels: Sequence[int], *, question_words: bool = True,
           negations: bool = True, sample_weight: npt.NDArray[np.float64] | None = None) -> Pipeline:
    """Fit the Naive Bayes pipeline with ``sample_weight`` (default: class-balanced)."""
    y = np.asarray(labels, dtype=np.int64)
    if set(np.unique(y).tolist()) != {0, 1}:
        raise ValueError("labels: both classes 0 and 1 are needed to train")
    pipe = build_nb_pipeline(question_words=question_words, negations=negations)
    weights = compute_sample_weight("balanced", y) if sample_weight is None else sample_weight
    pipe.fit(list(texts), y, nb__sample_weight=weights)
    return pipe


def export_nb_onnx(pipe: Pipeline, path: Path) -> None:
    """Convert a fitted pipeline to ONNX: input ``text`` (n, 1) string, outputs ``label``
    and ``probabilities`` (n, 2) float."""
    from skl2onnx import convert_sklearn
    from skl2onnx.common.data_types import StringTensorType

    _register_converters()
    options: dict[int, dict[str, Any]] = {id(pipe.named_steps["nb"]): {"zipmap": False}}
    for _, part in pipe.named_steps["features"].transformer_list:
        cv = part if isinstance(part, CountVectorizer) else part.named_steps["count"]
        options[id(cv)] = {"locale": "C"}
    onx = convert_sklearn(pipe, initial_types=[("text", StringTensorType([None, 1]))], options=options,
                          target_opset={"": ONNX_OPSET, "ai.onnx.ml": 3})
    onx.graph.name = "helpcue_text_naive_bayes"  # skl2onnx puts a random uuid here
    path.write_bytes(onx.SerializeToString())


def source_balanced_weights(rows: Sequence[LabelledUtterance]) -> npt.NDArray[np.float64]:
    """Sample weights giving every source the same total, split equally between the
    classes present in it (mean weight 1)."""
    cells: dict[tuple[str, int], int] = {}
    for r in rows:
        cells[(r.source, r.label)] = cells.get((r.source, r.label), 0) + 1
    sources = {s for s, _ in cells}
    per_source = {s: sum(1 for (s2, _l) in cells if s2 == s) for s in sources}
    w = np.array([1.0 / (len(sources) * per_source[r.source] * cells[(r.source, r.label)]) for r in rows])
    return np.asarray(w * len(rows), dtype=np.float64)


def training_rows(spec: TextModelSpec, utterances: Sequence[LabelledUtterance] | None = None
                  ) -> list[LabelledUtterance]:
    """What :func:`train_and_export_text_model` trains on: ``utterances`` when given, else
    the ``train`` split of ``utterances.csv`` plus (``spec.written_data``) the ``train``
    rows of the written set whose texts are in no row of ``utterances.csv`` (a corpus row
    is trained on or held out as its split says); never a held-out row, nor a row whose
    text is a probe (``data/text/probes.csv``: a corpus may hold one)."""
    if utterances is not None:
        return list(utterances)
    corpora = load_utterances()
    probes = {p.text for p in load_probes()}
    rows = [u for u in corpora if u.split == "train" and u.text not in probes]
    if spec.written_data:
        seen = {r.text for r in corpora} | probes
        rows += [w for w in load_written() if w.split == "train" and w.text not in seen]
    return rows


def train_and_export_text_model(spec: TextModelSpec, out_dir: Path,
                                utterances: Sequence[LabelledUtterance] | None = None) -> dict[str, Any]:
    """Train the text model of ``spec`` and write its files into ``out_dir``.

    Trains on ``utterances`` when given, else on the ``train`` split of the repo's
    utterance set. Returns the bundle manifest's text entry::

        {"kind": ..., "files": {"model": "text.onnx", ...}, "options": {...},
         "neutral_p": P(help) of the exported model on the empty text,
         "train_data_sha256": sha256 of the training rows (helpcue_export.text_data)}

    ``neutral_p`` is computed by running the exported ONNX file through
    :class:`helpcue.text.TextClassifier`, so it is what the runtime will give.
    """
    from helpcue.text import TextClassifier

    rows = training_rows(spec, utterances)
    out_dir.mkdir(parents=True, exist_ok=True)
    texts = [r.text for r in rows]
    labels = [r.label for r in rows]
    weights = source_balanced_weights(rows) if spec.weighting == "source_balanced" else None
    if spec.kind == "naive_bayes":
        pipe = fit_nb(texts, labels, question_words=spec.question_words, negations=spec.negations,
                      sample_weight=weights)
        export_nb_onnx(pipe, out_dir / MODEL_FILE)
        files = {"model": MODEL_FILE}
        options: dict[str, Any] = {**asdict(spec), "alpha": NB_ALPHA, "token_pattern": TOKEN_PATTERN,
                                   "opset": ONNX_OPSET}
    else:
        from helpcue_export.text_minilm import train_and_export_minilm

        files, options = train_and_export_minilm(texts, labels, out_dir, seed=spec.seed, sample_weight=weights)
        options = {"kind": spec.kind, "seed": spec.seed, "written_data": spec.written_data,
                   "weighting": spec.weighting, **options}
    entry: dict[str, Any] = {"kind": spec.kind, "files": files, "options": options, "neutral_p": 0.0,
                             "train_data_sha256": utterances_sha256(rows)}
    clf = TextClassifier.load(out_dir, {**entry, "neutral_p": 0.5})
    entry["neutral_p"] = float(clf.predict_normalized([""])[0])
    logger.info("text model %s trained on %d rows, neutral_p=%.4f", spec.kind, len(rows), entry["neutral_p"])
    return entry
