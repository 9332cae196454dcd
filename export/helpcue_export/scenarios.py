"""Conversation scenarios: the kinds of talk a session is made of, in the simulator and in
the real-input sessions, and the short calm closers they use.

A session's **scenario** is the kind of conversation its user has with the robot; it is
named in the session's metadata (``recording.json``: ``metadata.scenario``; the
real-input sessions keep the older key ``metadata.plan`` with the same value) and
``helpcue evaluate`` reports every scenario apart (:mod:`helpcue_export.evaluate_scenarios`).

In real joint tasks people speak every 2–5 s, help requests and calm remarks interleaved,
and the need follows what the user said last (``DESIGN.md``). The sparse scenarios are
what a lab's sparse speech looks like (an utterance every ~18 s); the conversation
scenarios add what real tasks have:

========================  =====================================================================
``dense``                 an utterance every 2–5 s (pause from one's end to the next's start),
                          help requests and calm remarks interleaved
``calm_runs``             runs of 3–8 calm remarks 2–5 s apart, a lone request now and then
``retracted``             a request followed at once by "never mind" (0.3–1.5 s after it) or
                          by a thank-you once helped (2.5–6 s after it)
``silence_after_request`` every request is followed by a long silence (35–80 s): the need
                          ends by the label rule's horizon, not by speech
``calm_only``             a user who only ever speaks calmly
``never_speaks``          a user who never speaks
========================  =====================================================================

Real-input only (sparse): ``mixed``, ``calm_then_help``, ``help_then_calm``,
``silent_stretches``. Simulator only: ``sparse`` (the paper-calibrated self-talk and
Wizard-of-Oz exchanges of ``docs/simulator.md``).

The closers (``data/text/closers.csv``: ``text,split,kind`` with kind ``retract`` or
``thanks``) are short calm remarks written for this project, because the labelled
utterance set has few of them (no "never mind" in its older sources); each split has its
own, none of them a text of the other split of ``utterances.csv``, and the text model is
not trained on them.
"""

from __future__ import annotations

import csv
import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from helpcue.errors import InputError

__all__ = ["CLOSERS_CSV", "CLOSER_KINDS", "CONVERSATION_SCENARIOS", "REAL_INPUT_SCENARIOS", "SIMULATED_SCENARIOS",
           "SPARSE_REAL_INPUT_SCENARIOS", "closers_sha256", "load_closers", "scenario_of"]

REPO = Path(__file__).resolve().parents[2]
#: The closers written for this project (see the module docstring).
CLOSERS_CSV = REPO / "data" / "text" / "closers.csv"
CLOSER_KINDS = ("retract", "thanks")

#: The scenarios both generators make, in this order.
CONVERSATION_SCENARIOS = ("dense", "calm_runs", "retracted", "silence_after_request", "calm_only", "never_speaks")
#: The real-input sessions' older, sparse plans (a lab's sparse speech).
SPARSE_REAL_INPUT_SCENARIOS = ("mixed", "calm_then_help", "help_then_calm", "silent_stretches")
#: Every real-input scenario, in the order a set's sessions take them.
REAL_INPUT_SCENARIOS = (*SPARSE_REAL_INPUT_SCENARIOS, *CONVERSATION_SCENARIOS)
#: Every simulated scenario: the paper-calibrated ``sparse`` talk and the conversation scenarios.
SIMULATED_SCENARIOS = ("sparse", *CONVERSATION_SCENARIOS)


def load_closers(split: str, path: Path = CLOSERS_CSV) -> dict[str, tuple[str, ...]]:
    """The closers of ``split`` by kind (``retract``, ``thanks``), each sorted; both kinds
    must have texts."""
    name = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("no such file", field=name) from None
    reader = csv.DictReader(text.splitlines())
    if {"text", "split", "kind"} - set(reader.fieldnames or ()):
        raise InputError("expected the columns text,split,kind", field=f"{name}:1")
    out: dict[str, set[str]] = {k: set() for k in CLOSER_KINDS}
    for row in reader:
        kind = row["kind"].strip()
        if kind not in out:
            raise InputError(f"expected a kind in {CLOSER_KINDS}, got {kind!r}", field=f"{name}:{reader.line_num}:kind")
        if row["split"].strip() == split and row["text"].strip():
            out[kind].add(" ".join(row["text"].split()))
    empty = [k for k, v in out.items() if not v]
    if empty:
        raise InputError(f"split {split!r} has no closers of kind {empty}", field=f"{name}:split")
    return {k: tuple(sorted(v)) for k, v in out.items()}


def closers_sha256(path: Path = CLOSERS_CSV) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def scenario_of(metadata: Mapping[str, Any]) -> str:
    """A session's scenario from its metadata (``scenario``, else the real-input sets'
    older ``plan``; ``"unknown"`` when it names neither)."""
    return str(metadata.get("scenario") or metadata.get("plan") or "unknown")
