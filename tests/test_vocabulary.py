"""Task vocabularies: entry rules, bounds, files, bundles and session configs (helpcue.vocabulary)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from helpcue.bundle import read_manifest
from helpcue.engine import NeedEngine
from helpcue.errors import BundleError, InputError
from helpcue.vocabulary import (
    MAX_BUNDLE_ENTRIES,
    MAX_ENTRY_CHARS,
    MAX_FILE_BYTES,
    MAX_SESSION_ENTRIES,
    Vocabulary,
    check_entries,
    read_vocabulary_file,
)
from helpcue_client import messages as m
from helpcue_export.task_vocabulary import VOCABULARY_PATH, derive_vocabulary, load_task_vocabulary, render
from helpcue_export.text_data import load_utterances
from server_testing import RunningServer, run_session, status_of


def test_entries_follow_the_rules() -> None:
    ok = check_entries(["brick", "Two-by-four", "don't", "kessel plate", "  axle   joint ", "원", "Brick"],
                       field="w", max_entries=10)
    assert ok == ("brick", "Two-by-four", "don't", "kessel plate", "axle joint", "원")  # "Brick" is a repeat
    for bad, detail in (("", "empty entry"), ("a;b", "expected letters and digits"), ("-axle", "expected letters"),
                        ("x" * (MAX_ENTRY_CHARS + 1), f"at most {MAX_ENTRY_CHARS}"),
                        ("one two three four five", "5 words; at most 4"), ("snake_case", "expected letters")):
        with pytest.raises(InputError, match=detail) as e:
            check_entries(["brick", "wheel", bad], field="config.vocabulary", max_entries=10)
        assert e.value.field == "config.vocabulary[2]"
    with pytest.raises(InputError, match=r"\(a string\), got int") as e:
        check_entries(["brick", 3], field="config.vocabulary", max_entries=10)
    assert e.value.field == "config.vocabulary[1]"
    with pytest.raises(InputError, match="more than 3 entries") as e:
        check_entries(["a1", "b1", "c1", "d1"], field="config.vocabulary", max_entries=3)
    assert e.value.field == "config.vocabulary"
    with pytest.raises(InputError, match="got one string"):
        check_entries("brick wheel", field="config.vocabulary", max_entries=3)


def test_session_words_come_before_the_bundles() -> None:
    bundle = Vocabulary(("brick", "wheel"))
    session = Vocabulary(("Wheel", "gizmotron"))
    assert session.merged(bundle).entries == ("Wheel", "gizmotron", "brick")


def test_vocabulary_files(tmp_path: Path) -> None:
    f = tmp_path / "words.txt"
    f.write_text("# part names\nbrick\n\n  wheel  \naxle;pin\n", encoding="utf-8")
    with pytest.raises(InputError) as e:
        read_vocabulary_file(f)
    assert e.value.field == f"{f}:5"
    f.write_text("# part names\nbrick\n\n  wheel  \n", encoding="utf-8")
    assert read_vocabulary_file(f).entries == ("brick", "wheel")
    f.write_text("".join(f"w{i}\n" for i in range(MAX_SESSION_ENTRIES + 1)))
    with pytest.raises(InputError, match=f"more than {MAX_SESSION_ENTRIES}") as e:
        read_vocabulary_file(f)
    assert e.value.field == str(f)
    f.write_bytes(b"brick\n\xff\n")
    with pytest.raises(InputError, match="not UTF-8"):
        read_vocabulary_file(f)
    f.write_text("a\n" * (MAX_FILE_BYTES // 2 + 1))
    with pytest.raises(InputError, match=f"at most {MAX_FILE_BYTES}"):
        read_vocabulary_file(f)
    with pytest.raises(InputError, match="no such vocabulary file"):
        read_vocabulary_file(tmp_path / "none.txt")


def test_the_default_bundle_carries_the_derived_task_vocabulary(engine: NeedEngine) -> None:
    derived = derive_vocabulary(load_utterances())
    assert VOCABULARY_PATH.read_text(encoding="utf-8") == render(derived)  # the committed file is fresh
    assert engine.vocabulary == load_task_vocabulary()
    assert engine.vocabulary.entries == tuple(derived)
    assert {"block", "bricks", "wheel", "roof", "purple"} <= set(engine.vocabulary.entries)
    assert engine.ref.manifest["components"]["vocabulary"]["source"].startswith("data/text/task_vocabulary.txt")


def _bundle_copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "b"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("ds1"))
    return dst


def _set_vocabulary(folder: Path, entry: object) -> None:
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["components"]["vocabulary"] = entry
    (folder / "manifest.json").write_text(json.dumps(manifest))


def test_a_bundles_vocabulary_is_checked(default_bundle_dir: Path, tmp_path: Path) -> None:
    folder = _bundle_copy(default_bundle_dir, tmp_path)
    _set_vocabulary(folder, {"entries": ["brick", "a/b"]})
    with pytest.raises(BundleError) as e:
        read_manifest(folder)
    assert e.value.field == "manifest.components.vocabulary.entries[1]"
    _set_vocabulary(folder, {"entries": [f"w{i}" for i in range(MAX_BUNDLE_ENTRIES + 1)]})
    with pytest.raises(BundleError, match=f"more than {MAX_BUNDLE_ENTRIES}") as e:
        read_manifest(folder)
    assert e.value.field == "manifest.components.vocabulary.entries"
    _set_vocabulary(folder, ["brick"])
    with pytest.raises(BundleError, match="expected") as e:
        read_manifest(folder)
    assert e.value.field == "manifest.components.vocabulary"
    manifest = json.loads((folder / "manifest.json").read_text())
    del manifest["components"]["vocabulary"]
    (folder / "manifest.json").write_text(json.dumps(manifest))
    assert read_manifest(folder).vocabulary.entries == ()  # a bundle made before vocabularies


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def test_a_session_config_vocabulary_is_bounded(server: RunningServer) -> None:
    with server.client() as c:
        for words, field, detail in (
            (["brick", "gear wheel", "axle;pin"], "config.vocabulary[2]", "expected letters and digits"),
            ([f"w{i}" for i in range(MAX_SESSION_ENTRIES + 1)], "config.vocabulary", "more than 50 entries"),
            (["x" * 41], "config.vocabulary[0]", "41 characters; at most 40"),
        ):
            code, details = status_of(lambda w=words: run_session(c, m.session_config(vocabulary=w), []))
            assert code == grpc.StatusCode.INVALID_ARGUMENT
            assert details.startswith(f"{field}: ") and detail in details
        # 50 entries, repeats counted once, are fine
        words = [f"w{i}" for i in range(MAX_SESSION_ENTRIES)] + ["W0"]
        out = run_session(c, m.session_config(vocabulary=words), [])
        assert out[0].HasField("started") and out[-1].HasField("ended")
