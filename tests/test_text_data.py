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
    SOURCES,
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
    for source in ("msdc", "lego", "teach", "cookdial"):
        for split in ("train", "heldout"):
            assert {r.label for r in rows if r.source == source and r.split == split} == {0, 1}


def test_groups_do_not_span_splits_within_lego_iglu_teach_cookdial(rows: list) -> None:  # type: ignore[type-arg]
    split_of: dict[str, set[str]] = collections.defaultdict(set)
    for r in rows:
        if r.source in ("lego", "iglu", "teach", "cookdial"):
            split_of[r.group].add(r.split)
    assert all(len(s) == 1 for s in split_of.values())


def test_texts_are_normalised_and_kinds_valid(rows: list) -> None:  # type: ignore[type-arg]
    assert all(r.text and normalize_text(r.text) == r.text for r in rows)
    assert {r.kind for r in rows} == set(KINDS)
    assert {r.source for r in rows} == set(SOURCES) == {"msdc", "iglu", "lego", "teach", "cookdial"}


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


SHARED = pytest.mark.skipif(not DEFAULT_SOURCE_DIR.is_dir(),
                            reason=f"the shared corpora are not at {DEFAULT_SOURCE_DIR}")


def _shared_rows(name: str) -> list[dict[str, str]]:
    with (DEFAULT_SOURCE_DIR / name / f"{name}.csv").open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def test_teach_and_cookdial_rows_carry_their_licences_beside_them() -> None:
    notice = (DATA_DIR / "NOTICE.md").read_text(encoding="utf-8")
    cdla = (DATA_DIR / "LICENSE-CDLA-Sharing-1.0.txt").read_text(encoding="utf-8")
    assert "Community Data License Agreement – Sharing – Version 1.0" in cdla
    assert "3.5 This Agreement imposes no obligations or restrictions on Your Use or Publication of Results." in cdla
    assert "Amazon.com, Inc." in (DATA_DIR / "NOTICE-TEACh.txt").read_text(encoding="utf-8")
    assert "Copyright (c) 2022 Yiwei Jiang" in (DATA_DIR / "LICENSE-CookDial-MIT.txt").read_text(encoding="utf-8")
    assert "CookDial" in (DATA_DIR / "NOTICE-CookDial.txt").read_text(encoding="utf-8")
    for needed in ("| `teach` |", "| `cookdial` |", "CDLA-Sharing-1.0", "LICENSE-CDLA-Sharing-1.0.txt",
                   "NOTICE-TEACh.txt", "Enhanced Data", "LICENSE-CookDial-MIT.txt"):
        assert needed in notice, needed


@SHARED
def test_teach_keeps_its_split_and_uses_only_calm_commander_descriptions(rows: list) -> None:  # type: ignore[type-arg]
    ours = {r.text: r for r in rows if r.source == "teach"}
    assert len(ours) > 5000
    games_by_split: dict[str, set[str]] = collections.defaultdict(set)
    for row in _shared_rows("teach"):
        place, _, role = row["source_id"].rsplit(":", 2)
        games_by_split[row["split"]].add(f"teach:{place.split('/', 1)[1]}:{role}")
    want = {"train": "train", "dev": "heldout", "test": "heldout"}
    for r in ours.values():
        game_split = next(s for s, games in games_by_split.items() if r.group in games)
        # a held-out text comes from a dev/test game; a train text may also occur there (dedup: train wins)
        assert r.split == want[game_split] or r.split == "train", r
    commander = [r for r in ours.values() if r.group.endswith(":commander")]
    assert commander and all(r.label == 0 and r.kind in ("statement", "acknowledgement") for r in commander)
    assert {r.split for r in commander} == {"train", "heldout"}
    assert {r.label for r in ours.values() if r.group.endswith(":follower")} == {0, 1}
    # commander questions and the imperatives the dialogue acts missed are not calm rows
    assert "check the cabinet under the sink" not in ours or ours["check the cabinet under the sink"].label == 1
    assert not [r.text for r in commander if r.text.split()[0] in ("put", "check", "grab", "take", "open")]
    said: dict[bool, set[str]] = collections.defaultdict(set)
    for x in _shared_rows("teach"):
        if x["source_id"].endswith(":commander"):
            said["?" in x["text"]].add(normalize_text(x["text"]))
    only_asked = said[True] - said[False]
    assert "can you go to the sink" in only_asked and not only_asked & {r.text for r in commander}


@SHARED
def test_cookdial_uses_the_cook_only_and_keeps_its_split(rows: list) -> None:  # type: ignore[type-arg]
    ours = {r.text: r for r in rows if r.source == "cookdial"}
    assert len(ours) > 3000 and {r.label for r in ours.values()} == {0, 1}
    shared = _shared_rows("cookdial")
    agent_only = ({normalize_text(x["text"]) for x in shared if x["source_id"].endswith(":agent")}
                  - {normalize_text(x["text"]) for x in shared if x["source_id"].endswith(":user")})
    assert agent_only and not agent_only & set(ours)
    split_of = {f"cookdial:{x['source_id'].rsplit(':', 2)[0]}": x["split"] for x in shared}
    for r in ours.values():
        assert r.split == "train" if split_of[r.group] == "train" else r.split in ("heldout", "train"), r
    assert sum(r.split == "heldout" for r in ours.values()) > 300


def test_every_new_row_has_a_kind_the_simulator_draws(rows: list) -> None:  # type: ignore[type-arg]
    for source in ("teach", "cookdial"):
        kinds = collections.Counter((r.label, r.kind) for r in rows if r.source == source)
        assert {k for _, k in kinds} <= set(KINDS)
        assert all(label == 1 for label, k in kinds if k in ("help_request", "clarification", "uncertainty"))
        assert all(label == 0 for label, k in kinds if k in ("acknowledgement", "statement"))
        for kind in KINDS:
            assert kinds[(int(kind not in ("acknowledgement", "statement")), kind)] > 0, (source, kind)
