"""The registered figures of docs/server.md, docs/models.md, docs/scoring.md and
docs/viewer.md (see ``doc_figures``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from doc_figures import Figure, adder, f0, f1, f2, f3, ms0, pct0, runs, thousands

FIGURES: list[Figure] = []
_add = adder(FIGURES)

# ---------------------------------------------------------------- docs/server.md: performance
# benchmarks/server.py → benchmarks/results/server.json
_SRV = "benchmarks/results/server.json"
_MODES = ("gaze_30hz", "gaze_30hz_3_per_message", "gaze_30hz_staggered")


def _step(mode: str, sessions: int) -> Callable[[Any], Any]:
    def value(r: Any) -> Any:
        return next((s for s in r.get(mode, {}).get("steps", []) if s["sessions"] == sessions), None)

    return value


def _cell(step: Any) -> str:
    """A table cell: "p50 / p99", the p99 in bold when it is over the 50 ms line; blank without the step."""
    if step is None:
        return ""
    p99 = f"{step['p99_latency_ms']:.1f}"
    return f"{step['p50_latency_ms']:.1f} / " + (p99 if step["holds"] else f"**{p99}**")


def server_table(r: Any) -> str:
    levels = sorted({s["sessions"] for m in _MODES for s in r.get(m, {}).get("steps", [])})
    rows = [f"| {n} | " + " | ".join(_cell(_step(m, n)(r)) for m in _MODES) + " |" for n in levels]
    return "\n".join(rows)


def video_text(r: Any) -> str:
    """The video bullet of docs/server.md, from the video ladder."""
    v = r["video_15fps"]
    steps = {st["sessions"]: st for st in v["steps"]}
    held = v["sessions_held_without_drops"]

    def sessions(n: int) -> str:
        return f"{n} session" + ("" if n == 1 else "s")

    out = "* Video at 15 fps (640×360 JPEG, live policy), same run: "
    if held:
        h = steps[held]
        out += (f"**{held}** {sessions(held)[len(str(held)) + 1:]} with at most 1 %\n  of the frames dropped "
                f"({sessions(held)}: {h['frames_dropped']} of {h['frames_sent']} dropped, "
                f"{h['server_cpu_s_per_s']:.2f} cores of\n  server CPU, server latency "
                f"p50 {h['p50_server_latency_ms']:.0f} ms, p99 {h['p99_server_latency_ms']:.0f} ms)")
    else:
        out += "no step with at most 1 % of the frames dropped"
    over = next((st for st in v["steps"] if not st["holds"]), None)
    out += (f"; {sessions(over['sessions'])} dropped\n  {100 * over['drop_fraction']:.1f} %." if over
            else "; no step of the ladder dropped more.")
    if held == 1:
        return out
    one = steps[1]
    return out + (f" One session: server latency p50 {one['p50_server_latency_ms']:.0f} ms, "
                  f"{one['server_cpu_s_per_s']:.2f} core of server CPU.")


_add("docs/server.md", _SRV, str, "|---|---|---|---|\n{}\n", server_table)
_add("docs/server.md", _SRV, str, "{}", video_text)
_add("docs/server.md", _SRV, f0, "The run saved in `server.json` ({} s per step", "duration_s")
_add("docs/server.md", _SRV, f2,
     "load average {} at the start of the run and {} at its end",
     "machine.load_average.0", "load_average_end.0")
_add("docs/server.md", _SRV, f0, "Sessions held with p99 ≤ 50 ms in that run: **{}** aligned (one sample per "
     "message),\n  **{}** aligned with three samples per message, **{}** staggered",
     *(f"{m}.sessions_held_p99_le_50ms" for m in _MODES))
_add("docs/server.md", _SRV, f0, "Server CPU per input message at {} sessions: {} µs, against {} µs for a bare\n"
     "  `grpc.aio` echo server under the same load (ratio {})", "cost_per_message.sessions",
     "cost_per_message.helpcue_cpu_us_per_input", "cost_per_message.echo_cpu_us_per_message",
     ("cost_per_message.ratio", f2))
_add("docs/server.md", _SRV, f1, "Memory: {} idle gaze sessions (each after 10 s of gaze) grew the server's resident\n"
     "  memory by {} MB, {} KB per session; a session's snapshot was {} bytes",
     ("memory.sessions", f0), lambda r: r["memory"]["rss_mb_with_sessions"] - r["memory"]["rss_mb_before"],
     ("memory.kb_per_session", f0), ("memory.snapshot_bytes_per_session", f0))


# ---------------------------------------------------------------- docs/server.md: under attack
# benchmarks/attacks.py → benchmarks/results/attacks.json; attacks_before.json: the same script
# against the server before its protections (commit dc7cbff)
_ATT, _BEFORE = "benchmarks/results/attacks.json", "benchmarks/results/attacks_before.json"


def lat(x: float) -> str:
    """Milliseconds as the attack table prints them: one decimal below 100, else whole with
    a space between thousands (30 739)."""
    return f"{x:.1f}" if x < 100 else f"{x:,.0f}".replace(",", " ")


def mb(x: float) -> str:
    """A signed change in MB: "+1 039", "+1.1", "−5.0"."""
    text = f"{x:+,.0f}".replace(",", " ") if abs(x) >= 100 else f"{x:+.1f}"
    return text.replace("-", "−")


_ROWS = (("none", "none", ""), ("late utterances of 128 tokens, as fast as taken", "late_utterances", ""),
         ("gaze jumps of 599 s to the one-week limit", "gaze_jumps", ""),
         ("ScoreUtterance from 8 threads", "score_utterance", ""),
         ("10 s chunks of speech, without pause (BACKPRESSURE)", "audio_flood", ""),
         ("PNG frames of 8192 × 8192 pixels (71 KB) at 30 fps", "png_bombs", ""))
for _label, _k, _bold in _ROWS:
    _v = f"{_k}.victim"
    _add("docs/server.md", _ATT, lat, f"| {_label} | {{}} / {{}} | {{}} / {_bold}{{}}{_bold} | {{}} |",
         f"{_BEFORE}#{_v}.client_latency.p50_ms", f"{_BEFORE}#{_v}.client_latency.p99_ms",
         f"{_v}.client_latency.p50_ms", f"{_v}.client_latency.p99_ms", f"{_v}.server_latency.p99_ms")

_add("docs/server.md", _ATT, lat, "| … a LIVE victim with real-time audio (silence) and gaze | ended "
     "RESOURCE_EXHAUSTED (`max_audio_queue_s`), 0 estimates | {} of {} estimates | {} |",
     ("audio_flood.victim_with_audio.estimates", f0), ("duration_s", f0),
     "audio_flood.victim_with_audio.server_latency.p99_ms")
_add("docs/server.md", _ATT, lat, "| 300 streams that never send a config, reopened at once | every victim refused "
     "(`Concurrent RPC limit exceeded!`) | {} / **{}** | {} |",
     "unconfigured_streams.victim.client_latency.p50_ms", "unconfigured_streams.victim.client_latency.p99_ms",
     "unconfigured_streams.victim.server_latency.p99_ms")
_add("docs/server.md", _ATT, mb, "| 200 cancelled video sessions | {} MB | {} MB |",
     f"{_BEFORE}#video_memory.grown_mb", "video_memory.grown_mb")
_add("docs/server.md", _ATT, mb, "| 50 failed loads | {} MB | {} MB |",
     f"{_BEFORE}#load_memory.grown_mb", "load_memory.grown_mb")
_add("docs/server.md", _ATT, f2,
     "a 2-core machine, load\naverage {} at the start and {} at the\nend, quiet by the load guard; a part is marked "
     "noisy where the load around it, its own flood included, passed 1.5)",
     "machine.load_average.0", "load_average_end.0")
_add("docs/server.md", _ATT, f0, "floods it for {} s while four victim sessions stream gaze",
     lambda r: r["duration_s"] + 2)
_add("docs/server.md", _ATT, f0, "over their {} estimates; p50 / p99 in\nms;", ("none.victim.estimates", f0))
_add("docs/server.md", _ATT, f0, "(commit {}, one victim session, {} estimates)",
     (f"{_BEFORE}#commit", lambda c: str(c)[:7]), f"{_BEFORE}#none.victim.estimates")
_add("docs/server.md", _ATT, lat, "(about {} a second from one\nprocess)",
     (lambda r: r["unconfigured_streams"]["attack"]["sent"] / (r["duration_s"] + 2), lambda x: f"{x:.0f}"))

# The classes of issue 25: attacks_round2_before.json is the same script against commit 8f6291c's server.
_R2B = "benchmarks/results/attacks_round2_before.json"


def _add_round2(template: str, *keys: Any) -> None:
    _add("docs/server.md", _ATT, lat, template, *keys)


def _before(path: str) -> str:
    return f"{_R2B}#{path}"


_add_round2("| 2 M gaze samples 1e-7 s apart, then more as fast as taken | {} / {}, server memory {} → {} MB | {} / "
            "{}, server memory {} → {} MB | {} |",
            _before("dense_gaze.victim.client_latency.p50_ms"), _before("dense_gaze.victim.client_latency.p99_ms"),
            _before("dense_gaze.server_rss_mb.0"), _before("dense_gaze.server_rss_mb.1"),
            "dense_gaze.victim.client_latency.p50_ms", "dense_gaze.victim.client_latency.p99_ms",
            "dense_gaze.server_rss_mb.0", "dense_gaze.server_rss_mb.1", "dense_gaze.victim.server_latency.p99_ms")
_add_round2("| two 48 kHz stereo speech floods, two 4K JPEG streams at 30 fps and ScoreUtterance at once | {} / {} | "
            "{} / {} | {} |",
            _before("mixed.victim.client_latency.p50_ms"), _before("mixed.victim.client_latency.p99_ms"),
            "mixed.victim.client_latency.p50_ms", "mixed.victim.client_latency.p99_ms",
            "mixed.victim.server_latency.p99_ms")
_add_round2("| … a LIVE robot that speaks in real time (budget 0.5 s) | {} / {} | {} / {} | {} |",
            _before("mixed.victim_speaking.client_latency.p50_ms"),
            _before("mixed.victim_speaking.client_latency.p99_ms"),
            "mixed.victim_speaking.client_latency.p50_ms", "mixed.victim_speaking.client_latency.p99_ms",
            "mixed.victim_speaking.server_latency.p99_ms")
_add_round2("| 1024 idle HTTP/2 connections, each reopened as it is closed | {} / {}; health {} ms | {} / {}; "
            "health {} ms, on the ops port {} ms | {} |",
            _before("idle_connections.victim.client_latency.p50_ms"),
            _before("idle_connections.victim.client_latency.p99_ms"), _before("idle_connections.health_ms_main_port"),
            "idle_connections.victim.client_latency.p50_ms", "idle_connections.victim.client_latency.p99_ms",
            "idle_connections.health_ms_main_port", "idle_connections.health_ms_ops_port",
            "idle_connections.victim.server_latency.p99_ms")
_add_round2("| the victims' session ids taken first by another robot token | every victim refused (`... is detached "
            "and kept for a resume`) | {} / {} | {} |",
            "id_squat.victim.client_latency.p50_ms", "id_squat.victim.client_latency.p99_ms",
            "id_squat.victim.server_latency.p99_ms")
_add_round2("| sessions broken off by another token as fast as taken | a detached victim's token refused afterwards "
            "| the detached victim resumed; {} evictions, all the attacker's own | {} |",
            lambda r: r["resumable_churn"]["evicted"]['{reason="principal_quota"}'],
            "resumable_churn.victim.server_latency.p99_ms")


# ---------------------------------------------------------------- docs/models.md
# benchmarks/swap.py → benchmarks/results/swap.json
_SWAP = "benchmarks/results/swap.json"
_add("docs/models.md", _SWAP, f2, "load average {} at the start of this run and {}\nat the end",
     "machine.load_average.0", "load_average_end.0")
_add("docs/models.md", _SWAP, f1, "| before the swaps | {} | {} ms | {} ms |",
     ("latency_baseline.n", f0), "latency_baseline.p50_ms", "latency_baseline.p99_ms")
_add("docs/models.md", _SWAP, f1, "| during the {} swaps | {} | {} ms | {} ms |",
     ("setup.swaps", f0), ("latency_during_swaps.n", f0), "latency_during_swaps.p50_ms", "latency_during_swaps.p99_ms")
_add("docs/models.md", _SWAP, f1, "| during MiniLM loads | {} | {} ms | {} ms |",
     ("latency_during_heavy_loads.n", f0), "latency_during_heavy_loads.p50_ms", "latency_during_heavy_loads.p99_ms")
_add("docs/models.md", _SWAP, f0, "{} sessions streaming\ngaze at {} Hz (fusion at {} Hz) for {} swaps",
     "setup.sessions", "setup.gaze_hz", "setup.fusion_rate_hz", "setup.swaps")
_add("docs/models.md", _SWAP, f0, "a probe session that got the new default ({} of {})",
     "swaps.probes_on_new_default", "setup.swaps")
_add("docs/models.md", _SWAP, f0, "then {} loads and unloads of the default MiniLM bundle", "heavy.loads")
_add("docs/models.md", _SWAP, f0, "Failed streams {}, gaps in estimates {}, all {} estimates of the streaming "
     "sessions from\nversion 1", "failed_streams", "estimate_gaps",
     ("versions_seen_by_streaming_sessions.1", thousands))
_add("docs/models.md", _SWAP, f2, "Load + warm-up: {} ms (p50) for a Naive Bayes bundle; {}–{} s to load and\n{}–{} ms "
     "to warm up the MiniLM bundle", ("swaps.load_warm_ms_p50", f1), lambda r: min(r["heavy"]["load_s"]),
     lambda r: max(r["heavy"]["load_s"]), (lambda r: min(r["heavy"]["warm_s"]), ms0),
     (lambda r: max(r["heavy"]["warm_s"]), ms0))


# ---------------------------------------------------------------- docs/scoring.md
# benchmarks/score.py → benchmarks/results/score.json
_SCORE = "benchmarks/results/score.json"
_add("docs/scoring.md", _SCORE, f2, "is {}× one thread's wall time in this run",
     "video_audio.every_frame_overlap_speedup.median")
_add("docs/scoring.md", _SCORE, f2, "the bound of two idle cores is itself {}×",
     "video_audio.every_frame.x_real_time_two_idle_cores_bound")
_OF, _V15, _VALL = "openface_transcript", "video_audio.max_fps_15", "video_audio.every_frame"


_add("docs/scoring.md", _SCORE, f2, "load average {} at the start and {} at the end of this run",
     "machine.load_average.0", "load_average_end.0")
_add("docs/scoring.md", _SCORE, f0, "| OpenFace CSV + transcript, {} simulated sessions ({} min) | {}× scoring alone "
     "(target {}×); {}× with the timeline files; {}× with a PNG plot of each recording too ({} s a plot) |",
     f"{_OF}.recordings", (lambda r: r["openface_transcript"]["recorded_s"] / 60, f0), f"{_OF}.x_real_time_scoring",
     f"{_OF}.target_x", f"{_OF}.x_real_time_with_files", f"{_OF}.x_real_time_with_files_and_plots",
     (f"{_OF}.plot_s_per_recording", f2))
_add("docs/scoring.md", _SCORE, f2, "| video + audio, 640×360 at 24 fps, 15 frames/s through vision | {}× (target {}×; "
     "the faster of {} runs: {}); CPU-bound on two idle cores: {}× |",
     f"{_V15}.x_real_time", ("video_audio.target_x", f0), ("repeats", f0), (f"{_V15}.x_real_time_every_run", runs),
     f"{_V15}.x_real_time_two_idle_cores_bound")
_add("docs/scoring.md", _SCORE, f2,
     "| the same, every frame | {}× (the faster of {} runs: {}); on two idle cores: {}× |",
     f"{_VALL}.x_real_time", ("repeats", f0), (f"{_VALL}.x_real_time_every_run", runs),
     f"{_VALL}.x_real_time_two_idle_cores_bound")


# ---------------------------------------------------------------- docs/viewer.md
# benchmarks/viewer.py → benchmarks/results/viewer.json
_VWR = "benchmarks/results/viewer.json"


def span(xs: list[float]) -> str:
    """The range of a few values, "0.14–0.17", or one value when they round alike."""
    lo, hi = f"{min(xs):.2f}", f"{max(xs):.2f}"
    return lo if lo == hi else f"{lo}–{hi}"


def _on_runs(r: Any, load: str) -> list[Any]:
    return [run[load] for run in r["runs"] if run["viewer"]]


def viewer_row(load: str, label: str) -> Callable[[Any], str]:
    def value(r: Any) -> str:
        sm = r["summary"][load]
        ratio = f"{sm['ratio_of_means']:.2f}"
        if "per_frame_ratio_of_means" in sm:
            ratio += f"; per frame processed {sm['per_frame_ratio_of_means']:.2f}"
        kids = _on_runs(r, load)
        logger = span([k["viewer_process_cpu_s_per_s"]["logger"] for k in kids])
        rerun = span([k["viewer_process_cpu_s_per_s"]["rerun"] for k in kids])
        return (f"| {label} | {runs(sm['server_cpu_off_s_per_s'])} | {runs(sm['server_cpu_on_s_per_s'])} | {ratio} | "
                f"{span(sm['viewer_processes_cpu_s_per_s'])} (logger {logger}, rerun {rerun}) |")

    return value


def _loads(r: Any) -> list[float]:
    return [x for run in r["runs"] for part in ("video_10", "gaze_100") for x in run[part]["load_average_1min"]]


def _drops(r: Any) -> list[float]:
    return [run["video_10"]["frames_dropped"] / run["video_10"]["frames_sent"] for run in r["runs"]]


_add("docs/viewer.md", _VWR, str, "{}\n{}\n",
     viewer_row("video_10", "10 video sessions, 15 fps JPEG"), viewer_row("gaze_100", "100 gaze sessions, 30 Hz"))
_add("docs/viewer.md", _VWR, f1, "load average {} to {} during the runs",
     lambda r: min(_loads(r)), lambda r: max(_loads(r)))
_add("docs/viewer.md", _VWR, f0, "{} rounds of {} s each", "rounds", "duration_s")
_add("docs/viewer.md", _VWR, pct0, "video sessions dropped {} to {} of their\nframes",
     lambda r: min(_drops(r)), lambda r: max(_drops(r)))
_add("docs/viewer.md", _VWR, f3, "Per frame processed the server's CPU is {} times\nits cost without the viewer",
     "summary.video_10.per_frame_ratio_of_means")
_add("docs/viewer.md", _VWR, f3, "for 100 gaze sessions {} (", "summary.gaze_100.ratio_of_means")
