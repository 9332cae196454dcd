"""How close the session simulator comes to the paper's study totals, and what it costs.

    .venv/bin/python benchmarks/simulator.py [--cohorts 20] [--out benchmarks/results/simulator.json]

1. One cohort of 21 training participants (seed 1, ``split="train"``) summarised with
   ``helpcue_export.simulate.summarize`` (the paper's totals: minutes, minutes outside
   Flow, minutes at levels 2-3, participants who never spoke, average help).
2. ``--cohorts`` cohorts of 21 (seeds 100, 101, ...): the mean and sd of each total over
   cohorts, the share of time outside Flow pooled over them, and the means of the
   cohorts' lowest and highest average help.
3. The time to simulate the seed-1 cohort (wall and CPU, one thread), with the machine
   and its load average.

The repository's ``data/text/utterances.csv`` is the utterance file. Results print and go
to ``benchmarks/results/simulator.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

from helpcue_export.simulate import simulate_participants, summarize
from provenance import load_average, provenance

ROOT = Path(__file__).resolve().parents[1]
PARTICIPANTS = 21


def cohort_totals(seeds: list[int]) -> dict[str, Any]:
    summaries = [summarize(simulate_participants(PARTICIPANTS, seed=s, split="train")) for s in seeds]
    out: dict[str, Any] = {"seeds": seeds}
    for key in summaries[0]:
        values = [s[key] for s in summaries]
        out[key] = {"mean": statistics.fmean(values), "sd": statistics.stdev(values) if len(values) > 1 else 0.0}
    out["outside_flow_share_pooled"] = sum(s["some_need_min"] for s in summaries) / sum(
        s["total_min"] for s in summaries)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cohorts", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "simulator.json")
    args = ap.parse_args()
    result: dict[str, Any] = {"machine": provenance(), "participants": PARTICIPANTS}
    t0, c0 = time.perf_counter(), time.process_time()
    recs = simulate_participants(PARTICIPANTS, seed=1, split="train")
    result["simulate_seed_1"] = {"wall_s": round(time.perf_counter() - t0, 3),
                                 "cpu_s": round(time.process_time() - c0, 3)}
    seed1 = summarize(recs)
    seed1["outside_flow_share"] = seed1["some_need_min"] / seed1["total_min"]
    result["seed_1"] = seed1
    result["cohorts"] = cohort_totals(list(range(args.first_seed, args.first_seed + args.cohorts)))
    result["load_average_end"] = load_average()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
