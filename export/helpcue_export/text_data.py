"""The labelled utterance set for the text model: ``data/text/utterances.csv``.

Five sources, each text normalised with :func:`helpcue.text.normalize_text` (what an
ASR front end would give) and labelled 1 = the speaker is seeking help, 0 = not:

``msdc`` (Minecraft Structured Dialogue Corpus, CC0-1.0). Builder EDUs only.
    1: the EDU is the ``y`` of a ``Clarification_question``, ``Confirmation_question`` or
    ``Q-Elab`` relation (kind ``clarification``).
    0: the EDU is the ``y`` of ``Acknowledgement`` (kind ``acknowledgement``), of
    ``Comment`` (remarks such as "this is funky", kind ``statement``) or of
    ``Question-answer_pair`` (the builder answering the architect: "yes", "nope"), and
    of none of the three help relations, and the raw text has no "?" (an unannotated
    question is not a safe negative). Without the Comment/answer EDUs the negative
    class would be almost only "ok", and a model would learn "anything longer than ok
    is help". Other relations (Continuation, Alternation, Elaboration, Correction, ...)
    mix questions and statements and are left out. Block-placement logs (``1ok1u
    1oj1u``) and the "Mission has started" system line are dropped.
    Split: TRAIN and VAL -> ``train``; TEST_133 (which contains TEST_101 and DEV_32)
    -> ``heldout``. Group: the builder (``B29`` in game ``C51-B29-A26``); the corpus
    splits by game, so builders recur across the two splits.
``iglu`` (IGLU single-turn clarifying questions, MIT). The builder's
    ``ClarifyingQuestion`` -> 1 (kind ``clarification``). The architect's instructions
    are not used at all: they are another role's words (long imperatives), and as
    negatives they would teach the model who speaks, not whether the speaker needs help.
    Group: the target structure (``34-c135``); one fifth of the structures, chosen by a
    hash of their id, is ``heldout`` (the file has no test split).
``lego`` (written for this project, ``data/text/lego_utterances.csv``, Apache-2.0):
    a person building a Lego-like model next to a robot helper, both classes, with
    explicit requests, questions, uncertainty, thinking aloud, flow narration, short
    acknowledgements and negations in both classes. Group: the writing batch; batches
    listed in :data:`LEGO_HELDOUT_BATCHES` are ``heldout``.
``teach`` (TEACh household-task chat, ``teach/teach.csv``, CDLA-Sharing-1.0; labels as
    the file gives them, rule in its NOTICE). The follower (the one doing the task):
    both labels, as labelled. The commander (the helper who knows the task): its label-0
    rows are used too, unlike IGLU's architect, because what the extractor kept of them
    is object descriptions ("the mug is in the white drawer beside the fridge"), answers
    and acknowledgements — exactly the calm task statements a user says to a robot,
    not another role's imperatives (the extractor dropped the commander's Instruction
    turns). Two filters make that hold: a commander row whose raw text has a "?" is
    dropped (as for the follower: not a safe negative), and so is one that opens with
    an imperative verb (:data:`_IMPERATIVE_VERBS`, after fillers such as "ok", "now":
    "check the cabinet under the sink", "put it on a chair"; instructions the dialogue
    acts missed), because a command said to a robot may itself be a request.
    Group: ``teach:<game>:<role>``. Split: TEACh train -> ``train``, valid_seen and
    valid_unseen (the file's dev/test) -> ``heldout``; games never span splits.
``cookdial`` (CookDial, ``cookdial/cookdial.csv``, MIT). The user (the one cooking):
    both labels, as labelled. The agent's rows are **not** used: they are recipe
    instructions ("take a large bowl and beat 3 eggs"), amounts, and the agent's own
    verification questions ("is the oven preheated"), all labelled 0; a user's
    imperative or question to a robot is often a request, so as negatives they would
    teach the opposite of what the server needs, and who is speaking (IGLU's precedent).
    Group: ``cookdial:<dialog>``. Split: the file's train -> ``train``, dev/test ->
    ``heldout`` (by dialog).

Kinds of the two new corpora (they carry none; :func:`_kind_of`): label 1 is
``uncertainty`` when it says so ("not sure", "can't find", "didn't understand"),
``help_request`` when it asks for help or the next instruction ("help", "can you",
"what should i do", "what's next", "repeat"), else ``clarification`` ("where is the
knife", "how many cups"); label 0 is ``acknowledgement`` when every word is an
acknowledgement or greeting word ("ok thanks", "hi", "got it"), else ``statement``.

Deduplication: one row per normalised text. A text found in several sources belongs
to the first of lego, msdc, iglu, teach, cookdial (so leave-one-source-out tests never
see a training text); within that source its label is the majority of its occurrences
(a tie drops it), its split is ``train`` if any occurrence is in train (so held-out
texts are new ones), and its group is the first such occurrence's.

``python -m helpcue_export.text_data`` rebuilds the CSV from the shared ``data/text``
(:func:`helpcue_export.shared_data.shared_data_dir`)
(or ``--source DIR``); the build is deterministic (sorted rows).

Why this file is long: one short reader per source corpus (MSDC, IGLU, LEGO, TEACh,
CookDial) beside the build they feed; they share the occurrence record and the split and
kind rules, and each reader is read next to the rules it applies.
"""

