"""The registered figures of docs/deploy.md (see ``doc_figures``): ``benchmarks/cluster.py``
(workers, failover) and ``benchmarks/score.py --ray``."""

from __future__ import annotations

from typing import Any

from doc_figures import Figure, adder, f0, f1, f2, runs

__all__ = ["FIGURES", "workers_table"]

FIGURES: list[Figure] = []
_add = adder(FIGURES)

# benchmarks/cluster.py → benchmarks/results/cluster.json (a quiet run)
_CL = "benchmarks/results/cluster.json"
# benchmarks/score.py --ray → benchmarks/results/noisy/score_ray.json
_RAY = "benchmarks/results/noisy/score_ray.json"


def workers_table(r: Any) -> str:
    """The rows of the workers table: p50 / p99 per step, the first over 50 ms in bold."""
    ladders = {w["workers"]: {s["sessions"]: s for s in w["steps"]} for w in r["gaze_30hz_aligned"]}
    levels = sorted({n for steps in ladders.values() for n in steps})
    rows = []
    for n in levels:
        cells = []
        for workers in (1, 2):
            s = ladders.get(workers, {}).get(n)
            if s is None:
                cells.append("")
                continue
            p99 = f"{s['p99_latency_ms']:.1f}"
            cells.append(f"{s['p50_latency_ms']:.1f} / {p99 if s['holds'] else f'**{p99}**'}")
        rows.append(f"| {n} | {cells[0]} | {cells[1]} |")
    return "\n".join(rows)


def _held(r: Any, workers: int) -> int:
    return int(next(w for w in r["gaze_30hz_aligned"] if w["workers"] == workers)["sessions_held_p99_le_50ms"])


def _last_cpu(r: Any, workers: int, key: str) -> float:
    return float(next(w for w in r["gaze_30hz_aligned"] if w["workers"] == workers)["steps"][-1][key])


_add("docs/deploy.md", _CL, str, "|---|---|---|\n{}\n", workers_table)
_add("docs/deploy.md", _CL, f2, "load average {} at the start and {} at the end, other jobs using\n{} cores",
     "load_guard.load_1min_start", "load_guard.load_1min_end", "load_guard.other_jobs_cores")
_add("docs/deploy.md", _CL, f0, "({} s per step, {} load processes", "duration_s", "load_processes")
_add("docs/deploy.md", _CL, f0, "Held at p99 ≤ 50 ms in that run: **{}** sessions with one worker, **{}** with two",
     lambda r: _held(r, 1), lambda r: _held(r, 2))
_add("docs/deploy.md", _CL, f2, "the server used {} cores (its process tree) and the clients {}",
     lambda r: _last_cpu(r, 2, "server_cpu_s_per_s"), lambda r: _last_cpu(r, 2, "client_cpu_s_per_s"))
_add("docs/deploy.md", _CL, runs, "SessionStarted on the other server: {} s", "failover.kill_to_session_resumed_s")
_add("docs/deploy.md", _CL, f2, "(median {} s); to the first new estimate: median {} s, at most {} s",
     "failover.resumed_median_s", "failover.median_s", "failover.max_s")
_add("docs/deploy.md", _RAY, f1, "{} simulated recordings ({} s recorded)", ("ray_vs_local.recordings", f0),
     "ray_vs_local.recorded_s")
_add("docs/deploy.md", _RAY, f2, "`-j 1` {} s, `-j 2` {} s, on Ray {} s", "ray_vs_local.local_j1_s",
     "ray_vs_local.local_j2_s", "ray_vs_local.ray_2_nodes_1_cpu_each_s")
_add("docs/deploy.md", _RAY, f1, "({} ×, {} × and {} × real time)", "ray_vs_local.x_real_time.local_j1",
     "ray_vs_local.x_real_time.local_j2", "ray_vs_local.x_real_time.ray")
_add("docs/deploy.md", _RAY, f1, "Ray's overhead: {} s ({} %) over `-j 2`, {} s over `-j 1`",
     ("ray_vs_local.ray_overhead_vs_local_j2_s", f2), "ray_vs_local.ray_overhead_vs_local_j2_percent",
     (lambda r: r["ray_vs_local"]["ray_2_nodes_1_cpu_each_s"] - r["ray_vs_local"]["local_j1_s"], f2))
_add("docs/deploy.md", _RAY, f2, "load average {} at the start and {} at the end",
     "load_guard.load_1min_start", "load_guard.load_1min_end")
