"""README.md's performance table (see ``doc_figures``): one row per measure, each from the
saved result of a *quiet* benchmark run only.

``benchmarks/load_guard.py`` judges every run: a quiet one (1-minute load average within
its bound before and after, the other jobs' CPU too) is saved as
``benchmarks/results/NAME.json``, a noisy one under ``benchmarks/results/noisy/``. A row
whose result is not from a quiet, guarded run says so instead of quoting it, so the README
never shows a figure measured on a busy machine. ``benchmarks/readme_table.py`` writes the
rows into README.md; ``tests/test_doc_figures.py`` checks that README.md has the table as
the saved results print it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from doc_figures import Figure

__all__ = ["FIGURES", "ROWS", "TABLE_HEADER", "Row", "load_result", "quiet", "table"]

TABLE_HEADER = ("| measure | result (quiet run) | baseline in the same run | target | run |\n"
                "|---|---|---|---|---|")


def quiet(r: Any) -> bool:
    """A result of a run the load guard judged quiet."""
    return isinstance(r, dict) and "load_guard" in r and r.get("noisy") is False


def _run(r: Any) -> str:
    g, m = r["load_guard"], r["machine"]
    return (f"{m['commit'][:7]}, {m['cores']} cores {m['cpu_model']}, load {g['load_1min_start']:.2f} → "
            f"{g['others_load_1min_end']:.2f} (others), other jobs {g['other_jobs_cores']:.2f} cores")


def _step(r: Any, mode: str, key: str) -> Any:
    return r.get(mode, {}).get(key)


def _engine(r: Any) -> tuple[str, str]:
    f = r["fusion_cost"]["64"]
    return (f"{r['throughput']['gaze_samples_per_s']:,.0f} gaze samples/s",
            f"fusion of 64 sessions: onnxruntime {f['onnxruntime_ms_per_call']:.2f} ms vs scikit-learn "
            f"{f['sklearn_ms_per_call']:.1f} ms ({f['speedup']:.0f}× faster)")


def _aligned(r: Any) -> tuple[str, str]:
    return (f"{_step(r, 'gaze_30hz', 'sessions_held_p99_le_50ms')} aligned, "
            f"{_step(r, 'gaze_30hz_staggered', 'sessions_held_p99_le_50ms')} staggered", "—")


def _video(r: Any) -> tuple[str, str]:
    v = r["video_15fps"]
    held = v["sessions_held_without_drops"]
    step = next((s for s in v["steps"] if s["sessions"] == held), None)
    p99 = f", server p99 {step['p99_server_latency_ms']:.0f} ms" if step is not None else ""
    return f"{held} sessions with ≤ 1 % dropped{p99}", "—"


def _cost(r: Any) -> tuple[str, str]:
    c = r["cost_per_message"]
    return (f"{c['helpcue_cpu_us_per_input']:.0f} µs of server CPU per message",
            f"bare grpc.aio echo {c['echo_cpu_us_per_message']:.0f} µs: ratio {c['ratio']:.2f}")


def _vision(r: Any) -> tuple[str, str]:
    rounds = ", ".join(f"{x:.2f}" for x in r["ratio_median_vs_mediapipe_refine_per_round"])
    return (f"{r['helpcue_onnx']['median_ms']:.2f} ms a frame",
            f"MediaPipe refine {r['mediapipe_refine']['median_ms']:.2f} ms: ratio "
            f"{r['ratio_median_vs_mediapipe_refine']:.2f} (rounds {rounds})")


def _score_video(r: Any) -> tuple[str, str]:
    v = r["video_audio"]["every_frame"]
    return f"{v['x_real_time']:.1f}× real time", "real time"


def _score_openface(r: Any) -> tuple[str, str]:
    return f"{r['openface_transcript']['x_real_time_with_files']:,.0f}× real time with files", "real time"


def _flood(r: Any) -> tuple[str, str]:
    v = r["unconfigured_streams"]["victim"]["client_latency"]
    base = r.get("none", {}).get("victim", {}).get("client_latency")
    return (f"victim p99 {v['p99_ms']:.1f} ms",
            f"no attack: p99 {base['p99_ms']:.1f} ms" if base else "—")


def _setup(r: Any) -> tuple[str, str]:
    return f"{r['fresh_clone_s'] / 60:.1f} min fresh clone, {r['second_run_s']:.0f} s second run", "—"


def _suite(r: Any) -> tuple[str, str]:
    return f"{r['wall_s'] / 60:.1f} min, {r['passed']} passed, {r['failed']} failed, {r['skipped']} skipped", "—"


@dataclass(frozen=True)
class Row:
    """One measure: its label, the saved result, the target, and how a quiet result prints."""

    label: str
    source: str
    target: str
    render: Callable[[Any], tuple[str, str]]
    #: The result file's key the row needs (a run of a part of the benchmark may lack it).
    needs: str = ""

    def text(self, r: Any) -> str:
        if not quiet(r):
            why = "noisy run" if isinstance(r, dict) and r.get("noisy") else "no load-guarded run"
            return f"| {self.label} | no quiet run saved ({why}) | — | {self.target} | — |"
        if self.needs and self.needs not in r:
            return f"| {self.label} | not measured in the quiet run | — | {self.target} | {_run(r)} |"
        result, baseline = self.render(r)
        return f"| {self.label} | {result} | {baseline} | {self.target} | {_run(r)} |"


_R = "benchmarks/results/"
ROWS: tuple[Row, ...] = (
    Row("engine, one core (`benchmarks/engine.py`)", _R + "engine.json", "≥ 60,000 samples/s", _engine),
    Row("30 Hz gaze sessions per process at p99 ≤ 50 ms (`benchmarks/server.py`)", _R + "server.json",
        "≥ 200 aligned, ≥ 400 staggered", _aligned, "gaze_30hz"),
    Row("15 fps video sessions, 2 cores (`benchmarks/server.py`)", _R + "server.json",
        "≥ 8, server p99 ≤ 100 ms", _video, "video_15fps"),
    Row("server CPU per input message (`benchmarks/server.py`)", _R + "server.json", "≤ 1.3× the echo", _cost,
        "cost_per_message"),
    Row("default frame path, one core (`benchmarks/vision.py`)", _R + "vision.json", "≤ 1.0× MediaPipe refine",
        _vision, "mediapipe_refine"),
    Row("video + audio scoring, every frame, 2 cores (`benchmarks/score.py`)", _R + "score.json", "≥ 12×",
        _score_video, "video_audio"),
    Row("OpenFace CSV + transcript scoring (`benchmarks/score.py`)", _R + "score.json", "≥ 500×", _score_openface),
    Row("a victim session while config-less streams flood (`benchmarks/attacks.py`)", _R + "attacks.json",
        "p99 ≤ 100 ms", _flood, "unconfigured_streams"),
    Row("set-up (`benchmarks/setup_time.py`)", _R + "setup.json", "≤ 4 min, second run ≤ 15 s", _setup),
    Row("the README's test command, 2 cores (`benchmarks/suite.py`)", _R + "suite.json", "≤ 10 min", _suite),
)


def table(load: Callable[[str], Any]) -> str:
    """The whole table as README.md has it; ``load`` reads a saved result by its path (None: absent)."""
    return "\n".join([TABLE_HEADER, *(row.text(load(row.source)) for row in ROWS)])


_REPO = Path(__file__).resolve().parents[1]


def load_result(source: str) -> Any:
    """A saved result by its path in the repository (None: not saved)."""
    path = _REPO / source
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None


#: The whole table, registered for tests/test_doc_figures.py (its first row's file is the
#: figure's source; every row reads its own result with :func:`load_result`).
FIGURES: list[Figure] = [Figure("README.md", "{}", ROWS[0].source, ((lambda _r: table(load_result), str),))]