from __future__ import annotations

import argparse
import collections
import csv
import hashlib
import json
import logging
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from helpcue.text import normalize_text

from helpcue_export.shared_data import shared_data_dir

__all__ = [
    "DATA_DIR",
    "KINDS",
    "LEGO_HELDOUT_BATCHES",
    "PROBES_PATH",
    "SOURCES",
    "WRITTEN_COLUMNS",
    "WRITTEN_HELDOUT_BATCHES",
    "WRITTEN_PATH",
    "LabelledUtterance",
    "Probe",
    "build_utterances",
    "count_table",
    "load_probes",
    "load_utterances",
    "load_written",
    "utterances_sha256",
    "write_utterances",
]

logger = logging.getLogger(__name__)

#: The repo's ``data/text`` folder (this file is export/helpcue_export/text_data.py).
DATA_DIR = Path(__file__).resolve().parents[2] / "data" / "text"
DEFAULT_SOURCE_DIR = shared_data_dir() / "text"
KINDS = ("help_request", "clarification", "uncertainty", "acknowledgement", "statement")
SOURCES = ("lego", "msdc", "iglu", "teach", "cookdial")
#: Writing batches of the Lego set kept out of training.
LEGO_HELDOUT_BATCHES = ("b09", "b10", "b11")
COLUMNS = ("text", "label", "source", "group", "split", "kind")

_HELP_RELATIONS = frozenset({"Clarification_question", "Confirmation_question", "Q-Elab"})
_NEG_RELATIONS = {"Acknowledgement": "acknowledgement", "Comment": "statement",
                  "Question-answer_pair": "statement"}
_BLOCK_LOG = re.compile(r"^\s*(?:[01][a-z]{2}\d+[a-z]\s*)+$")
_SYSTEM_LINES = frozenset({"mission has started"})
_ACK_WORDS = frozenset({
    "ok", "okay", "k", "kk", "yes", "yeah", "ya", "yep", "yup", "ye", "yea", "sure", "right",
    "alright", "got it", "gotcha", "no", "nope", "nah", "thanks", "thank you", "cool", "great",
    "nice", "good", "mm hmm", "mhm", "hmm", "uh huh", "ok thanks", "okay thanks", "perfect",
})  # fmt: skip
#: Words of acknowledgements and greetings: a label-0 row of TEACh or CookDial made of
#: these only is kind ``acknowledgement``.
_ACK_VOCAB = frozenset({
    "ok", "okay", "k", "kk", "yes", "yeah", "ya", "yep", "yup", "ye", "yea", "sure", "right", "alright", "all",
    "got", "it", "gotcha", "thanks", "thank", "you", "ty", "thx", "cool", "great", "nice", "good", "perfect",
    "awesome", "excellent", "wonderful", "brilliant", "fine", "fantastic", "amazing", "hi", "hii", "hello", "hey",
    "bye", "goodbye", "see", "welcome", "of", "course", "will", "do", "no", "nope", "nah", "not", "yet", "mm",
    "hmm", "mhm", "uh", "huh", "oh", "ah", "sounds", "a", "lot", "very", "much", "job", "work", "well", "done",
    "that's", "again", "so", "lovely"
})  # fmt: skip
_UNCERTAIN = re.compile(r"\b(?:not sure|unsure|don't know|no idea|confus\w*|can't (?:find|see|tell|get)|"
                        r"cannot (?:find|see)|couldn't find|don't (?:see|understand|get)|didn't (?:understand|get)|"
                        r"i'm lost|stuck)\b")
