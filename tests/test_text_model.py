"""The text model: features, ONNX export parity, runtime wrapper, MiniLM variant."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpcue.errors import BundleError, InputError
from helpcue.text import NEGATIONS, QUESTION_WORDS, TextClassifier, normalize_text
from helpcue_export.text_data import LabelledUtterance, load_probes, load_utterances, utterances_sha256
from helpcue_export.text_models import (
    TextModelSpec,
    build_nb_pipeline,
    fit_nb,
    train_and_export_text_model,
    training_rows,
)

ACKS = ("okay", "right", "mm hmm", "yeah", "ok", "yep", "got it")


@pytest.fixture(scope="session")
def utterances() -> list[LabelledUtterance]:
    return load_utterances()


#: Naive Bayes on the corpora alone with class-balanced weights: what fit_nb fits by default.
CORPORA_CLASS_BALANCED = TextModelSpec(written_data=False, weighting="class_balanced")


@pytest.fixture(scope="session")
def nb_bundle(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("nb")
    return out, train_and_export_text_model(CORPORA_CLASS_BALANCED, out)


def _features(texts: list[str]) -> np.ndarray:
    pipe = build_nb_pipeline()
    pipe.named_steps["features"].fit(texts)
    return np.asarray(pipe.named_steps["features"].transform(texts).toarray())


def test_aggregate_features_count_contractions_as_one_negation() -> None:
    texts = [normalize_text("I can't see what isn't there, don't know why"), "nothing no none not",
             "what who which where when how why", "i can do it", normalize_text("cant wont")]
    x = _features(texts)
    assert x[:, -2].tolist() == [2, 0, 7, 0, 0]  # question words
    assert x[:, -1].tolist() == [3, 4, 0, 0, 2]  # negations; "can" alone is not one


def test_words_keep_contractions_whole() -> None:
    pipe = build_nb_pipeline(question_words=False, negations=False)
    words = pipe.named_steps["features"].transformer_list[0][1]
    words.fit(["i can't do it isn't it"])
    assert set(words.vocabulary_) == {"i", "can't", "do", "it", "isn't"}


def test_feature_switches_change_the_feature_set() -> None:
    for q in (False, True):
        for n in (False, True):
            pipe = build_nb_pipeline(question_words=q, negations=n)
            names = [name for name, _ in pipe.named_steps["features"].transformer_list]
            assert names == ["words"] + (["question_words"] if q else []) + (["negations"] if n else [])


def test_onnx_aggregate_counts_match_sklearn(tmp_path: Path) -> None:
    """The RE2 tokenizer in onnxruntime splits like scikit-learn: a model trained on
    one-negation / one-question texts gives identical P for all of the list's words."""
    texts = [*NEGATIONS, *QUESTION_WORDS, "okay", "fine", "good", "got it", "yes", "done"]
    labels = [1] * (len(NEGATIONS) + len(QUESTION_WORDS)) + [0] * 6
    rows = [LabelledUtterance(text=t, label=y, source="t", group="g", split="train", kind="statement")
            for t, y in zip(texts, labels, strict=True)]
    entry = train_and_export_text_model(CORPORA_CLASS_BALANCED, tmp_path, rows)
    clf = TextClassifier.load(tmp_path, entry)
    probe = ["i can't", "it isn't", "what now", "why me", "can t", "i can"]
    pipe = fit_nb(texts, labels)
    np.testing.assert_allclose(clf.predict(probe), pipe.predict_proba(probe)[:, 1], atol=1e-5)


def test_onnx_equals_sklearn_on_heldout(nb_bundle: tuple[Path, dict[str, Any]],
                                        utterances: list[LabelledUtterance]) -> None:
    out, entry = nb_bundle
    train = training_rows(CORPORA_CLASS_BALANCED)
    held = [u.text for u in utterances if u.split == "heldout"]
    pipe = fit_nb([u.text for u in train], [u.label for u in train])
    clf = TextClassifier.load(out, entry)
    p_onnx = clf.predict(held)
    assert p_onnx.dtype == np.float64 and p_onnx.shape == (len(held),)
    np.testing.assert_allclose(p_onnx, pipe.predict_proba(held)[:, 1], atol=1e-5, rtol=0)


def test_entry_is_the_documented_contract(nb_bundle: tuple[Path, dict[str, Any]],
                                          utterances: list[LabelledUtterance]) -> None:
    out, entry = nb_bundle
    assert json.loads(json.dumps(entry)) == entry
    assert entry["kind"] == "naive_bayes" and entry["files"] == {"model": "text.onnx"}
    assert all((out / f).is_file() for f in entry["files"].values())
    assert entry["train_data_sha256"] == utterances_sha256(training_rows(CORPORA_CLASS_BALANCED))
    probes = {p.text for p in load_probes()}
    assert training_rows(CORPORA_CLASS_BALANCED) == [u for u in utterances if u.split == "train"
                                                     and u.text not in probes]
    assert entry["options"]["question_words"] and entry["options"]["negations"]
    clf = TextClassifier.load(out, entry)
    assert clf.neutral_p == pytest.approx(0.5, abs=1e-6)  # balanced prior, no words
    assert clf.predict(["?!"])[0] == pytest.approx(clf.neutral_p, abs=1e-6)


def test_acknowledgements_get_low_p(tmp_path: Path) -> None:
    """Naive Bayes as ``--text-model naive_bayes`` trains it (written set, source weights).
    With class-balanced weights over the corpora alone it learns "ok" as help: CookDial's
    help turns mostly open with it ("ok i did that what's next")."""
    clf = TextClassifier.load(tmp_path, train_and_export_text_model(TextModelSpec(), tmp_path))
    p = clf.predict(list(ACKS))
    assert p.max() < 0.5 and p.mean() < 0.2, dict(zip(ACKS, p, strict=True))
    assert clf.predict(["I need help"])[0] > 0.5


