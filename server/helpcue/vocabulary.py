"""Task vocabulary: the words and short phrases speech recognition should expect.

A bundle carries the vocabulary of the task it was trained for (part names, colours,
the task's verbs: ``components.vocabulary`` in its manifest); a session may add words
of its own (``SessionConfig.vocabulary``, ``helpcue score --vocabulary FILE``,
``helpcue-client stream --vocabulary FILE``, a recording folder's ``vocabulary.txt``).
The recogniser gets the session's words first, then the bundle's
(:meth:`Vocabulary.merged`); what each backend does with them is in
:mod:`helpcue.audio.asr`.

An *entry* is a word or a phrase of at most :data:`MAX_ENTRY_WORDS` words and
:data:`MAX_ENTRY_CHARS` characters: letters and digits, words separated by one space,
and a hyphen or an apostrophe inside a word (``two-by-four``, ``don't``). Entries are
compared without case; a repeated entry is kept once (the first spelling). Limits:
:data:`MAX_BUNDLE_ENTRIES` in a bundle, :data:`MAX_SESSION_ENTRIES` added by a session,
and a vocabulary file of at most :data:`MAX_FILE_BYTES`. Every violation is an
:class:`~helpcue.errors.InputError` naming the entry (``config.vocabulary[3]``,
``words.txt:7``).

A vocabulary file is UTF-8 text, one entry per line; blank lines and lines starting
with ``#`` are skipped.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from helpcue.errors import InputError

__all__ = [
    "MAX_BUNDLE_ENTRIES",
    "MAX_ENTRY_CHARS",
    "MAX_ENTRY_WORDS",
    "MAX_FILE_BYTES",
    "MAX_SESSION_ENTRIES",
    "NO_VOCABULARY",
    "VOCABULARY_FILE",
    "Vocabulary",
    "check_entries",
    "read_vocabulary_file",
]

#: Longest entry, in characters.
MAX_ENTRY_CHARS = 40
#: Most words in one entry.
MAX_ENTRY_WORDS = 4
#: Most entries a bundle carries.
MAX_BUNDLE_ENTRIES = 100
#: Most entries a session (or a scored recording) adds to its bundle's.
MAX_SESSION_ENTRIES = 50
#: Largest vocabulary file read.
MAX_FILE_BYTES = 16 * 1024
#: The name of a recording folder's vocabulary file.
VOCABULARY_FILE = "vocabulary.txt"

_ENTRY = re.compile(r"[^\W_]+(?:['’-][^\W_]+)*(?: [^\W_]+(?:['’-][^\W_]+)*)*")


def _check_entry(value: object, field: str) -> str:
    if not isinstance(value, str):
        raise InputError(f"expected a word or phrase (a string), got {type(value).__name__}", field=field)
    text = " ".join(value.split())
    shown = text if len(text) <= 60 else f"{text[:60]}..."
    if not text:
        raise InputError("empty entry; expected a word or a phrase", field=field)
    if len(text) > MAX_ENTRY_CHARS:
        raise InputError(f"entry {shown!r} has {len(text)} characters; at most {MAX_ENTRY_CHARS}", field=field)
    if len(text.split()) > MAX_ENTRY_WORDS:
        raise InputError(f"entry {shown!r} has {len(text.split())} words; at most {MAX_ENTRY_WORDS}", field=field)
    if not _ENTRY.fullmatch(text):
        raise InputError(f"entry {shown!r}: expected letters and digits, words separated by spaces, and hyphens "
                         "or apostrophes only inside a word", field=field)
    return text


def check_entries(values: Iterable[object], *, field: str, max_entries: int,
                  fields: Sequence[str] | None = None) -> tuple[str, ...]:
    """The checked entries of ``values`` (repeats dropped, first spelling kept).

    Each entry's errors name ``fields[i]`` when given, else ``field[i]``; more than
    ``max_entries`` distinct entries is an error naming ``field``."""
    if isinstance(values, (str, bytes)):
        raise InputError("expected a list of words or phrases, got one string", field=field)
    out: list[str] = []
    seen: set[str] = set()
    for i, v in enumerate(values):
        entry = _check_entry(v, fields[i] if fields is not None else f"{field}[{i}]")
        key = entry.casefold()
        if key in seen:
            continue
        seen.add(key)
        out.append(entry)
        if len(out) > max_entries:
            raise InputError(f"more than {max_entries} entries (at most {max_entries})", field=field)
    return tuple(out)


@dataclass(frozen=True, slots=True)
class Vocabulary:
    """Checked entries, in the order the recogniser should weigh them (first = most)."""

    entries: tuple[str, ...] = ()

    @classmethod
    def of(cls, values: Iterable[object], *, field: str, max_entries: int) -> Vocabulary:
        return cls(check_entries(values, field=field, max_entries=max_entries))

    def merged(self, base: Vocabulary) -> Vocabulary:
        """These entries, then those of ``base`` not already here (a session's words
        before its bundle's)."""
        seen = {e.casefold() for e in self.entries}
        return Vocabulary(self.entries + tuple(e for e in base.entries if e.casefold() not in seen))

    def __bool__(self) -> bool:
        return bool(self.entries)

    def __len__(self) -> int:
        return len(self.entries)


#: The empty vocabulary (a bundle or session without one).
NO_VOCABULARY = Vocabulary()


def read_vocabulary_file(path: Path, *, max_entries: int = MAX_SESSION_ENTRIES) -> Vocabulary:
    """The vocabulary in ``path`` (module docstring); errors name ``path`` or ``path:LINE``."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise InputError(f"vocabulary file of {size} bytes; at most {MAX_FILE_BYTES}", field=str(p))
        text = p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise InputError("no such vocabulary file", field=str(p)) from None
    except IsADirectoryError:
        raise InputError("is a folder, expected a vocabulary file", field=str(p)) from None
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text ({exc.reason} at byte {exc.start})", field=str(p)) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", field=str(p)) from None
    values, fields = [], []
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s and not s.startswith("#"):
            values.append(s)
            fields.append(f"{p}:{n}")
    return Vocabulary(check_entries(values, field=str(p), max_entries=max_entries, fields=fields))
