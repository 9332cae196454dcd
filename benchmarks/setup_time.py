"""How long ``scripts/setup`` takes on a fresh clone, and run again on it.

Clones this repository's committed ``HEAD`` into a temporary folder (``git clone
--no-hardlinks``: nothing of this checkout's ``.venv``, ``.cache`` or models comes along),
runs ``scripts/setup`` there twice and times each run, with every command the script runs
timed too (``bash -x`` with a timestamp in ``PS4``), so the slowest steps are named.
Packages come from the registries as on any machine (what a machine already holds, such
as pip's own caches, is used as set-up would use it). Results, with the machine and the
load guard (``load_guard``), go to ``benchmarks/results/setup.json``.

    .venv/bin/python benchmarks/setup_time.py [--keep]
"""

from __future__ import annotations

import argparse
import itertools
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from load_guard import add_arguments, guard_from_args
from provenance import provenance

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "benchmarks" / "results" / "setup.json"


def timed_setup(clone: Path, log: Path) -> tuple[float, int, list[dict[str, Any]]]:
    """One run of scripts/setup in ``clone``: wall seconds, exit code, its slowest commands."""
    env = dict(os.environ, PS4="+TS $(date +%s.%N) ")
    env.pop("VIRTUAL_ENV", None)
    t0 = time.monotonic()
    with log.open("w") as fh:
        rc = subprocess.run(["bash", "-x", "scripts/setup"], cwd=clone, env=env, stdout=fh, stderr=subprocess.STDOUT,
                            check=False).returncode
    wall = time.monotonic() - t0
    marks = []
    for line in log.read_text(errors="replace").splitlines():
        if line.startswith("+") and "TS " in line[:8]:
            _, _, rest = line.partition("TS ")
            stamp, _, cmd = rest.partition(" ")
            try:
                marks.append((float(stamp), cmd[:160]))
            except ValueError:
                continue
    steps: list[dict[str, Any]] = [{"command": cmd, "s": round(b - a, 2)}
                                   for (a, cmd), (b, _) in itertools.pairwise(marks)]
    steps.sort(key=lambda s: -s["s"])
    return wall, rc, steps[:12]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--keep", action="store_true", help="keep the clone (its path is printed)")
    add_arguments(parser)
    args = parser.parse_args()
    guard = guard_from_args("setup", args)
    work = Path(tempfile.mkdtemp(prefix="helpcue-setup-"))
    clone = work / "helpcue"
    try:
        subprocess.run(["git", "clone", "-q", "--no-hardlinks", str(REPO), str(clone)], check=True)
        first, rc1, steps1 = timed_setup(clone, work / "first.log")
        second, rc2, steps2 = timed_setup(clone, work / "second.log")
        result: dict[str, Any] = {
            "machine": provenance(),
            "fresh_clone_s": round(first, 1), "fresh_clone_exit_code": rc1, "fresh_clone_slowest_steps": steps1,
            "second_run_s": round(second, 1), "second_run_exit_code": rc2, "second_run_slowest_steps": steps2,
            "target_fresh_clone_s": 240, "target_second_run_s": 15,
        }
        print(f"set-up: fresh clone {first:.1f} s (exit {rc1}), second run {second:.1f} s (exit {rc2})")
        for s in steps1[:6]:
            print(f"  {s['s']:7.1f} s  {s['command']}")
        guard.save(result, args.out)
    finally:
        if args.keep:
            print(f"clone kept: {clone}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
