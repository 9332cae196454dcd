"""How long the README's test command takes on this machine, under the load guard.

Runs ``.venv/bin/python -m pytest`` (the README's command; extra pytest arguments after
``--``) with ``--durations=40 --junitxml``, and saves the wall time, the counts (passed,
failed, skipped, errors), the 40 slowest tests and the time per test file to
``benchmarks/results/suite.json`` with the machine and the load guard (``load_guard``).

    .venv/bin/python benchmarks/suite.py [-- PYTEST ARGS]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

from load_guard import add_arguments, guard_from_args
from provenance import provenance

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "benchmarks" / "results" / "suite.json"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("pytest_args", nargs="*", help="more pytest arguments (after --)")
    add_arguments(parser)
    args = parser.parse_args()
    guard = guard_from_args("suite", args)
    junit = Path(tempfile.mkdtemp()) / "junit.xml"
    cmd = [sys.executable, "-m", "pytest", "--durations=40", f"--junitxml={junit}", *args.pytest_args]
    t0 = time.monotonic()
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    wall = time.monotonic() - t0
    (REPO / "build").mkdir(exist_ok=True)
    (REPO / "build" / "suite.log").write_text(done.stdout + done.stderr)
    counts: Counter[str] = Counter()
    per_file: dict[str, float] = defaultdict(float)
    slowest: list[tuple[float, str]] = []
    if junit.is_file():
        for case in ET.parse(junit).getroot().iter("testcase"):
            t = float(case.get("time", 0.0))
            name = f"{case.get('classname', '')}::{case.get('name', '')}"
            parts = case.get("classname", "").split(".")
            per_file[next((x for x in parts if x.startswith("test_")), "?")] += t
            slowest.append((t, name))
            kinds = {child.tag for child in case}
            counts["failed" if "failure" in kinds else "error" if "error" in kinds
                   else "skipped" if "skipped" in kinds else "passed"] += 1
    slowest.sort(reverse=True)
    result: dict[str, Any] = {
        "machine": provenance(),
        "command": "python -m pytest " + " ".join(args.pytest_args),
        "exit_code": done.returncode,
        "wall_s": round(wall, 1),
        "passed": counts["passed"], "failed": counts["failed"], "skipped": counts["skipped"],
        "errors": counts["error"],
        "slowest_tests_s": [{"test": n, "s": round(t, 1)} for t, n in slowest[:40]],
        "files_s": {k: round(v, 1) for k, v in sorted(per_file.items(), key=lambda kv: -kv[1])[:40]},
        "summary_line": (done.stdout.strip().splitlines() or [""])[-1],
        "target_s": 600,
    }
    print(f"suite: {wall / 60:.1f} min, exit {done.returncode}: {result['summary_line']}")
    guard.save(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