def test_predict_rejects_empty_text(nb_bundle: tuple[Path, dict[str, Any]]) -> None:
    clf = TextClassifier.load(*nb_bundle)
    for bad in ([""], ["ok", "   "], [None]):
        with pytest.raises(InputError) as err:
            clf.predict(bad)  # type: ignore[arg-type]
        assert err.value.field == "text"
    with pytest.raises(InputError):
        clf.predict("okay")
    assert clf.predict([]).shape == (0,)


def test_load_errors_name_the_field(nb_bundle: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    out, entry = nb_bundle
    cases = [
        ({**entry, "kind": "svm"}, out, "text.kind"),
        ({**entry, "files": {"model": "absent.onnx"}}, out, "text.files.model"),
        ({**entry, "files": {}}, out, "text.files.model"),
        ({**entry, "files": "text.onnx"}, out, "text.files"),
        ({**entry, "neutral_p": 1.5}, out, "text.neutral_p"),
        ({**entry, "kind": "minilm"}, out, "text.files.tokenizer"),
        (entry, tmp_path, "text.files.model"),
    ]
    for bad, folder, field in cases:
        with pytest.raises(BundleError) as err:
            TextClassifier.load(folder, bad)
        assert err.value.field == field, bad
    (tmp_path / "text.onnx").write_bytes(b"not an onnx file")
    with pytest.raises(BundleError, match="cannot load ONNX model"):
        TextClassifier.load(tmp_path, entry)


@pytest.mark.slow
def test_minilm_onnx_equals_torch_and_encoder_equals_reference(
    tmp_path: Path, utterances: list[LabelledUtterance]
) -> None:
    import torch
    from helpcue_export.text_minilm import MiniLMHelpModel, embed_texts, fit_head, load_encoder, minilm_dir

    torch.set_num_threads(1)
    train = [u for u in utterances if u.split == "train"][::6]
    entry = train_and_export_text_model(TextModelSpec(kind="minilm", weighting="class_balanced"), tmp_path, train)
    assert entry["files"] == {"model": "text.onnx", "tokenizer": "tokenizer.json"}
    clf = TextClassifier.load(tmp_path, entry)

    held = [u.text for u in utterances if u.split == "heldout"][::2]
    encoder = load_encoder()
    emb = embed_texts(held, encoder)
    head = fit_head(embed_texts([u.text for u in train], encoder), [u.label for u in train])
    model = MiniLMHelpModel(encoder, head.coef_[0], float(head.intercept_[0]))
    with torch.inference_mode():
        p_torch = torch.sigmoid(model.head(torch.from_numpy(emb))).squeeze(-1).numpy()
    np.testing.assert_allclose(clf.predict(held), p_torch, atol=1e-5, rtol=0)
    assert clf.predict(list(ACKS)).max() < 0.5
    assert 0.0 <= clf.neutral_p <= 1.0

    # Our torch BERT equals the reference implementation (sentence-transformers).
    from sentence_transformers import SentenceTransformer

    ref = SentenceTransformer(str(minilm_dir()), device="cpu").encode(held[:64], normalize_embeddings=True)
    assert emb.shape[1] == 768  # the mean (sentence-transformers' embedding), then the tail
    np.testing.assert_allclose(emb[:64, :384], ref, atol=1e-5)

    shutil.rmtree(tmp_path)


def test_nb_export_is_byte_identical_when_repeated(nb_bundle: tuple[Path, dict[str, Any]],
                                                   tmp_path: Path) -> None:
    out, entry = nb_bundle
    again = train_and_export_text_model(CORPORA_CLASS_BALANCED, tmp_path)
    assert again == entry
    assert (tmp_path / "text.onnx").read_bytes() == (out / "text.onnx").read_bytes()


@pytest.mark.parametrize("tail_tokens", [0, 4])
def test_a_head_of_either_width_assembles_as_its_embedding_reads(tmp_path: Path, tail_tokens: int) -> None:
    """assemble_minilm builds from a manifest's head exactly the model whose features
    training fits: 384 weights without ``tail_tokens`` (bundles built before the tail), or
    768 with it; helpcue.text runs either. A head of the wrong width is refused."""
    import torch
    from helpcue_export.text_minilm import assemble_minilm, embed_texts, load_encoder

    torch.set_num_threads(1)
    width = 384 * (2 if tail_tokens else 1)
    rng = np.random.default_rng(tail_tokens)
    coef = rng.normal(0.0, 2.0, width).astype(np.float32)
    head: dict[str, Any] = {"coef": [float(v) for v in coef], "intercept": -0.25}
    if tail_tokens:
        head["tail_tokens"] = tail_tokens
    files = assemble_minilm(head, tmp_path)
    clf = TextClassifier.load(tmp_path, {"kind": "minilm", "files": files, "options": {}, "neutral_p": 0.5})
    texts = ["ok i did that what is next", "the red one", "the pan has a non stick coating with a red handle",
             "can you help me", "i"]
    emb = embed_texts(texts, load_encoder(tail_tokens)).astype(np.float64)
    want = 1.0 / (1.0 + np.exp(-(emb @ coef.astype(np.float64) - 0.25)))
    np.testing.assert_allclose(clf.predict(texts), want, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="expected 768 weights"):
        assemble_minilm({"coef": [0.0] * 384, "intercept": 0.0, "tail_tokens": 4}, tmp_path)
    with pytest.raises(ValueError, match="expected 384 weights"):
        assemble_minilm({"coef": [0.0] * 768, "intercept": 0.0}, tmp_path)
