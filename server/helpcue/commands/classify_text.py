"""``helpcue classify-text``: one utterance per line on stdin → one JSON object per line.

Each output line is ``{"text": ..., "p_help": float}`` from the bundle's ONNX text
model. A line that cannot be scored gives ``{"text": ..., "error": ...}`` instead, and the
stream goes on: a blank line, a line over the length limit (its first 80 characters are
echoed), or a line that is not valid UTF-8 (echoed with U+FFFD in place of the bad bytes;
the error names the first bad byte). Output is always valid UTF-8 JSON; a UTF-8 byte-order
mark at the start of the input is skipped.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from helpcue.bundle import read_manifest, resolve_bundle
from helpcue.inputs import MAX_TEXT_CHARS
from helpcue.text import TextClassifier

#: Lines scored per onnxruntime call.
BATCH_LINES = 256


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "classify-text",
        help="P(help) of each utterance read from stdin, as JSON lines",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--bundle", default="default", help="bundle name (default: %(default)s)")
    p.add_argument("--version", type=int, default=None, help="bundle version (default: highest)")
    p.add_argument("--bundle-path", type=Path, default=None, help="a bundle folder, instead of name/version")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    folder = args.bundle_path or resolve_bundle(args.bundle, args.version)
    ref = read_manifest(folder)
    clf = TextClassifier.load(folder, ref.manifest["components"]["text"])
    out = sys.stdout
    batch: list[tuple[str, str | None]] = []  # (text, error), in input order

    def flush() -> None:
        good = [t for t, err in batch if err is None]
        ps = iter(clf.predict(good).tolist()) if good else iter(())
        for t, err in batch:
            row: dict[str, Any] = {"text": t, "p_help": next(ps)} if err is None else {"text": t, "error": err}
            out.write(json.dumps(row) + "\n")
        out.flush()
        batch.clear()

    for number, raw in enumerate(sys.stdin.buffer):
        text, bad_utf8 = _decode(raw.rstrip(b"\r\n").removeprefix(b"\xef\xbb\xbf" if number == 0 else b""))
        if bad_utf8 is not None:
            batch.append((text if len(text) <= MAX_TEXT_CHARS else text[:80], bad_utf8))
        elif not text.strip():
            batch.append((text, "empty text"))
        elif len(text) > MAX_TEXT_CHARS:
            batch.append((text[:80], f"text has {len(text)} characters, limit {MAX_TEXT_CHARS}"))
        else:
            batch.append((text, None))
        if len(batch) >= BATCH_LINES:
            flush()
    if batch:
        flush()
    return 0


def _decode(raw: bytes) -> tuple[str, str | None]:
    """A line's text and, when it is not valid UTF-8, the error (text then has U+FFFD for bad bytes)."""
    try:
        return raw.decode("utf-8"), None
    except UnicodeDecodeError as exc:
        byte = raw[exc.start]
        return raw.decode("utf-8", errors="replace"), f"not valid UTF-8: byte 0x{byte:02x} at offset {exc.start}"
