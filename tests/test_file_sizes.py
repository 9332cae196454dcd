"""No module over 400 lines without a reason: a file that long is usually two ideas
(STYLE.md), so one that stays whole says why in its docstring, in a paragraph that starts
``Why this file is long:``. Every module of ``server/helpcue``, ``export/helpcue_export`` and
``clients/python`` is counted (generated protobuf code left out)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("server/helpcue", "export/helpcue_export", "clients/python")
GENERATED = ("server/helpcue/proto/", "clients/python/helpcue_client/proto/")
MAX_LINES = 400
MARK = "Why this file is long:"

#: Long files that are being reworked as this test lands, each with the work that owns it;
#: an entry that is no longer over the limit fails (remove it), so the list only shrinks.
BEING_REWORKED = {
    "server/helpcue/server/config.py": "the nested config tree (issue 27, point 1) rewrites it",
    "server/helpcue/server/app.py": "the config tree (issue 27, point 1) changes how it is built",
    "server/helpcue/commands/score.py": "scoring as objects (issue 27, point 4) rewrites its run",
}


def _long_modules() -> dict[str, Path]:
    found = {}
    for root in ROOTS:
        for p in sorted((REPO / root).rglob("*.py")):
            rel = p.relative_to(REPO).as_posix()
            if rel.startswith(GENERATED) or "egg-info" in rel:
                continue
            if len(p.read_text(encoding="utf-8").splitlines()) > MAX_LINES:
                found[rel] = p
    return found


def test_every_long_module_says_why_it_stays_whole() -> None:
    long = _long_modules()
    assert long, "no module over the limit: the check reads nothing (or the limit is off)"
    unexplained = [rel for rel, p in long.items() if rel not in BEING_REWORKED
                   and MARK not in (ast.get_docstring(ast.parse(p.read_text(encoding="utf-8"))) or "")]
    assert not unexplained, f"over {MAX_LINES} lines with no '{MARK}' paragraph in the docstring: {unexplained}"


def test_the_reworked_list_holds_only_long_modules() -> None:
    assert not set(BEING_REWORKED) - set(_long_modules()), "no longer over the limit: remove it from BEING_REWORKED"