_ASKS_FOR_HELP = re.compile(r"\b(?:help|assist|can you|could you|would you|tell me|show me|repeat|"
                            r"what (?:should|do|shall|can|must|will) (?:i|we)(?: do)?|what(?:'s| is)? next|whats next|"
                            r"next step|next task|what now|what else|anything else|my task|the task|first step|"
                            r"instructions?)\b")
#: A commander row of TEACh that opens (after :data:`_FILLERS`) with one of these is an
#: instruction the dialogue acts missed, and is dropped.
_IMPERATIVE_VERBS = frozenset({
    "add", "bring", "carry", "check", "clean", "close", "come", "cook", "cut", "drop", "empty", "fill", "find",
    "finish", "get", "give", "go", "grab", "head", "hold", "keep", "leave", "let", "lets", "let's", "look", "make",
    "move", "open", "pick", "place", "please", "pour", "put", "remove", "rinse", "search", "see", "serve", "set",
    "slice", "start", "switch", "take", "throw", "toast", "try", "turn", "use", "walk", "wash", "water"
})  # fmt: skip
_FILLERS = frozenset({"ok", "okay", "now", "and", "then", "so", "next", "first", "also", "just", "great", "good",
                      "yes", "alright"})


@dataclass(frozen=True, kw_only=True)
class LabelledUtterance:
    """One row of ``utterances.csv``."""

    text: str
    label: int
    source: str
    group: str
    split: Literal["train", "heldout"]
    kind: str


@dataclass(frozen=True, kw_only=True)
class _Occurrence:
    text: str
    label: int
    source: str
    group: str
    split: Literal["train", "heldout"]
    kind: str


def _msdc_occurrences(source_dir: Path) -> list[_Occurrence]:
    files = {"train": ["msdc_TRAIN_307_bert.json", "msdc_VAL_100_bert.json"],
             "heldout": ["msdc_TEST_133_bert.json"]}
    out: list[_Occurrence] = []
    seen_games: set[str] = set()
    for split, names in files.items():
        for name in names:
            games = json.loads((source_dir / "msdc" / name).read_text(encoding="utf-8"))
            for game in games:
                if game["id"] in seen_games:
                    continue
                seen_games.add(game["id"])
                builder = game["id"].split("-")[1]
                relations: dict[int, set[str]] = collections.defaultdict(set)
                for rel in game["relations"]:
                    relations[int(rel["y"])].add(str(rel["type"]))
                for i, edu in enumerate(game["edus"]):
                    raw = str(edu["text"])
                    if edu["speaker"] != "Builder" or _BLOCK_LOG.match(raw):
                        continue
                    text = normalize_text(raw)
                    if not text or text in _SYSTEM_LINES:
                        continue
                    types = relations.get(i, set())
                    if types & _HELP_RELATIONS:
                        label, kind = 1, "clarification"
                    else:
                        neg = sorted(t for t in types if t in _NEG_RELATIONS)
                        if not neg or "?" in raw:
                            continue
                        label = 0
                        kind = "acknowledgement" if text in _ACK_WORDS else _NEG_RELATIONS[neg[0]]
                    out.append(_Occurrence(text=text, label=label, source="msdc", group=f"msdc:{builder}",
                                           split=split, kind=kind))  # type: ignore[arg-type]
    return out


