"""The default bundle's task vocabulary, derived from the labelled text set.

    python -m helpcue_export.task_vocabulary [--check]

The speech recogniser is told which words the task makes likely (:mod:`helpcue.vocabulary`).
For the default bundle these come from its own training text, ``data/text/utterances.csv``
(the ``train`` split of its three building sources, MSDC, IGLU and the Lego set:
:data:`SOURCE_ORDER`; the household and cooking corpora TEACh and CookDial are training
text of the text model but not of the vocabulary, which stays the building tasks'), by a
rule anyone can rerun:

1. words are the text's tokens (``[a-z]+('[a-z]+)?``, after the same normalisation the
   text model sees);
2. a word is a candidate when it has at least :data:`MIN_LETTERS` letters, occurs in at
   least :data:`MIN_TEXTS` distinct texts, and is not in :data:`COMMON_WORDS` (function
   words and everyday verbs, adjectives and adverbs that any English recogniser expects:
   a vocabulary is there for the task's own words, and every entry costs prompt space);
3. within each source (MSDC, IGLU, the Lego set) the candidates are ranked by the share
   of that source's texts they occur in (ties alphabetically), so that each task's own
   words count however large the other corpora are;
4. the sources take turns, in that order, each giving its next-ranked word not already
   taken, until :data:`SIZE` words are taken; the vocabulary lists them in that order.

The result is written to ``data/text/task_vocabulary.txt`` (committed; ``--check`` and a
test rebuild it and compare), which :mod:`helpcue_export.build_bundle` puts in the
manifest as ``components.vocabulary``. It holds the building tasks' part names (block,
brick, piece, tower...), colours, and the spatial words of their instructions.
"""

from __future__ import annotations

import argparse
import collections
import functools
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from helpcue.vocabulary import MAX_BUNDLE_ENTRIES, Vocabulary, read_vocabulary_file

from helpcue_export.text_data import DATA_DIR, LabelledUtterance, load_utterances

__all__ = ["COMMON_WORDS", "MIN_LETTERS", "MIN_TEXTS", "SIZE", "VOCABULARY_PATH", "derive_vocabulary",
           "load_task_vocabulary"]

VOCABULARY_PATH = DATA_DIR / "task_vocabulary.txt"
MIN_LETTERS = 3
MIN_TEXTS = 3
SIZE = 60
#: The order in which the sources take turns.
SOURCE_ORDER = ("lego", "msdc", "iglu")
_TOKEN = re.compile(r"[a-z]+(?:'[a-z]+)?")
_COMMON_WORDS_TEXT = """
a about above across after again against all almost along already also although always am among an and another
any anything anyway anywhere are aren't around as ask at away back bad be because been before being below
between big bit both but by call came can can't cannot come could couldn't did didn't do does doesn't doing done
don't down during each either else enough even ever every everything exactly far feel few find fine first for
from get getting give go goes going gone good got great had has hasn't have haven't having he hello help her
here hers hey hi him his how however i i'll i'm i've if in instead into is isn't it it's its just keep kind know
last least left less let let's like little long look looking looks lot made make many may maybe me mean meant
might mine more most much must my need needs never new next nice no none not nothing now of off oh ok okay on
once one only or other our out over own part please put quite rather re really right said same say see seem
seems should shouldn't show since so some something sometimes sorry still such sure take tell than thank
thanks that that's thats the their them then there there's these they they're thing things think this those
though thought through time to too try trying two under understand until up us use used very wait want was
wasn't way we well were weren't what what's when where which while who whole why will with without won't
would wouldn't yeah yes yet you you're your yours hmm umm uhm ones
cool easy hard ready works work wrong supposed repeat fits alright starting check figure
"""
#: Words every English recogniser expects; not task vocabulary.
COMMON_WORDS = frozenset(_COMMON_WORDS_TEXT.split())


def _rank(counts: collections.Counter[str], word: str) -> tuple[int, str]:
    return -counts[word], word


def derive_vocabulary(rows: Sequence[LabelledUtterance], size: int = SIZE) -> list[str]:
    """The vocabulary the rule in the module docstring gives for ``rows`` (train split of
    the :data:`SOURCE_ORDER` sources only)."""
    per_source: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    overall: collections.Counter[str] = collections.Counter()
    for r in rows:
        if r.split != "train" or r.source not in SOURCE_ORDER:
            continue
        in_text = set(_TOKEN.findall(r.text))
        per_source[r.source].update(in_text)
        overall.update(in_text)
    ranked: dict[str, list[str]] = {}
    for source, counts in per_source.items():
        ok = [w for w in counts
              if overall[w] >= MIN_TEXTS and len(w.replace("'", "")) >= MIN_LETTERS and w not in COMMON_WORDS]
        ranked[source] = sorted(ok, key=functools.partial(_rank, counts))
    out: list[str] = []
    taken: set[str] = set()
    turns = [ranked[s] for s in SOURCE_ORDER if s in ranked]
    position = [0] * len(turns)
    while len(out) < size and any(p < len(r) for p, r in zip(position, turns, strict=True)):
        for i, words in enumerate(turns):
            while position[i] < len(words) and words[position[i]] in taken:
                position[i] += 1
            if position[i] < len(words) and len(out) < size:
                out.append(words[position[i]])
                taken.add(words[position[i]])
                position[i] += 1
    return out


def load_task_vocabulary(path: Path = VOCABULARY_PATH) -> Vocabulary:
    """The committed task vocabulary (checked by :mod:`helpcue.vocabulary`'s rules)."""
    return read_vocabulary_file(path, max_entries=MAX_BUNDLE_ENTRIES)


def render(words: Sequence[str]) -> str:
    head = ("# Task vocabulary of the default bundle: derived from data/text/utterances.csv (train split)\n"
            "# by python -m helpcue_export.task_vocabulary (the rule is in its docstring). Do not edit.\n")
    return head + "".join(f"{w}\n" for w in words)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m helpcue_export.task_vocabulary", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="compare with the committed file instead of writing it")
    args = ap.parse_args(argv)
    text = render(derive_vocabulary(load_utterances()))
    if args.check:
        same = VOCABULARY_PATH.is_file() and VOCABULARY_PATH.read_text(encoding="utf-8") == text
        print(f"{VOCABULARY_PATH}: {'up to date' if same else 'stale (rerun without --check)'}")
        return 0 if same else 1
    VOCABULARY_PATH.write_text(text, encoding="utf-8")
    print(VOCABULARY_PATH)
    return 0


if __name__ == "__main__":
    sys.exit(main())
