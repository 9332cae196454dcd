"""The docs quote saved results: every registered figure (``tests/doc_figure_registry.py``) is in
its doc as the saved result prints it, every result it comes from records how it was
measured, and no measurement-like figure in the docs' measurement sections is left
unregistered."""

from __future__ import annotations

import json
import re
from functools import cache
from pathlib import Path
from typing import Any

import pytest
from doc_figure_registry import FIGURES, MEASURED_SECTIONS, NO_PROVENANCE, NOT_MEASURED
from doc_figures import Figure

REPO = Path(__file__).resolve().parents[1]

_NUM = r"(?<![\w.])[−-]?(?:\d{1,3}(?:[ ,]\d{3})+(?![\d.])|\d+(?:\.\d+)?|\.\d+)"
_UNIT = (r"(?:×|x(?!\w)|ms(?!\w)|µs(?!\w)|us(?!\w)|s(?!\w)|%|samples/s|[MKkG]B(?!\w)|MiB(?!\w)|GMAC/s|fps(?!\w)"
         r"|Hz(?!\w)|cores?(?!\w)|px(?!\w)|rad(?!\w)|°)")
#: A number (or a range of two) followed by a unit; or a number after a metric's name.
MEASURE = re.compile(rf"{_NUM}(?:\s?[–-]\s?{_NUM})?\s?{_UNIT}"
                     rf"|(?:RTF|WER|F1|p50|p95|p99|ratio|correlation|correlate at)\s*[~≈]?\s*{_NUM}")
NUMBER = re.compile(_NUM)


@cache
def doc_text(doc: str) -> str:
    return (REPO / doc).read_text(encoding="utf-8")


@cache
def saved(source: str) -> Any:
    return json.loads((REPO / source).read_text(encoding="utf-8"))


def sections(text: str, headings: list[str]) -> list[tuple[int, int]]:
    """Character spans of the named sections (a heading to the next of its level or higher).

    The heading "" stands for the text before the first ``## `` heading.
    """
    lines = text.splitlines(keepends=True)
    starts = [sum(len(x) for x in lines[:i]) for i in range(len(lines) + 1)]
    spans = []
    for heading in headings:
        if heading == "":
            first = next((i for i, line in enumerate(lines) if line.startswith("## ")), len(lines))
            spans.append((0, starts[first]))
            continue
        idx = [i for i, line in enumerate(lines) if line.rstrip("\n") == heading]
        assert len(idx) == 1, f"heading {heading!r}: found {len(idx)} times"
        level = len(heading) - len(heading.lstrip("#"))
        end = next((j for j in range(idx[0] + 1, len(lines))
                    if lines[j].startswith("#") and len(lines[j]) - len(lines[j].lstrip("#")) <= level
                    and lines[j][len(lines[j]) - len(lines[j].lstrip("#"))] == " "), len(lines))
        spans.append((starts[idx[0]], starts[end]))
    return spans


def blank_code(text: str) -> str:
    """Inline code and fenced blocks replaced by spaces (names and commands, not figures)."""
    text = re.sub(r"```.*?```", lambda m: re.sub(r"[^\n]", " ", m.group()), text, flags=re.S)
    return re.sub(r"`[^`\n]*`", lambda m: " " * len(m.group()), text)


def measured_numbers(text: str, spans: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Spans of the measurement-like numbers in ``spans``: in prose, numbers with a unit or
    after a metric's name; in tables, every number outside the first column."""
    plain = blank_code(text)
    found: set[tuple[int, int]] = set()
    for a, b in spans:
        for m in MEASURE.finditer(plain, a, b):
            found.update((m.start() + n.start(), m.start() + n.end()) for n in NUMBER.finditer(m.group()))
        pos = a
        rows = plain[a:b].splitlines(keepends=True)
        for k, line in enumerate(rows):
            is_table = line.startswith("|")
            is_header = k + 1 < len(rows) and rows[k + 1].startswith("|---")
            if is_table and not is_header and not line.startswith("|---"):
                first_end = line.index("|", 1) if "|" in line[1:] else len(line)
                found.update((pos + n.start(), pos + n.end()) for n in NUMBER.finditer(line, first_end))
            pos += len(line)
    return sorted(found)


def covered(doc: str) -> list[tuple[int, int]]:
    text = doc_text(doc)
    spans = []
    quoted = [f.text(saved) for f in FIGURES if f.doc == doc]
    quoted += [t for d, t in NOT_MEASURED if d == doc]
    for q in quoted:
        spans += [(m.start(), m.end()) for m in re.finditer(re.escape(q), text)]
    return spans


@pytest.mark.parametrize("figure", FIGURES, ids=[f"{f.doc}:{f.template[:40]}" for f in FIGURES])
def test_a_registered_figure_is_in_its_doc_as_its_saved_result_prints_it(figure: Figure) -> None:
    assert all(s.startswith(("benchmarks/results/", "reports/")) for s in figure.sources()), figure.sources()
    text = figure.text(saved)
    assert text in doc_text(figure.doc), f"{figure.doc} should say: {text}"


@pytest.mark.parametrize("source", sorted(set().union(*(f.sources() for f in FIGURES)) - set(NO_PROVENANCE)))
def test_every_quoted_result_records_how_it_was_measured(source: str) -> None:
    machine = saved(source)["machine"]
    for key in ("commit", "cpu_model", "cores", "load_average", "libraries", "time_utc"):
        assert machine.get(key) not in (None, "", []), f"{source}: machine.{key} missing"
    assert "load_average_end" in saved(source), f"{source}: no load_average_end"


def test_results_quoted_without_provenance_are_few_and_say_why() -> None:
    quoted: set[str] = set().union(*(f.sources() for f in FIGURES))
    assert set(NO_PROVENANCE) <= quoted
    assert all(len(reason) > 20 for reason in NO_PROVENANCE.values())


@pytest.mark.parametrize("doc", sorted(MEASURED_SECTIONS))
def test_every_measured_figure_in_the_docs_is_registered(doc: str) -> None:
    text = doc_text(doc)
    spans = covered(doc)
    missing = []
    for a, b in measured_numbers(text, sections(text, MEASURED_SECTIONS[doc])):
        if not any(x <= a and b <= y for x, y in spans):
            line_start = text.rfind("\n", 0, a) + 1
            line_end = text.find("\n", b)
            missing.append(f"{text[a:b]!r} in: {text[line_start:line_end].strip()[:160]}")
    assert not missing, f"{doc}: figures with no registered source:\n" + "\n".join(missing)


def test_the_scan_finds_figures_in_prose_and_tables() -> None:
    text = ("## Speed\n\nIt took 2.5 s (p99 12 ms, 1.3–1.6×); RTF 0.11, 3 % of the time.\n\n"
            "| load | a | b |\n|---|---|---|\n| 25 | 3.3 / 5.2 | 1 039 |\n`max_x_s` 10\n## Next\n7 ms\n")
    spans = measured_numbers(text, sections(text, ["## Speed"]))
    assert [text[a:b] for a, b in spans] == ["2.5", "12", "1.3", "1.6", "0.11", "3", "3.3", "5.2", "1 039"]


def test_every_allowance_is_in_its_doc() -> None:
    for doc, allowed in NOT_MEASURED:
        assert allowed in doc_text(doc), f"{doc}: allowlisted text not found: {allowed!r}"