def _iglu_split(group: str) -> Literal["train", "heldout"]:
    return "heldout" if int(hashlib.sha256(group.encode()).hexdigest(), 16) % 5 == 0 else "train"


def _iglu_occurrences(source_dir: Path) -> list[_Occurrence]:
    out: list[_Occurrence] = []
    with (source_dir / "iglu_clarifying_questions_train.csv").open(encoding="utf-8", newline="") as fh:
        for row in csv.DictReader(fh):
            question = (row.get("ClarifyingQuestion") or "").strip()
            text = normalize_text(question)
            if not text:
                continue
            structure = row["InitializedWorldPath"].split("/")[2]
            group = f"iglu:{structure}"
            out.append(_Occurrence(text=text, label=1, source="iglu", group=group,
                                   split=_iglu_split(group), kind="clarification"))
    return out


def _lego_occurrences(lego_csv: Path) -> list[_Occurrence]:
    out: list[_Occurrence] = []
    with lego_csv.open(encoding="utf-8", newline="") as fh:
        for n, row in enumerate(csv.DictReader(fh), start=2):
            text = normalize_text(row["text"])
            label = int(row["label"])
            kind = row["kind"].strip()
            if not text or label not in (0, 1) or kind not in KINDS:
                raise ValueError(f"{lego_csv}:{n}: bad row {row!r}")
            batch = row["batch"].strip()
            split: Literal["train", "heldout"] = "heldout" if batch in LEGO_HELDOUT_BATCHES else "train"
            out.append(_Occurrence(text=text, label=label, source="lego", group=f"lego:{batch}",
                                   split=split, kind=kind))
    return out


def _kind_of(text: str, label: int) -> str:
    """The simulator's kind of a TEACh or CookDial row (module docstring)."""
    if label == 1:
        if _UNCERTAIN.search(text):
            return "uncertainty"
        return "help_request" if _ASKS_FOR_HELP.search(text) else "clarification"
    return "acknowledgement" if all(w in _ACK_VOCAB for w in text.split()) else "statement"


def _is_imperative(text: str) -> bool:
    words = text.split()
    while words and words[0] in _FILLERS:
        words = words[1:]
    return bool(words) and words[0] in _IMPERATIVE_VERBS


def _corpus_split(split: str, where: str) -> Literal["train", "heldout"]:
    if split == "train":
        return "train"
    if split in ("dev", "test"):
        return "heldout"
    raise ValueError(f"{where}: expected split train, dev or test, got {split!r}")


