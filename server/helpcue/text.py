"""The text classifier at run time: utterance text -> P(the speaker needs help).

Two kinds of model can sit in a bundle, both plain ONNX graphs run with onnxruntime
(one intra-op and one inter-op thread per session):

``naive_bayes``
    The paper's model: a scikit-learn pipeline (word counts, optionally the
    question-word and negation aggregate counts, multinomial Naive Bayes) converted with
    skl2onnx. Its input is a string tensor ``text`` of shape (n, 1); its output
    ``probabilities`` has shape (n, 2) and column 1 is P(help).
``minilm``
    all-MiniLM-L6-v2 sentence embeddings with a logistic head, exported from torch as one
    graph ``(input_ids, attention_mask) -> p_help``. Tokenization happens here, outside
    the graph, with the ``tokenizers`` library and the bundle's ``tokenizer.json``.

Every text goes through :func:`normalize_text` first, the same function that built the
training data, so what the model sees at run time looks like what it was trained on
(ASR-like: lower case, no punctuation, contractions joined).

The bundle manifest's entry for the text model (written by
``helpcue_export.text_models.train_and_export_text_model``) looks like::

    {"kind": "naive_bayes", "files": {"model": "text.onnx"}, "options": {...},
     "neutral_p": 0.31, "train_data_sha256": "..."}

``neutral_p`` is the model's own P(help) on an empty text: the value the language
stream decays to when nobody speaks. For Naive Bayes it equals the training prior.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from helpcue.errors import BundleError, InputError
from helpcue.inputs import MAX_TEXT_CHARS
from helpcue.onnx_runtime import create_session

__all__ = [
    "NEGATIONS",
    "QUESTION_WORDS",
    "TEXT_MODEL_KINDS",
    "TOKEN_PATTERN",
    "TextClassifier",
    "load_minilm_tokenizer",
    "normalize_text",
]

logger = logging.getLogger(__name__)

#: Kinds of text model a bundle may carry.
TEXT_MODEL_KINDS = ("naive_bayes", "minilm")
#: Question words aggregated into one count feature (the paper's list).
QUESTION_WORDS = ("what", "who", "which", "where", "when", "how", "why")
#: Negations aggregated into one count feature (the paper's list).
NEGATIONS = (
    "no", "not", "none", "nothing", "isn't", "aren't", "don't", "won't", "wasn't",
    "weren't", "wouldn't", "shouldn't", "couldn't", "can't",
)  # fmt: skip
#: Word token pattern shared by scikit-learn and onnxruntime's (RE2) Tokenizer: a run of
#: letters/digits, optionally followed by one apostrophe part, so that "can't" and
#: "i'm" stay one token.
TOKEN_PATTERN = r"[a-z0-9]+(?:'[a-z]+)?"

# Apostrophe-less spellings (chat typing, some ASR output) of the contractions we count.
_CONTRACTIONS = {
    "dont": "don't", "cant": "can't", "isnt": "isn't", "arent": "aren't", "wont": "won't",
    "wasnt": "wasn't", "werent": "weren't", "wouldnt": "wouldn't", "shouldnt": "shouldn't",
    "couldnt": "couldn't", "didnt": "didn't", "doesnt": "doesn't", "im": "i'm",
}  # fmt: skip
_APOSTROPHES = re.compile(r"[\u2018\u2019\u02bc`´]")
_SPLIT_SUFFIX = re.compile(r"(?<=[a-z0-9])\s+'\s*(ll|m|s|re|ve|d)\b")
_SPLIT_NT = re.compile(r"(?<=[a-z])\s+n\s*'\s*t\b")
_NON_WORD = re.compile(r"[^a-z0-9']+")
_STRAY_APOSTROPHE = re.compile(r"(?<![a-z0-9])'|'(?![a-z])")
_WORD = re.compile(r"[a-z0-9']+")


def normalize_text(text: str) -> str:
    """Return ``text`` as an ASR front end would give it.

    Lower case; curly apostrophes made straight; tokenized contractions joined again
    (``"i 'll"`` -> ``"i'll"``, ``"do n't"`` -> ``"don't"``); apostrophe-less negation
    contractions spelled with their apostrophe (``"dont"`` -> ``"don't"``); every other
    character that is not a letter, a digit or an in-word apostrophe becomes a space;
    runs of spaces collapse. May return ``""`` (e.g. for ``"?!"``).
    """
    t = _APOSTROPHES.sub("'", text.lower())
    t = _SPLIT_NT.sub("n't", t)
    t = _SPLIT_SUFFIX.sub(r"'\1", t)
    t = _NON_WORD.sub(" ", t)
    t = _STRAY_APOSTROPHE.sub(" ", t)
    words = [_CONTRACTIONS.get(w, w) for w in _WORD.findall(t)]
    return " ".join(words)


def load_minilm_tokenizer(path: Path, *, max_length_tokens: int) -> Any:
    """Load a WordPiece ``tokenizer.json`` set for batches: truncate, pad to the longest."""
    from tokenizers import Tokenizer

    tok = Tokenizer.from_file(str(path))
    tok.enable_truncation(max_length=max_length_tokens)
    tok.enable_padding(pad_id=0, pad_token="[PAD]")
    return tok


def _bundle_file(bundle_dir: Path, files: Mapping[str, Any], role: str) -> Path:
    name = files.get(role)
    if not isinstance(name, str) or not name:
        raise BundleError(f"missing file name for role {role!r}", field=f"text.files.{role}")
    path = bundle_dir / name
    if not path.is_file():
        raise BundleError(f"file not found: {path}", field=f"text.files.{role}")
    return path


class TextClassifier:
    """P(help) for utterance texts from a bundle's text model. Stateless and thread-safe
    for concurrent ``predict`` calls (onnxruntime sessions are)."""

    def __init__(
        self,
        *,
        kind: str,
        session: Any,
        neutral_p: float,
        tokenizer: Any | None = None,
    ) -> None:
        self._kind = kind
        self._session = session
        #: The onnxruntime session (its declared inputs and outputs are checked at load).
        self.onnx_session = session
        self._neutral_p = neutral_p
        self._tokenizer = tokenizer

    @classmethod
    def load(cls, bundle_dir: Path, entry: Mapping[str, Any]) -> TextClassifier:
        """Load the text model described by ``entry`` (the manifest's text entry) from
        ``bundle_dir``. Raises :class:`BundleError` naming the offending field."""
        if not isinstance(entry, Mapping):
            raise BundleError(f"expected a mapping, got {type(entry).__name__}", field="text")
        kind = entry.get("kind")
        if kind not in TEXT_MODEL_KINDS:
            raise BundleError(f"unknown text model kind {kind!r}, expected one of {TEXT_MODEL_KINDS}",
                              field="text.kind")
        files = entry.get("files")
        if not isinstance(files, Mapping):
            raise BundleError("expected a mapping of role -> file name", field="text.files")
        neutral = entry.get("neutral_p")
        if isinstance(neutral, bool) or not isinstance(neutral, (int, float)) or not (
            math.isfinite(neutral) and 0.0 <= neutral <= 1.0
        ):
            raise BundleError(f"expected a probability in [0, 1], got {neutral!r}", field="text.neutral_p")
        options = entry.get("options", {})
        if not isinstance(options, Mapping):
            raise BundleError("expected a mapping", field="text.options")
        model_path = _bundle_file(bundle_dir, files, "model")
        tokenizer = None
        if kind == "minilm":
            max_len = options.get("max_length_tokens", 128)
            if isinstance(max_len, bool) or not isinstance(max_len, int) or not 2 <= max_len <= 512:
                raise BundleError(f"expected an integer in [2, 512], got {max_len!r}",
                                  field="text.options.max_length_tokens")
            tok_path = _bundle_file(bundle_dir, files, "tokenizer")
            try:
                tokenizer = load_minilm_tokenizer(tok_path, max_length_tokens=max_len)
            except Exception as exc:  # tokenizers raises a bare Exception on a bad file
                raise BundleError(f"cannot load tokenizer {tok_path}: {exc}", field="text.files.tokenizer") from exc
        session = create_session(model_path, field="text.files.model")
        logger.info("loaded %s text model from %s", kind, model_path)
        return cls(kind=str(kind), session=session, neutral_p=float(neutral), tokenizer=tokenizer)

    @property
    def kind(self) -> str:
        """``"naive_bayes"`` or ``"minilm"``."""
        return self._kind

    @property
    def neutral_p(self) -> float:
        """The model's P(help) on an empty text (Naive Bayes: the training prior)."""
        return self._neutral_p

    def predict(self, texts: Sequence[str]) -> npt.NDArray[np.float64]:
        """P(help) per text, float64 of shape ``(len(texts),)``.

        Raises :class:`InputError` (field ``text``) for a text that is not a string, is
        empty or only white space, or is longer than ``MAX_TEXT_CHARS``. A text with no
        letters or digits (``"?!"``) is scored like the empty text.
        """
        if isinstance(texts, str):
            raise InputError("expected a sequence of strings, got one string", field="text")
        norm: list[str] = []
        for i, t in enumerate(texts):
            if not isinstance(t, str):
                raise InputError(f"expected a string at index {i}, got {type(t).__name__}", field="text")
            if not t.strip():
                raise InputError(f"empty text at index {i}", field="text")
            if len(t) > MAX_TEXT_CHARS:
                raise InputError(f"text at index {i} has {len(t)} characters, limit {MAX_TEXT_CHARS}",
                                 field="text")
            norm.append(normalize_text(t))
        if not norm:
            return np.zeros(0, dtype=np.float64)
        return self.predict_normalized(norm)

    def predict_normalized(self, texts: Sequence[str]) -> npt.NDArray[np.float64]:
        """P(help) for texts already passed through :func:`normalize_text` (may be empty)."""
        if self._kind == "naive_bayes":
            x = np.array(list(texts), dtype=object).reshape(-1, 1)
            (proba,) = self._session.run(["probabilities"], {"text": x})
            return np.asarray(proba, dtype=np.float64)[:, 1]
        if self._tokenizer is None:
            raise BundleError("minilm text model loaded without a tokenizer", field="text.files.tokenizer")
        # One text per call: a padded batch changes the float results in the last bits
        # (measured up to 1.2e-7), and P(help) must not depend on which other texts were
        # scored with it, or offline scoring and streaming would part ways.
        out = np.empty(len(texts), dtype=np.float64)
        for i, text in enumerate(texts):
            enc = self._tokenizer.encode(text)
            ids = np.array([enc.ids], dtype=np.int64)
            mask = np.array([enc.attention_mask], dtype=np.int64)
            (p,) = self._session.run(["p_help"], {"input_ids": ids, "attention_mask": mask})
            out[i] = float(np.asarray(p).reshape(-1)[0])
        return out
