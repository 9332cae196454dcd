"""Invariants of the labelled utterance set (data/text/utterances.csv) and its builder."""

from __future__ import annotations

import collections
import csv
import re
from pathlib import Path

import pytest
from helpcue.text import normalize_text
from helpcue_export.text_data import (
    DATA_DIR,
    DEFAULT_SOURCE_DIR,
    KINDS,
    build_utterances,
    load_utterances,
    write_utterances,
)

BLOCK_LOG_TOKEN = re.compile(r"\b[01][a-z]{2}\d+[a-z]\b")


@pytest.fixture(scope="module")
def rows() -> list:  # type: ignore[type-arg]
    return load_utterances()


def test_default_path_is_the_repo_data_folder() -> None:
    assert (DATA_DIR / "utterances.csv").is_file()
    assert (DATA_DIR / "NOTICE.md").is_file()
    assert Path(__file__).resolve().parents[1] / "data" / "text" == DATA_DIR


def test_no_block_placement_logs(rows: list) -> None:  # type: ignore[type-arg]
    logs = [r.text for r in rows if BLOCK_LOG_TOKEN.search(r.text)]
    assert logs == []


def test_texts_unique_so_no_text_is_in_two_splits(rows: list) -> None:  # type: ignore[type-arg]
    counts = collections.Counter(r.text for r in rows)
    assert [t for t, n in counts.items() if n > 1] == []
    train = {r.text for r in rows if r.split == "train"}
    held = {r.text for r in rows if r.split == "heldout"}
    assert train and held and not train & held


def test_both_labels_in_each_split(rows: list) -> None:  # type: ignore[type-arg]
    for split in ("train", "heldout"):
        labels = {r.label for r in rows if r.split == split}
        assert labels == {0, 1}, split
    for source in ("msdc", "lego"):
        for split in ("train", "heldout"):
            assert {r.label for r in rows if r.source == source and r.split == split} == {0, 1}


def test_groups_do_not_span_splits_within_lego_and_iglu(rows: list) -> None:  # type: ignore[type-arg]
    split_of: dict[str, set[str]] = collections.defaultdict(set)
    for r in rows:
        if r.source in ("lego", "iglu"):
            split_of[r.group].add(r.split)
    assert all(len(s) == 1 for s in split_of.values())


def test_texts_are_normalised_and_kinds_valid(rows: list) -> None:  # type: ignore[type-arg]
    assert all(r.text and normalize_text(r.text) == r.text for r in rows)
    assert {r.kind for r in rows} == set(KINDS)
    assert {r.source for r in rows} == {"msdc", "iglu", "lego"}


def test_lego_set_is_varied() -> None:
    with (DATA_DIR / "lego_utterances.csv").open(encoding="utf-8", newline="") as fh:
        lego = list(csv.DictReader(fh))
    assert len(lego) >= 300
    by_kind = collections.Counter((r["kind"], r["label"]) for r in lego)
    for kind in ("help_request", "clarification", "uncertainty"):
        assert by_kind[(kind, "1")] >= 30, kind
    for kind in ("acknowledgement", "statement"):
        assert by_kind[(kind, "0")] >= 60, kind
    negation = re.compile(r"\b(no|not|nothing|don't|can't|isn't|won't)\b")
    for label in ("0", "1"):
        assert sum(1 for r in lego if r["label"] == label and negation.search(normalize_text(r["text"]))) >= 10


@pytest.mark.parametrize(
    ("raw", "want"),
    [
        ("I 'll put it there .", "i'll put it there"),
        ("I do n't know", "i don't know"),
        ("Can't find it!", "can't find it"),
        ("dont know , isnt it", "don't know isn't it"),
        ("it \u2019s ok", "it's ok"),
        ('the " hub "', "the hub"),
        ("?!", ""),
    ],
)
def test_normalize_text(raw: str, want: str) -> None:
    assert normalize_text(raw) == want


@pytest.mark.skipif(not DEFAULT_SOURCE_DIR.is_dir(),
                    reason=f"the source corpora (not vendored: their licences) are not at {DEFAULT_SOURCE_DIR}; "
                           "set HELPCUE_SHARED_DIR to the folder holding data/text")
def test_rebuild_matches_committed_csv(tmp_path: Path) -> None:
    out = tmp_path / "utterances.csv"
    write_utterances(build_utterances(DEFAULT_SOURCE_DIR), out)
    assert out.read_bytes() == (DATA_DIR / "utterances.csv").read_bytes()