def _read_task_csv(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as fh:
        reader = csv.DictReader(fh)
        if tuple(reader.fieldnames or ()) != ("text", "label", "split", "source_id"):
            raise ValueError(f"{path}: expected columns text,label,split,source_id, got {reader.fieldnames}")
        return list(reader)


def _teach_occurrences(source_dir: Path) -> list[_Occurrence]:
    path = source_dir / "teach" / "teach.csv"
    out: list[_Occurrence] = []
    for n, row in enumerate(_read_task_csv(path), start=2):
        place, _index, role = row["source_id"].rsplit(":", 2)
        game = place.split("/", 1)[1]
        label = int(row["label"])
        text = normalize_text(row["text"])
        if role not in ("follower", "commander") or label not in (0, 1):
            raise ValueError(f"{path}:{n}: bad row {row!r}")
        if not text:
            continue
        if role == "commander" and (label != 0 or "?" in row["text"] or _is_imperative(text)):
            continue
        out.append(_Occurrence(text=text, label=label, source="teach", group=f"teach:{game}:{role}",
                               split=_corpus_split(row["split"], f"{path}:{n}"), kind=_kind_of(text, label)))
    return out


def _cookdial_occurrences(source_dir: Path) -> list[_Occurrence]:
    path = source_dir / "cookdial" / "cookdial.csv"
    out: list[_Occurrence] = []
    for n, row in enumerate(_read_task_csv(path), start=2):
        dialog, _utt, role = row["source_id"].rsplit(":", 2)
        label = int(row["label"])
        if role not in ("user", "agent") or label not in (0, 1):
            raise ValueError(f"{path}:{n}: bad row {row!r}")
        text = normalize_text(row["text"])
        if role == "agent" or not text:
            continue
        out.append(_Occurrence(text=text, label=label, source="cookdial", group=f"cookdial:{dialog}",
                               split=_corpus_split(row["split"], f"{path}:{n}"), kind=_kind_of(text, label)))
    return out


def _dedupe(occurrences: Iterable[_Occurrence]) -> list[LabelledUtterance]:
    by_text: dict[str, list[_Occurrence]] = collections.defaultdict(list)
    for occ in occurrences:
        by_text[occ.text].append(occ)
    rows: list[LabelledUtterance] = []
    dropped = 0
    for text, occs in by_text.items():
        source = min((o.source for o in occs), key=SOURCES.index)
        mine = [o for o in occs if o.source == source]
        votes = collections.Counter(o.label for o in mine)
        if votes[0] == votes[1]:
            dropped += 1
            continue
        label = 1 if votes[1] > votes[0] else 0
        in_train = [o for o in mine if o.split == "train" and o.label == label]
        pick = in_train[0] if in_train else next(o for o in mine if o.label == label)
        rows.append(LabelledUtterance(text=text, label=label, source=source, group=pick.group,
                                      split=pick.split, kind=pick.kind))
    logger.info("dedupe: %d texts with tied labels dropped", dropped)
    return sorted(rows, key=lambda r: (SOURCES.index(r.source), r.split, r.group, r.text))


def build_utterances(source_dir: Path = DEFAULT_SOURCE_DIR,
                     lego_csv: Path | None = None) -> list[LabelledUtterance]:
    """Build the deduplicated, labelled utterance set from the shared corpora."""
    lego = _lego_occurrences(lego_csv or DATA_DIR / "lego_utterances.csv")
    return _dedupe([*lego, *_msdc_occurrences(source_dir), *_iglu_occurrences(source_dir),
                    *_teach_occurrences(source_dir), *_cookdial_occurrences(source_dir)])


def write_utterances(rows: Sequence[LabelledUtterance], path: Path) -> None:
    """Write ``rows`` as ``utterances.csv`` (columns :data:`COLUMNS`, LF line ends)."""
    with path.open("w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r.text, r.label, r.source, r.group, r.split, r.kind])


def load_utterances(path: Path | None = None) -> list[LabelledUtterance]:
    """Read ``utterances.csv`` (default: the repo's ``data/text/utterances.csv``)."""
    p = path or DATA_DIR / "utterances.csv"
    rows: list[LabelledUtterance] = []
    with p.open(encoding="utf-8", newline="") as fh:
        reader = csv.DictReader(fh)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise ValueError(f"{p}: expected columns {COLUMNS}, got {reader.fieldnames}")
        for n, row in enumerate(reader, start=2):
            split = row["split"]
            if split not in ("train", "heldout") or row["label"] not in ("0", "1") or row["kind"] not in KINDS:
                raise ValueError(f"{p}:{n}: bad row {row!r}")
            rows.append(LabelledUtterance(text=row["text"], label=int(row["label"]), source=row["source"],
                                          group=row["group"], split=split,  # type: ignore[arg-type]
                                          kind=row["kind"]))
    return rows


def utterances_sha256(rows: Iterable[LabelledUtterance]) -> str:
    """sha256 of the rows' (text, label, source, group, split, kind) in the given order."""
    h = hashlib.sha256()
    for r in rows:
        h.update("\t".join([r.text, str(r.label), r.source, r.group, r.split, r.kind]).encode())
        h.update(b"\n")
    return h.hexdigest()


def count_table(rows: Iterable[LabelledUtterance]) -> dict[str, dict[str, dict[str, int]]]:
    """Counts as ``{source: {split: {"0": n0, "1": n1}}}``, plus ``"all"``."""
    table: dict[str, dict[str, dict[str, int]]] = {}
    for r in rows:
        for src in (r.source, "all"):
            cell = table.setdefault(src, {}).setdefault(r.split, {"0": 0, "1": 0})
            cell[str(r.label)] += 1
    return table

#: The written help-talk set (``data/text/help_talk.csv``): everyday tasks other than
#: building, and calm task statements of many domains, as typed by us (``origin``
#: ``written``) and as the server's speech stage heard our espeak-ng renderings of them
#: (``origin`` ``asr``; :mod:`helpcue_export.written_speech`).
WRITTEN_PATH = DATA_DIR / "help_talk.csv"
WRITTEN_COLUMNS = ("text", "label", "kind", "batch", "origin", "voice", "wer")
#: Writing batches of the written set kept out of training (with their transcripts).
WRITTEN_HELDOUT_BATCHES = ("w18", "w19")
WRITTEN_ORIGINS = ("written", "asr")


def load_written(path: Path = WRITTEN_PATH) -> list[LabelledUtterance]:
    """The written help-talk set as rows of source ``written``: group ``written-<batch>``
    (``written-<batch>:asr`` for transcripts), split ``heldout`` for the batches in
    :data:`WRITTEN_HELDOUT_BATCHES`, else ``train``; texts normalised like every other
    row, and one row per text (the first: written rows come before transcripts).
    Training uses the ``train`` rows only (``docs/text_model.md``)."""
    with path.open(encoding="utf-8", newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != WRITTEN_COLUMNS:
            raise ValueError(f"{path}: expected columns {','.join(WRITTEN_COLUMNS)}, got {reader.fieldnames}")
        out: dict[str, LabelledUtterance] = {}
        for n, r in enumerate(reader, start=2):
            text, origin, batch = normalize_text(r["text"]), r["origin"], r["batch"].strip()
            if not text or r["label"] not in ("0", "1") or r["kind"] not in KINDS or origin not in WRITTEN_ORIGINS \
                    or (origin == "asr") != bool(r["voice"]) or (origin == "asr") != bool(r["wer"]):
                raise ValueError(f"{path}:{n}: bad row {r!r}")
            split: Literal["train", "heldout"] = "heldout" if batch in WRITTEN_HELDOUT_BATCHES else "train"
            group = f"written-{batch}" + (":asr" if origin == "asr" else "")
            out.setdefault(text, LabelledUtterance(text=text, label=int(r["label"]), source="written", group=group,
                                                   split=split, kind=r["kind"]))
        return list(out.values())



#: Probes (``data/text/probes.csv``, written for this project): never trained on.
PROBES_PATH = DATA_DIR / "probes.csv"


@dataclass(frozen=True)
class Probe:
    """One probe: its normalised text, the label it should get, and its kind."""

    text: str
    label: int
    kind: str


def load_probes(path: Path = PROBES_PATH) -> list[Probe]:
    """The probes, texts normalised. A corpus may hold a probe's text ("okay will do" is a
    TEACh row): training leaves such rows out, so the probes stay never trained on."""
    with path.open(encoding="utf-8", newline="") as f:
        return [Probe(normalize_text(r["text"]), int(r["label"]), r["kind"]) for r in csv.DictReader(f)]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Rebuild data/text/utterances.csv from the shared corpora.")
    ap.add_argument("--source", type=Path, default=DEFAULT_SOURCE_DIR,
                    help="folder with msdc/, teach/, cookdial/ and the IGLU csv")
    ap.add_argument("--out", type=Path, default=DATA_DIR / "utterances.csv")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    rows = build_utterances(args.source)
    write_utterances(rows, args.out)
    logger.info("wrote %d rows to %s (sha256 %s)", len(rows), args.out, utterances_sha256(rows))
    for src, splits in count_table(rows).items():
        for split, c in sorted(splits.items()):
            logger.info("%-8s %-8s label0=%5d label1=%5d", src, split, c["0"], c["1"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

