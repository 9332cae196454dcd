"""What every saved result records about how it was measured.

``provenance()`` gives the commit (and whether the tree had uncommitted changes), the
machine (CPU model, the instruction-set flags kernels dispatch on, cores, the cores this
process may use), the load average when it was called, Python and the numeric libraries'
versions, and the time. A benchmark or report stores it at its start and the load average
again at its end (``load_average_end``), so a figure read later says what it was measured
on (``tests/test_doc_figures.py`` checks every quoted result has both). The benchmarks
(``benchmarks/provenance.py``) and the reports of ``helpcue_export`` use this one copy.
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from typing import Any

from helpcue.threads import machine_fingerprint

from helpcue_export.shared_data import REPO

__all__ = ["load_average", "provenance"]


def _git(*args: str) -> str:
    try:
        done = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return ""
    return done.stdout.strip()


def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages (empty where the OS has none)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


def provenance() -> dict[str, Any]:
    fp = machine_fingerprint()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else fp["cpu_count"]
    return {
        "commit": _git("rev-parse", "HEAD"),
        "uncommitted_changes": bool(_git("status", "--porcelain", "--untracked-files=no")),
        "cpu_model": fp["cpu_model"],
        "isa": fp["isa"],
        "cores": fp["cpu_count"],
        "cores_usable": usable,
        "load_average": load_average(),
        "python": platform.python_version(),
        "libraries": fp["libraries"],
        "time_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
