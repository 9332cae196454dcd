"""Benchmarks that cannot mislead: the machine's load before and after every run, and where
its result may go.

On a shared machine a benchmark's figure says as much about the other jobs as about the
code (a run at a load average of 3-4 on two cores read as a 3x slowdown of an engine that
had not changed). So every benchmark under ``benchmarks/`` runs inside a :class:`LoadGuard`:

* **before**: the 1-minute load average; with ``--wait-quiet-s`` the guard first waits (up
  to that long) for it to fall to the bound;
* **during**: a sampler thread reads, once a second, the machine's busy CPU time
  (``/proc/stat``) and that of the benchmark's own processes (itself and every process it
  started, ``/proc/<pid>/stat``), and counts the benchmark's own runnable threads;
* **after**: the 1-minute load average again, and the benchmark's own share of it (its
  runnable threads averaged with the kernel's own 1-minute decay), so that a benchmark that
  keeps both cores busy does not mark itself noisy.

The run is **quiet** when all three stay within the bound (:data:`QUIET_LOAD_1MIN`, 1.0:
at most one runnable task of other jobs on average, on this 2-core machine):

1. the 1-minute load average at the start;
2. the 1-minute load average at the end, less the benchmark's own share of it;
3. the other jobs' CPU during the run (cores: the machine's busy time less the benchmark's own).

Otherwise it is **noisy**, with the reasons. :meth:`LoadGuard.save` writes a quiet result to
the path given (``benchmarks/results/NAME.json``) and a noisy one beside it in ``noisy/``
(``benchmarks/results/noisy/NAME.json``), so a noisy run never replaces a quiet one; both
carry ``noisy`` and the ``load_guard`` record, and the README's performance table
(``benchmarks/readme_table.py``) is made from quiet results only. ``--noisy refuse`` saves
nothing from a noisy run.

Figures that compare against a baseline measured in the same run (MediaPipe in
``vision.py``, a bare ``grpc.aio`` echo server in ``server.py``, the victims without an
attack in ``attacks.py``) stay the headline: both sides of such a ratio share the same
machine state.

    .venv/bin/python benchmarks/load_guard.py [--wait-quiet-s 600]   # the machine's state now
"""

from __future__ import annotations

import argparse
import json
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["QUIET_LOAD_1MIN", "LoadGuard", "add_arguments", "guard_from_args", "noisy_path"]

#: The bound on the 1-minute load average (and on the other jobs' cores) of a quiet run.
QUIET_LOAD_1MIN = 1.0
_TICK = os.sysconf("SC_CLK_TCK")
_SAMPLE_S = 1.0
#: The kernel's 1-minute load average decays by exp(-5/60) every 5 s; per sample:
_DECAY = math.exp(-_SAMPLE_S / 60.0)


def load_1min() -> float:
    return round(os.getloadavg()[0], 2)


def _machine_busy_s() -> float:
    """CPU seconds the machine's cores have been busy since boot (all but idle and iowait)."""
    with open("/proc/stat", encoding="ascii") as f:
        fields = f.readline().split()[1:]
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(x) for x in fields[:8])
    return (user + nice + system + irq + softirq + steal) / _TICK


def _stat_fields(pid: int | str) -> list[str] | None:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            return f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _tree(root: int) -> list[int]:
    """``root`` and every live process descended from it."""
    children: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            st = _stat_fields(name)
            if st is not None:
                children.setdefault(int(st[1]), []).append(int(name))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(children.get(pid, ()))
    return out


def _own_cpu_s(pids: list[int]) -> float:
    """CPU seconds of these processes, with those of their children they have reaped
    (utime + stime + cutime + cstime), so a child's time is counted once whether it is
    alive or gone."""
    total = 0
    for pid in pids:
        st = _stat_fields(pid)
        if st is not None:
            total += sum(int(x) for x in st[11:15])
    return total / _TICK


def _own_runnable(pids: list[int], skip_tid: int) -> int:
    """Threads of these processes that are running or runnable (what the load average
    counts), this sampler's own thread left out."""
    n = 0
    for pid in pids:
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            if int(tid) == skip_tid:
                continue
            try:
                with open(f"/proc/{pid}/task/{tid}/stat", encoding="ascii", errors="replace") as f:
                    state = f.read().rsplit(")", 1)[1].split()[0]
            except (OSError, IndexError):
                continue
            n += state in ("R", "D")
    return n


def noisy_path(path: Path) -> Path:
    """Where a noisy run's result goes: ``noisy/`` beside the quiet result's path."""
    return path.parent / "noisy" / path.name


