"""Write README.md's performance table from the saved results of quiet benchmark runs.

The rows and how each prints are ``tests/doc_figures_readme.py`` (the README's registered
figures): a result that the load guard (:mod:`load_guard`) did not judge quiet is not
quoted, its row says so. Run after saving benchmark results:

    .venv/bin/python benchmarks/readme_table.py [--check]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
BEGIN = "<!-- performance table: benchmarks/readme_table.py writes it from quiet runs -->"
END = "<!-- end of performance table -->"

sys.path.insert(0, str(REPO / "tests"))
from doc_figures_readme import load_result, table  # noqa: E402


def rendered(text: str) -> str:
    """``text`` (README.md) with its performance table as the saved results give it."""
    head, sep, rest = text.partition(BEGIN)
    _table, sep2, tail = rest.partition(END)
    if not sep or not sep2:
        raise SystemExit(f"README.md: no {BEGIN!r} ... {END!r} block")
    return f"{head}{BEGIN}\n{table(load_result)}\n{END}{tail}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="only say whether README.md is up to date")
    args = parser.parse_args()
    text = README.read_text(encoding="utf-8")
    new = rendered(text)
    if args.check:
        print("up to date" if new == text else "README.md's performance table is out of date")
        return 0 if new == text else 1
    README.write_text(new, encoding="utf-8")
    print(f"wrote the performance table of {README}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
