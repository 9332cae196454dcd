"""``helpcue score INPUT... --out DIR``: need timelines, plots and scores of recordings.

Each INPUT is one recording: a video (its own sound track, or ``clip.mp4+speech.wav``),
an OpenFace CSV with a transcript or audio (``p07.csv+p07_transcript.csv``), an MCAP
session recording made by the server (replayed, and checked against the estimates it
recorded), or a recording folder (docs/recordings.md). CSV roles are read from their
headers; a labels CSV may join a ``+`` group.

For each recording ``DIR/<name>/`` gets ``timeline.csv``, ``timeline.jsonl``,
``utterances.csv``, ``summary.json`` and ``timeline.png``; ``DIR/summary.json`` has all
recordings, the failed ones, and scores pooled over the labelled ones. A recording that
fails is reported and skipped; the exit status is 1 when any failed. See docs/scoring.md.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from helpcue.errors import HelpcueError, ParameterError

logger = logging.getLogger(__name__)

_ENGINE: Any = None


def add_parser(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "score", help="score recordings: need timelines, plots, precision/recall/F1 against labels",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="recording (path, or paths joined with +)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--labels", type=Path, action="append", default=[],
                   help="start_s,end_s,level CSV: once for one recording, once per recording in order, "
                        "or a folder of <name>.csv")
    p.add_argument("-j", "--jobs", type=int, default=1, help="recordings scored in parallel processes")
    p.add_argument("--bundle", default="default",
                   help="bundle NAME or NAME:VERSION from the models folder, or a bundle folder path")
    p.add_argument("--models-dir", type=Path, default=None, help="models folder (default: the repository's)")
    p.add_argument("--max-fps", type=float, default=15.0,
                   help="at most this many video frames per second through vision (0: every frame)")
    p.add_argument("--lateness-budget", type=float, default=0.5,
                   help="the server's lateness budget (s) used for file inputs; MCAP uses its own")
    p.add_argument("--vision-models-dir", type=Path, default=None, help="perception models folder")
    p.add_argument("--asr-backend", default="faster_whisper", help="faster_whisper, vosk or pocketsphinx")
    p.add_argument("--asr-model-dir", default=None, help="ASR model folder (vosk: required)")
    for axis in ("fx", "fy", "cx", "cy"):
        p.add_argument(f"--{axis}", type=float, default=None, help=f"camera {axis} in pixels (video inputs)")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def _load_engine(bundle: str, models_dir: Path | None) -> Any:
    from helpcue.engine import NeedEngine

    if Path(bundle).is_dir():
        return NeedEngine.load(Path(bundle))
    name, _, version = bundle.partition(":")
    if version and not version.isdigit():
        raise ParameterError(f"expected NAME or NAME:VERSION, got {bundle!r}", field="--bundle")
    return NeedEngine.load(name=name, version=int(version) if version else None, models_dir=models_dir)


def _init_worker(bundle: str, models_dir: Path | None, verbose: int) -> None:
    global _ENGINE
    logging.basicConfig(level=logging.WARNING - 10 * min(verbose, 2), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    _ENGINE = _load_engine(bundle, models_dir)


def _score_one(spec: Any, options: Any, out: Path, plot: bool, bars: bool) -> tuple[Any, Any, str | None]:
    """(summary, result, error) of one recording; never raises for a bad recording."""
    from helpcue.scoring.outputs import write_recording
    from helpcue.scoring.runner import score_input

    progress = None
    if bars:
        from tqdm import tqdm

        def progress(label: str, total: int) -> Any:
            bar = tqdm(total=total or None, desc=f"{spec.name} {label}", unit="", leave=False, dynamic_ncols=True)
            return bar.update

    try:
        result = score_input(spec, _ENGINE, options, progress=progress)
        summary = write_recording(result, out / spec.name, plot=plot)
        return summary, result, None
    except HelpcueError as exc:
        return None, None, str(exc)
    except Exception as exc:  # a bug or a library failure on one file must not stop the others
        logger.exception("scoring %s failed", spec.name)
        return None, None, f"{type(exc).__name__}: {exc}"


def run(args: argparse.Namespace) -> int:
    global _ENGINE
    from tqdm import tqdm

    from helpcue.scoring.inputs import resolve_inputs
    from helpcue.scoring.outputs import write_run_summary
    from helpcue.scoring.runner import ScoreOptions

    if args.jobs < 1:
        raise ParameterError(f"expected at least 1, got {args.jobs}", field="--jobs")
    specs, bad_inputs = resolve_inputs(args.inputs, args.labels)
    options = ScoreOptions(
        max_video_fps=args.max_fps, lateness_budget_s=args.lateness_budget, vision_models_dir=args.vision_models_dir,
        asr_backend=args.asr_backend, asr_model_dir=args.asr_model_dir, camera_px=(args.fx, args.fy, args.cx, args.cy),
    )
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    show = not args.no_progress and sys.stderr.isatty()
    done: dict[str, tuple[Any, Any, str | None]] = {}
    jobs = min(args.jobs, len(specs), os.cpu_count() or 1) if len(specs) > 1 else 1
    if not specs:
        jobs = 0
    with tqdm(total=len(specs), desc="recordings", unit="rec", disable=not show, dynamic_ncols=True) as bar:
        if jobs == 0:
            pass
        elif jobs == 1:
            _ENGINE = _load_engine(args.bundle, args.models_dir)
            for spec in specs:
                done[spec.name] = _score_one(spec, options, out, not args.no_plot, show)
                bar.update(1)
        else:
            ctx = get_context("spawn")  # onnxruntime and threads do not survive fork
            with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker,
                                     initargs=(args.bundle, args.models_dir, args.verbose)) as pool:
                futures = {pool.submit(_score_one, s, options, out, not args.no_plot, False): s for s in specs}
                for fut in as_completed(futures):
                    spec = futures[fut]
                    try:
                        done[spec.name] = fut.result()
                    except Exception as exc:  # the worker process itself died
                        done[spec.name] = (None, None, f"{type(exc).__name__}: {exc}")
                    bar.update(1)
    summaries, results, failures = [], [], []
    for text, bad in bad_inputs:
        failures.append({"name": text, "inputs": {"argument": text}, "error": str(bad)})
        print(f"helpcue score: {text}: error: {bad}", file=sys.stderr)
    for spec in specs:
        summary, result, error = done[spec.name]
        if error is not None:
            failures.append({"name": spec.name, "inputs": spec.paths(), "error": error})
            print(f"helpcue score: {spec.name}: error: {error}", file=sys.stderr)
        else:
            summaries.append(summary)
            results.append(result)
    doc = write_run_summary(out, summaries, failures, results)
    for s in summaries:
        f1 = s["scores"]["f1"] if s["scores"] else None
        speed = s["speed_x_real_time"]
        print(f"{s['name']}: {s['duration_s']:.1f} s, {s['estimates']} estimates, needs help "
              f"{100.0 * s['needs_help_estimates'] / max(1, s['estimates']):.0f} %"
              + (f", F1 {f1:.3f}" if f1 is not None else "")
              + (f", {speed:.0f}x real time" if speed else "")
              + (f", replay identical: {s['replay']['identical']}" if s["replay"] else ""))
    pooled = doc["pooled_scores"]
    if pooled:
        ci = pooled.get("f1_ci95")
        print(f"pooled over {pooled['recordings']} labelled recording(s): precision {pooled['precision']:.3f}, "
              f"recall {pooled['recall']:.3f}, F1 {pooled['f1']:.3f}"
              + (f" (95 % CI {ci[0]:.3f}-{ci[1]:.3f})" if ci else ""))
    print(f"{len(summaries)} scored, {len(failures)} failed; results in {out}")
    return 1 if failures else 0
