"""``helpcue score INPUT... --out DIR``: need timelines, plots and scores of recordings.

Each INPUT is one recording: a video (its own sound track, or ``clip.mp4+speech.wav``),
an OpenFace CSV with a transcript or audio (``p07.csv+p07_transcript.csv``), an audio file
alone (``talk.wav``), an MCAP session recording made by the server (replayed, and checked
against the estimates it recorded), a recording folder (docs/recordings.md), or a ROS 1
bag (``run.bag``) or ROS 2 bag folder (image and audio topics). CSV roles are read from
their headers; a labels CSV may join a ``+`` group. ``--name`` names each recording.

For each recording ``DIR/<name>/`` gets ``timeline.csv``, ``timeline.jsonl``,
``utterances.csv``, ``summary.json`` and ``timeline.png``; ``DIR/summary.json`` has all
recordings, the failed ones, and scores pooled over the labelled ones. A recording that
fails (a file named in it cannot be read) is reported under its name and skipped; the
exit status is 1 when any failed. Problems that do not stop scoring (a video without a
sound track, a file read only in part, no tracked face, labels outside the recording) are
warnings in the recording's summary.json and on the console. A bad option is one usage
error before any recording is read (exit status 2). Undefined scores print as n/a (null
in JSON). ``--rrd`` also writes ``DIR/<name>/<name>.rrd`` (the recording in the Rerun
viewer's layout, docs/viewer.md); ``--view`` writes them and shows them in the web viewer
on loopback until Ctrl-C. See docs/scoring.md.

The bundle: ``--bundle`` (default: ``default``, its highest version), or the version a
running server gives new sessions (``--from-server HOST:PORT``); the first line printed
says which version and why, and so does each recording's summary.json. An MCAP recording
replays with the version it was recorded with (from the models folder); a ``--bundle`` or
``--from-server`` that names another version, or a recorded version that is not there,
fails that recording unless ``--allow-other-bundle``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from helpcue.audio.asr import BACKENDS
from helpcue.commands.served_bundle import add_server_arguments
from helpcue.errors import HelpcueError, ParameterError
from helpcue.rosbag import SAMPLE_FORMATS

logger = logging.getLogger(__name__)

_ENGINE: Any = None
#: Warnings of a recording printed on the console (all of them are in its summary.json).
_SHOWN_WARNINGS = 5


def add_parser(sub: Any) -> None:
    from helpcue.perception import PerceptionOptions
    from helpcue.scoring.options import FOLDER_SPEECH, ScoreOptions

    # The defaults are the options classes' own (one default each: tests/test_config_tree.py).
    score, perception = ScoreOptions(), PerceptionOptions()
    p: argparse.ArgumentParser = sub.add_parser(
        "score", help="score recordings: need timelines, plots, precision/recall/F1 against labels",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="recording (path, or paths joined with +)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--name", action="append", default=[], dest="names", metavar="NAME",
                   help="the name of each recording (its output folder), once per INPUT in order "
                        "(default: the file or folder name)")
    p.add_argument("--labels", type=Path, action="append", default=[],
                   help="start_s,end_s,level CSV: once for one recording, once per recording in order, "
                        "or a folder of <name>.csv")
    p.add_argument("-j", "--jobs", type=int, default=1,
                   help="recordings scored in parallel processes (default: %(default)s)")
    p.add_argument("--bundle", default=None,
                   help="bundle NAME or NAME:VERSION from the models folder, or a bundle folder path "
                        "(default: default, its highest version; an MCAP recording: the version it was recorded "
                        "with)")
    p.add_argument("--models-dir", type=Path, default=None, help="models folder (default: the repository's)")
    add_server_arguments(p)
    p.add_argument("--allow-other-bundle", action="store_true",
                   help="replay an MCAP recording with the bundle asked for even when it was recorded with "
                        "another version (or the recorded one is not in the models folder); estimates will differ")
    p.add_argument("--max-fps", type=float, default=score.max_video_fps,
                   help="at most this many video frames per second through vision (0: every frame; "
                        "default: %(default)g)")
    p.add_argument("--vision-threads", type=int, choices=(1, 2), default=score.vision_threads,
                   help="threads one recording's vision runs on: 2 overlaps its iris and gaze half with its "
                        "tracking half, the same samples (default: %(default)s)")
    p.add_argument("--lateness-budget", type=float, default=score.lateness_budget_s,
                   help="the server's lateness budget (s) used for file inputs; MCAP uses its own "
                        "(default: %(default)g, the server's)")
    p.add_argument("--vision-models-dir", type=Path, default=perception.vision_models_dir,
                   help="perception models folder (default: the repository's)")
    p.add_argument("--asr-backend", choices=BACKENDS, default=perception.asr_backend,
                   help="speech recogniser (default: %(default)s)")
    p.add_argument("--asr-model-dir", default=perception.asr_model_dir,
                   help="ASR model folder (vosk: required; faster_whisper: default tiny.en)")
    for axis, default in (("fx", "frame width"), ("fy", "frame width"), ("cx", "frame centre"),
                          ("cy", "frame centre")):
        p.add_argument(f"--{axis}", type=float, default=None,
                       help=f"camera {axis} in pixels of video inputs (default: the {default})")
    p.add_argument("--center", action="append", default=[], metavar="auto|X,Y",
                   help="where Center is: 'auto' (found from the gaze; the bundle's default) or X,Y in gaze "
                        "angles (rad, fixed); once for every recording or once per recording in order")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate of OpenFace CSVs without a timestamp column (image sequences): frame n is "
                        "at (n - 1) / fps")
    p.add_argument("--time-column", default=None, metavar="NAME",
                   help="column of OpenFace CSVs holding each row's time in seconds (instead of timestamp)")
    p.add_argument("--folder-speech", choices=FOLDER_SPEECH, default=score.folder_speech,
                   help="what a recording folder with both speech.wav and transcript.csv is scored from "
                        "(default: %(default)s, through speech recognition, as the server would hear it)")
    p.add_argument("--vocabulary", type=Path, default=None, metavar="FILE",
                   help="task words for speech recognition, one word or phrase a line (at most 50), added to "
                        "each recording folder's vocabulary.txt and the bundle's vocabulary (docs/perception.md)")
    p.add_argument("--image-topic", default=None, metavar="TOPIC",
                   help="ROS bags: the sensor_msgs/Image or CompressedImage topic (default: the only one)")
    p.add_argument("--audio-topic", default=None, metavar="TOPIC",
                   help="ROS bags: the audio_common_msgs AudioData, AudioDataStamped or AudioStamped topic "
                        "(default: the only one)")
    p.add_argument("--audio-format", default=None, choices=sorted(SAMPLE_FORMATS),
                   help="ROS bags: sample format of AudioData when the bag has no AudioInfo topic")
    p.add_argument("--audio-rate", type=int, default=None, metavar="HZ",
                   help="ROS bags: sample rate of AudioData when the bag has no AudioInfo topic")
    p.add_argument("--audio-channels", type=int, default=None, metavar="N",
                   help="ROS bags: channel count of AudioData when the bag has no AudioInfo topic")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="score on a Ray cluster: ADDRESS of its head (HOST:PORT, as 'ray start --head' prints), or "
                        "without it RAY_ADDRESS's, else a Ray started here; one bundle load per Ray worker, the same "
                        "files as local scoring (docs/scoring.md; needs the cluster extra)")
    p.add_argument("--rrd", action="store_true",
                   help="also write DIR/<name>/<name>.rrd for the Rerun viewer (needs the viewer extra)")
    p.add_argument("--view", action="store_true",
                   help="write the .rrd files and show them in the web viewer until Ctrl-C (docs/viewer.md)")
    p.set_defaults(func=run)


def _bundle_folder(bundle: str, models_dir: Path | None) -> Path:
    """The folder ``--bundle`` names, its manifest checked (errors name ``--bundle``)."""
    from helpcue.bundle import read_manifest, resolve_bundle

    name, _, version = bundle.partition(":")
    if not Path(bundle).is_dir() and version and not version.isdigit():
        raise ParameterError(f"expected NAME or NAME:VERSION, got {bundle!r}", field="--bundle")
    try:
        folder = (Path(bundle) if Path(bundle).is_dir()
                  else resolve_bundle(name, int(version) if version else None, models_dir=models_dir))
        read_manifest(folder)
    except HelpcueError as exc:
        raise ParameterError(exc.detail, field="--bundle") from None
    return folder


def load_engine(bundle: str, models_dir: Path | None) -> Any:
    from helpcue.engine import NeedEngine

    return NeedEngine.load(_bundle_folder(bundle, models_dir))


def _choose_bundle(args: argparse.Namespace) -> tuple[Path, str, bool]:
    """The bundle folder ``--bundle`` / ``--from-server`` name, how it was chosen, and
    whether it was named on purpose (errors name the flag)."""
    from helpcue.bundle import read_manifest

    if args.from_server:
        from helpcue.commands.served_bundle import served_bundle

        name = args.bundle or ""
        if ":" in name or (name and Path(name).is_dir()):
            raise ParameterError("with --from-server give a bundle NAME (the server says the version)",
                                 field="--bundle")
        served = served_bundle(args.from_server, bundle=name, token_file=args.token_file, tls_ca=args.tls_ca,
                               models_dir=args.models_dir)
        return served.folder, served.describe(), True
    folder = _bundle_folder(args.bundle or "default", args.models_dir)
    ref = read_manifest(folder, verify=False)
    if args.bundle is None:
        how = f"the highest version of {ref.name!r} in the models folder"
    elif Path(args.bundle).is_dir():
        how = "--bundle (a folder)"
    else:
        how = "--bundle" if ":" in args.bundle else f"--bundle {ref.name} (its highest version)"
    return folder, how, args.bundle is not None


def _options(args: argparse.Namespace, bundle_source: str = "", bundle_given: bool = False) -> Any:
    """The scoring options, every argument checked before any recording is read.

    Errors name the command-line flag (``--fx``, ``--asr-model-dir``, ...).
    """
    from helpcue.audio.asr import AsrOptions, model_dir_problem
    from helpcue.openface import FrameTiming
    from helpcue.perception import PerceptionOptions
    from helpcue.rosbag import BagOptions
    from helpcue.scoring.options import ScoreOptions
    from helpcue.vision.config import CameraIntrinsics
    from helpcue.vocabulary import Vocabulary, read_vocabulary_file

    if args.jobs < 1:
        raise ParameterError(f"expected at least 1, got {args.jobs}", field="--jobs")
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise ParameterError(f"{out} exists and is not a folder", field="--out")
    for flag, folder in (("--models-dir", args.models_dir), ("--vision-models-dir", args.vision_models_dir),
                         ("--asr-model-dir", args.asr_model_dir)):
        if folder is not None and not Path(folder).is_dir():
            raise ParameterError(f"no such folder: {folder}", field=flag)
    if (problem := model_dir_problem(args.asr_backend, args.asr_model_dir)) is not None:
        raise ParameterError(problem, field="--asr-model-dir")
    flags = {"camera.fx_px": "--fx", "camera.fy_px": "--fy", "camera.cx_px": "--cx", "camera.cy_px": "--cy",
             "asr.backend": "--asr-backend", "asr.model_dir": "--asr-model-dir",
             "score.max_video_fps": "--max-fps", "score.lateness_budget_s": "--lateness-budget",
             "score.vision_threads": "--vision-threads",
             "fps": "--fps", "time_column": "--time-column", "image_topic": "--image-topic",
             "audio_topic": "--audio-topic", "audio_format": "--audio-format", "audio_rate_hz": "--audio-rate",
             "audio_channels": "--audio-channels", "score.folder_speech": "--folder-speech"}
    try:
        CameraIntrinsics(fx_px=args.fx, fy_px=args.fy, cx_px=args.cx, cy_px=args.cy)
        AsrOptions(backend=args.asr_backend, model_dir=args.asr_model_dir)
        timing = FrameTiming(fps=args.fps, time_column=args.time_column)
        bag = BagOptions(image_topic=args.image_topic, audio_topic=args.audio_topic, audio_format=args.audio_format,
                         audio_rate_hz=args.audio_rate, audio_channels=args.audio_channels)
        vocabulary = read_vocabulary_file(args.vocabulary) if args.vocabulary is not None else Vocabulary()
        return ScoreOptions(
            frame_timing=timing, bag=bag, folder_speech=args.folder_speech, vocabulary=vocabulary,
            max_video_fps=args.max_fps, lateness_budget_s=args.lateness_budget,
            vision_threads=args.vision_threads,
            perception=PerceptionOptions(vision_models_dir=args.vision_models_dir, asr_backend=args.asr_backend,
                                         asr_model_dir=args.asr_model_dir),
            camera_px=(args.fx, args.fy, args.cx, args.cy),
            bundle_source=bundle_source, bundle_given=bundle_given, allow_other_bundle=args.allow_other_bundle,
            models_dir=args.models_dir,
        )
    except HelpcueError as exc:
        raise ParameterError(exc.detail, field=flags.get(exc.field, exc.field)) from None


def _vs_baselines(scores: dict[str, Any]) -> str:
    """``F1 0.81 (language alone 0.76, always-help 0.55), 7 % of calm ticks flagged``."""
    from helpcue.scoring.outputs import score_text

    b = scores["baselines"]
    fa = b["fusion"]["false_alarm_rate"]
    return (f"F1 {score_text(scores['f1'])} (language alone {score_text(b['language_alone']['f1'])}, always-help "
            f"{score_text(b['always_help']['f1'])}), "
            + ("no calm ticks" if fa is None else f"{100 * fa:.0f} % of calm ticks flagged"))


def _with_centers(specs: list[Any], centers: list[str], n_inputs: int) -> list[Any]:
    """``--center`` given once (every recording) or once per recording (in argument order)."""
    from helpcue.calibration import CenterSetting

    if not centers:
        return specs
    if len(centers) not in (1, n_inputs):
        raise ParameterError(f"got {len(centers)} --center for {n_inputs} recordings: give one for all, or one "
                             "per recording (in order)", field="--center")
    parsed = [CenterSetting.parse(c, "--center") for c in centers]
    if len(parsed) == 1:
        return [dataclasses.replace(s, center=parsed[0]) for s in specs]
    return [dataclasses.replace(s, center=parsed[i]) for i, s in enumerate(specs)]


def _observer(out: Path, rrd: bool) -> Any:
    """The Rerun observer writing ``out/<name>/<name>.rrd`` (None without ``--rrd``)."""
    if not rrd:
        return None
    from helpcue.viewer.offline import RrdObserver

    return RrdObserver(path_for=lambda name: out / name / f"{name}.rrd")


def _init_worker(bundle: str, models_dir: Path | None, verbose: int) -> None:
    global _ENGINE
    logging.basicConfig(level=logging.WARNING - 10 * min(verbose, 2), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    _ENGINE = load_engine(bundle, models_dir)


def _score_one(spec: Any, options: Any, out: Path, plot: bool, bars: bool,
               rrd: bool = False) -> tuple[Any, Any, str | None]:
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
        result = score_input(spec, _ENGINE, options, progress=progress, observer=_observer(out, rrd))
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

    from helpcue.scoring.inputs import argument_name, resolve_inputs
    from helpcue.scoring.outputs import score_text, write_run_summary

    _options(args)  # every flag checked before the bundle is looked for (or a server asked)
    rrd = args.rrd or args.view
    if rrd:
        from helpcue.viewer.rerun_app import require_rerun

        require_rerun(field="--view" if args.view else "--rrd")
    folder, how, given_bundle = _choose_bundle(args)
    options = _options(args, how, given_bundle)
    bundle = str(folder)
    specs, bad_inputs = resolve_inputs(args.inputs, args.labels, args.names)
    specs = _with_centers(specs, args.center, len(args.inputs))
    given = dict(zip(args.inputs, args.names, strict=False))
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"cannot create {out}: {exc.strerror or exc}", field="--out") from None
    show = not args.no_progress and sys.stderr.isatty()
    done: dict[str, tuple[Any, Any, str | None]] = {}
    jobs = min(args.jobs, len(specs), os.cpu_count() or 1) if len(specs) > 1 else 1
    if not specs:
        jobs = 0
    from helpcue.bundle import read_manifest

    ref = read_manifest(folder, verify=False)
    print(f"bundle: {ref.name} v{ref.version} ({folder}), {how}"
          + ("; MCAP recordings replay with the version they were recorded with" if
             any(s.kind == "mcap" for s in specs) else ""))
    with tqdm(total=len(specs), desc="recordings", unit="rec", disable=not show, dynamic_ncols=True) as bar:
        if jobs == 0:
            pass
        elif args.ray is not None:
            from helpcue.scoring.on_ray import score_on_ray

            done.update(score_on_ray(specs, options, bundle_folder=folder, out=out, plot=not args.no_plot,
                                     address=args.ray or None, verbose=args.verbose,
                                     done=lambda _spec, _outcome: bar.update(1)))
        elif jobs == 1:
            _ENGINE = load_engine(bundle, args.models_dir)
            for spec in specs:
                done[spec.name] = _score_one(spec, options, out, not args.no_plot, show, rrd)
                bar.update(1)
        else:
            ctx = get_context("spawn")  # onnxruntime and threads do not survive fork
            with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker,
                                     initargs=(bundle, args.models_dir, args.verbose)) as pool:
                futures = {pool.submit(_score_one, s, options, out, not args.no_plot, False, rrd): s for s in specs}
                for fut in as_completed(futures):
                    spec = futures[fut]
                    try:
                        done[spec.name] = fut.result()
                    except Exception as exc:  # the worker process itself died
                        done[spec.name] = (None, None, f"{type(exc).__name__}: {exc}")
                    bar.update(1)
    summaries, results, failures = [], [], []
    for text, bad in bad_inputs:
        name = given.get(text) or argument_name(text)
        failures.append({"name": name, "inputs": {"argument": text}, "error": str(bad)})
        print(f"helpcue score: {name}: error: {bad}", file=sys.stderr)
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
        speed = s["speed_x_real_time"]
        warnings = s["warnings"]
        print(f"{s['name']}: {s['bundle']} v{s['bundle_version']}"
              + (f" ({s['bundle_source']})" if s["bundle_source"] == "recorded in the session" else "")
              + f", {s['duration_s']:.1f} s, {s['estimates']} estimates, needs help "
              f"{100.0 * s['needs_help_estimates'] / max(1, s['estimates']):.0f} %"
              + (f", {_vs_baselines(s['scores'])}" if s["scores"] else "")
              + (f", {speed:.0f}x real time" if speed else "")
              + (f", replay identical: {s['replay']['identical']}" if s["replay"] else "")
              + (f", {len(warnings)} warning(s)" if warnings else ""))
        for w in warnings[:_SHOWN_WARNINGS]:
            print(f"  warning: {w}")
        if len(warnings) > _SHOWN_WARNINGS:
            print(f"  ... {len(warnings) - _SHOWN_WARNINGS} more in {out / s['name'] / 'summary.json'}")
    pooled = doc["pooled_scores"]
    if pooled:
        ci = pooled.get("f1_ci95")
        print(f"pooled over {pooled['recordings']} labelled recording(s): precision "
              f"{score_text(pooled['precision'])}, recall {score_text(pooled['recall'])}, "
              f"F1 {score_text(pooled['f1'])}"
              + (f" (95 % CI {ci[0]:.3f}-{ci[1]:.3f})" if ci else "") + f"; {_vs_baselines(pooled)}")
    print(f"{len(summaries)} scored, {len(failures)} failed; results in {out}")
    if args.view and summaries:
        from helpcue.viewer.offline import open_recordings

        open_recordings([out / s["name"] / f"{s['name']}.rrd" for s in summaries],
                        announce=lambda text: print(text, flush=True))
    return 1 if failures else 0