@dataclass
class LoadGuard:
    """Records the load around one benchmark run and judges it (module docstring)."""

    name: str
    max_load: float = QUIET_LOAD_1MIN
    wait_quiet_s: float = 0.0
    #: ``save`` (noisy results to ``noisy/``) or ``refuse`` (nothing saved).
    on_noisy: str = "save"
    _t0: float = 0.0
    _busy0: float = 0.0
    _own0: float = 0.0
    _load0: float = math.nan
    _waited_s: float = 0.0
    _own_share: float = 0.0
    _peak_own: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _record: dict[str, Any] | None = None

    def start(self) -> LoadGuard:
        """Wait (up to ``wait_quiet_s``) for the bound, record the start, start sampling."""
        t = time.monotonic()
        while self.wait_quiet_s > 0 and load_1min() > self.max_load and time.monotonic() - t < self.wait_quiet_s:
            time.sleep(5.0)
        self._waited_s = time.monotonic() - t
        self._load0 = load_1min()
        self._t0 = time.monotonic()
        self._busy0 = _machine_busy_s()
        self._own0 = _own_cpu_s(_tree(os.getpid()))
        self._thread = threading.Thread(target=self._sample, name="load-guard", daemon=True)
        self._thread.start()
        return self

    def _sample(self) -> None:
        me = threading.get_native_id()
        while not self._stop.wait(_SAMPLE_S):
            n = _own_runnable(_tree(os.getpid()), me)
            with self._lock:
                self._own_share = self._own_share * _DECAY + n * (1.0 - _DECAY)
                self._peak_own = max(self._peak_own, n)

    def finish(self) -> dict[str, Any]:
        """Stop sampling; the ``load_guard`` record (also kept for :meth:`save`)."""
        if self._record is not None:
            return self._record
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        wall = max(1e-9, time.monotonic() - self._t0)
        pids = _tree(os.getpid())
        own_cores = (_own_cpu_s(pids) - self._own0) / wall
        busy_cores = (_machine_busy_s() - self._busy0) / wall
        others = max(0.0, busy_cores - own_cores)
        load_end = load_1min()
        with self._lock:
            own_share = self._own_share
        reasons = []
        if self._load0 > self.max_load:
            reasons.append(f"1-minute load average {self._load0:.2f} at the start (bound {self.max_load:g})")
        if load_end - own_share > self.max_load:
            reasons.append(f"1-minute load average {load_end:.2f} at the end, {load_end - own_share:.2f} without "
                           f"this benchmark's own {own_share:.2f} (bound {self.max_load:g})")
        if others > self.max_load:
            reasons.append(f"other jobs used {others:.2f} cores during the run (bound {self.max_load:g})")
        self._record = {
            "bound_load_1min": self.max_load,
            "load_1min_start": self._load0,
            "load_1min_end": load_end,
            "own_share_of_load_end": round(own_share, 2),
            "others_load_1min_end": round(max(0.0, load_end - own_share), 2),
            "own_cores": round(own_cores, 3),
            "other_jobs_cores": round(others, 3),
            "wall_s": round(wall, 1),
            "waited_for_quiet_s": round(self._waited_s, 1),
            "noisy": bool(reasons),
            "reasons": reasons,
        }
        return self._record

    def save(self, result: dict[str, Any], path: Path) -> Path | None:
        """Add the record (``load_guard``, ``noisy``, ``load_average_end``) to ``result`` and
        write it: to ``path`` when quiet, to :func:`noisy_path` when noisy (or nowhere, with
        ``on_noisy="refuse"``). Returns where it went."""
        record = self.finish()
        result["load_guard"] = record
        result["noisy"] = record["noisy"]
        result["load_average_end"] = [round(v, 2) for v in os.getloadavg()]
        if record["noisy"]:
            print(f"{self.name}: NOISY run: " + "; ".join(record["reasons"]), flush=True)
            if self.on_noisy == "refuse":
                print(f"{self.name}: not saved (--noisy refuse)", flush=True)
                return None
            path = noisy_path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        print(f"{self.name}: {'noisy' if record['noisy'] else 'quiet'} run written to {path}", flush=True)
        return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The guard's options, the same in every benchmark."""
    parser.add_argument("--max-load", type=float, default=QUIET_LOAD_1MIN,
                        help="1-minute load average (and other jobs' cores) of a quiet run (default %(default)s)")
    parser.add_argument("--wait-quiet-s", type=float, default=0.0,
                        help="wait up to this long for the load to fall to --max-load before starting")
    parser.add_argument("--noisy", choices=("save", "refuse"), default="save",
                        help="a noisy run: save it under noisy/ (default) or save nothing")


def guard_from_args(name: str, args: argparse.Namespace) -> LoadGuard:
    """A started guard from :func:`add_arguments`'s options."""
    return LoadGuard(name, max_load=args.max_load, wait_quiet_s=args.wait_quiet_s, on_noisy=args.noisy).start()


def main() -> int:
    parser = argparse.ArgumentParser(description="The machine's load now, judged as a benchmark run would be.")
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to watch the other jobs' CPU")
    add_arguments(parser)
    args = parser.parse_args()
    guard = guard_from_args("load", args)
    time.sleep(args.seconds)
    print(json.dumps(guard.finish(), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
