"""``helpcue classify-text`` on input bytes that are not clean UTF-8, run as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpcue.engine import NeedEngine


def classify(stdin: bytes, bundle: Path) -> subprocess.CompletedProcess[bytes]:
    return subprocess.run(
        [sys.executable, "-m", "helpcue.cli", "classify-text", "--bundle-path", str(bundle)],
        input=stdin,
        capture_output=True,
        timeout=600,
    )


def test_invalid_utf8_line_gives_its_own_error(engine: NeedEngine, default_bundle_dir: Path) -> None:
    stdin = b"\xef\xbb\xbfcan you help me\nc\xe9 pas possible\n\xff\xfe\nokay\n"
    out = classify(stdin, default_bundle_dir)
    assert out.returncode == 0, out.stderr
    text = out.stdout.decode("utf-8")  # strict: the output is valid UTF-8
    rows = [json.loads(line) for line in text.splitlines()]
    assert len(rows) == 4
    # the byte-order mark is not part of the first utterance
    assert rows[0]["text"] == "can you help me"
    assert rows[0]["p_help"] == pytest.approx(float(engine.score_texts(["can you help me"])[0]), abs=1e-6)
    assert rows[1] == {"text": "c\ufffd pas possible", "error": "not valid UTF-8: byte 0xe9 at offset 1"}
    assert rows[2] == {"text": "\ufffd\ufffd", "error": "not valid UTF-8: byte 0xff at offset 0"}
    assert rows[3]["text"] == "okay" and 0.0 <= rows[3]["p_help"] <= 1.0
    for row in rows:  # no lone surrogates anywhere: every string encodes as UTF-8
        for v in row.values():
            if isinstance(v, str):
                v.encode("utf-8")


def test_help_documents_per_line_errors() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "helpcue.cli", "classify-text", "--help"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0
    assert "not valid UTF-8" in out.stdout and "blank line" in out.stdout
