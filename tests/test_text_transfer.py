"""The written help-talk set, the probes kept apart from training, source-balanced weights, the
leave-one-corpus-out report, and the default text model on task domains in none of its training data."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpcue.engine import NeedEngine
from helpcue.text import TextClassifier, normalize_text
from helpcue_export.text_data import WRITTEN_HELDOUT_BATCHES, load_utterances, load_written
from helpcue_export.text_minilm import HEAD_C, TAIL_TOKENS
from helpcue_export.text_models import (
    TextModelSpec,
    source_balanced_weights,
    train_and_export_text_model,
    training_rows,
)
from helpcue_export.text_transfer import (
    CORPORA,
    DEFAULT_VARIANT,
    VARIANTS,
    load_probes,
    markdown_report,
    select_variant,
)
from helpcue_export.written_speech import MAX_WER, word_error_rate

REPO = Path(__file__).resolve().parents[1]
WRITTEN_CSV = REPO / "data" / "text" / "help_talk.csv"


def test_probes_are_never_trained_on() -> None:
    probes = load_probes()
    assert len(probes) == 80
    assert {p.kind for p in probes} == {"fragment", "backchannel", "acknowledgement", "indirect_request"}
    assert all(p.label == (p.kind == "indirect_request") for p in probes)
    texts = {p.text for p in probes}
    assert not texts & {w.text for w in load_written()}  # none written into our own set
    # a corpus may hold a probe's text ("okay will do" is a TEACh row): no training uses it
    assert texts & {r.text for r in load_utterances()}
    for spec in (TextModelSpec(kind="minilm"), TextModelSpec(written_data=False)):
        assert not texts & {r.text for r in training_rows(spec)}


def test_every_source_weighs_the_same_and_classes_within_it() -> None:
    rows = training_rows(TextModelSpec(kind="minilm"))
    w = source_balanced_weights(rows)
    assert w.mean() == pytest.approx(1.0)
    per_source: dict[str, float] = defaultdict(float)
    per_cell: dict[tuple[str, int], float] = defaultdict(float)
    for r, x in zip(rows, w, strict=True):
        per_source[r.source] += x
        per_cell[(r.source, r.label)] += x
    assert set(per_source) == {"msdc", "iglu", "lego", "teach", "cookdial", "written"}
    assert np.allclose(list(per_source.values()), len(rows) / 6)
    for (src, _label), total in per_cell.items():
        classes = sum(1 for s, _ in per_cell if s == src)
        assert total == pytest.approx(per_source[src] / classes)


def test_the_default_bundle_trains_on_the_written_set_with_source_weights(engine: NeedEngine) -> None:
    options = engine.ref.manifest["components"]["text"]["options"]
    assert options["written_data"] is True and options["weighting"] == "source_balanced"
    # what the source weights bought (docs/text_model.md): indirect requests heard as help,
    # acknowledgements and backchannels not
    p = engine.score_texts(["i'm not getting anywhere with this", "mine doesn't look like the one in the picture",
                            "thanks that helps", "uh huh yeah", "okay will do"])
    assert (p[:2] > 0.5).all() and (p[2:] < 0.5).all(), p


def test_the_written_set_is_well_formed(tmp_path: Path) -> None:
    rows = load_written()
    assert {r.label for r in rows} == {0, 1} and len({r.text for r in rows}) == len(rows)
    bad = tmp_path / "w.csv"
    bad.write_text("text,label\nhelp,1\n")
    with pytest.raises(ValueError, match="expected columns text,label,kind,batch,origin,voice,wer"):
        load_written(bad)
    bad.write_text("text,label,kind,batch,origin,voice,wer\nhelp,1,help_request,w01,asr,,\n")
    with pytest.raises(ValueError, match="bad row"):
        load_written(bad)  # a transcript says which voice it was spoken with



def _written_csv() -> list[dict[str, str]]:
    with WRITTEN_CSV.open(encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f))


def test_the_written_set_says_what_we_typed_and_what_our_speech_stage_heard() -> None:
    rows = _written_csv()
    typed = [r for r in rows if r["origin"] == "written"]
    heard = [r for r in rows if r["origin"] == "asr"]
    assert {r["origin"] for r in rows} == {"written", "asr"} and len(typed) + len(heard) == len(rows)
    assert not any(r["voice"] or r["wer"] for r in typed)
    voices = {r["voice"].split("/")[0] for r in heard}
    assert len(voices) >= 5  # several espeak-ng voices
    for r in heard:
        assert 0.0 < float(r["wer"]) <= MAX_WER, r
    # each transcript is of one typed row of its batch, label and kind, within the error it states
    for r in heard:
        same = [t for t in typed if (t["batch"], t["label"], t["kind"]) == (r["batch"], r["label"], r["kind"])]
        best = min(word_error_rate(normalize_text(t["text"]), normalize_text(r["text"])) for t in same)
        assert best <= float(r["wer"]) + 0.005, r  # the column is rounded to 2 decimals
    assert {r["label"] for r in heard} == {"0", "1"}


def test_the_written_set_has_calm_task_statements_of_many_domains_and_keeps_some_back() -> None:
    rows = _written_csv()
    calm = [r for r in rows if r["origin"] == "written" and r["label"] == "0" and r["kind"] == "statement"]
    assert len(calm) >= 300
    assert len({r["batch"] for r in calm}) >= 10  # one writing batch per domain (docs/text_model.md)
    held = [r for r in rows if r["batch"] in WRITTEN_HELDOUT_BATCHES]
    assert {r["label"] for r in held} == {"0", "1"} and {r["origin"] for r in held} == {"written", "asr"}
    trained = {r.text for r in training_rows(TextModelSpec(kind="minilm"))}
    assert not trained & {normalize_text(r["text"]) for r in held}
    assert not trained & {r.text for r in load_utterances() if r.split == "heldout"}


def test_the_new_written_rows_copy_no_corpus_text() -> None:
    """The batches written with the calm statements (w09 on) share no text with any corpus."""
    corpus = {r.text for r in load_utterances()}
    new = [normalize_text(r["text"]) for r in _written_csv() if r["origin"] == "written" and r["batch"] >= "w09"]
    assert len(new) >= 300 and not set(new) & corpus


@pytest.fixture(scope="module")
def transfer() -> dict[str, Any]:
    report: dict[str, Any] = json.loads((REPO / "reports" / "text_transfer.json").read_text(encoding="utf-8"))
    return report


def test_the_loco_report_covers_every_corpus_beside_always_help(transfer: dict[str, Any]) -> None:
    assert set(CORPORA) == {"msdc", "iglu", "lego", "teach", "cookdial", "written"}
    assert set(transfer["variants"]) == set(VARIANTS) and transfer["default_variant"] == DEFAULT_VARIANT
    # the default is the variant leave one corpus out picks, by the stated rule
    assert transfer["selected_variant"] == select_variant(transfer) == DEFAULT_VARIANT
    rows = [*load_utterances(), *load_written()]
    for name, variant in transfer["variants"].items():
        for key in ("leave_one_corpus_out", "in_corpus"):
            assert set(variant[key]) == set(CORPORA), (name, key)
            for corpus, x in variant[key].items():
                test = [r for r in rows if r.source == corpus and (key == "leave_one_corpus_out" or
                                                                   r.split == "heldout")]
                share = sum(r.label for r in test) / len(test)
                # the report is of the current data: its rows and its baseline
                assert x["n"] == len(test) and x["help_share"] == pytest.approx(share), (name, key, corpus)
                assert x["always_help_f1"] == pytest.approx(2 * share / (1 + share))
                assert x["margin_over_always_help"] == pytest.approx(x["f1"] - x["always_help_f1"])
                if corpus == "iglu":
                    assert x["calm_flagged"] is None and x["n_calm"] == 0
                else:
                    assert 0.0 <= x["calm_flagged"] <= 1.0 and x["n_calm"] > 0
    loco = transfer["variants"][DEFAULT_VARIANT]["leave_one_corpus_out"]
    assert set(loco["teach"]["parts"]) == {"commander", "follower"}
    assert set(loco["written"]["parts"]) == {"typed", "asr"}


def test_the_markdown_report_is_the_saved_jsons(transfer: dict[str, Any]) -> None:
    assert (REPO / "reports" / "text_transfer.md").read_text(encoding="utf-8") == markdown_report(transfer)


def test_the_probes_of_the_report_are_the_probes_file(transfer: dict[str, Any]) -> None:
    probes = load_probes()
    for variant in transfer["variants"].values():
        assert set(variant["probes"]["p_help"]) == {p.text for p in probes}
        assert sum(k["n"] for k in variant["probes"]["kinds"].values()) == len(probes)


#: Written for this test, from task domains in none of the training data (knitting,
#: pottery, stargazing, an aquarium, beekeeping): plain task statements and requests.
UNSEEN_DOMAIN_STATEMENTS = (
    "The yarn is a soft grey with little flecks of blue.",
    "I've cast on forty stitches.",
    "The clay is centred on the wheel now.",
    "The glaze came out a deep turquoise.",
    "The eyepiece is the short one with the silver ring.",
    "I can see three of Jupiter's moons.",
    "The aquarium filter is humming quietly.",
    "The hive has ten frames and the bees are calm.",
)
UNSEEN_DOMAIN_REQUESTS = (
    "Could you help me pick up this dropped stitch?",
    "Which eyepiece should I use to see the rings?",
    "I'm not sure how much water the clay needs.",
    "Can you tell me how often to feed the fish?",
)


def test_the_default_variant_is_what_the_bundle_trains() -> None:
    v = VARIANTS[DEFAULT_VARIANT]
    spec = TextModelSpec(kind="minilm")
    assert v.model == "minilm" and v.written == spec.written_data and v.srcbal == (spec.weighting == "source_balanced")
    assert v.tail == (TAIL_TOKENS > 0) and v.head_c == HEAD_C and not v.length and set(v.corpora) == set(CORPORA)


@pytest.fixture(scope="module")
def default_text_model(tmp_path_factory: pytest.TempPathFactory) -> TextClassifier:
    """The default text model trained as build_bundle trains it."""
    out = tmp_path_factory.mktemp("text")
    entry = train_and_export_text_model(TextModelSpec(kind="minilm"), out)
    head = entry["options"]["head_weights"]
    assert head["tail_tokens"] == TAIL_TOKENS and len(head["coef"]) == 768 and entry["options"]["head_C"] == HEAD_C
    return TextClassifier.load(out, entry)


#: The one statement above that the default model scores as help (0.74 the first time it
#: was measured; the sentences were written before the model was trained): a known miss,
#: reported in docs/text_model.md, not a sentence to replace with one that passes.
_KNOWN_MISSES = {"I can see three of Jupiter's moons."}


@pytest.mark.slow  # default_text_model trains the MiniLM head (~80 s)
@pytest.mark.parametrize("text", [
    pytest.param(t, marks=pytest.mark.xfail(strict=True, reason="a known miss (docs/text_model.md)"))
    if t in _KNOWN_MISSES else t for t in UNSEEN_DOMAIN_STATEMENTS])
def test_a_calm_statement_of_an_unseen_domain_is_not_help(default_text_model: TextClassifier, text: str) -> None:
    assert normalize_text(text) not in {r.text for r in training_rows(TextModelSpec(kind="minilm"))}
    assert default_text_model.predict([text])[0] < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("text", UNSEEN_DOMAIN_REQUESTS)
def test_a_request_of_an_unseen_domain_is_help(default_text_model: TextClassifier, text: str) -> None:
    assert normalize_text(text) not in {r.text for r in training_rows(TextModelSpec(kind="minilm"))}
    assert default_text_model.predict([text])[0] > 0.5
