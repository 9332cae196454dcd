"""Score one recording with the engine: inputs → the stream a client would send → estimates.

Same engine, same answer. A recording is turned into the sequence of inputs a robot
would stream for it (files: every input in originating-time order, as
``helpcue_client.sources.merge`` sends them; an MCAP recording: its inputs in the order
they arrived), perception runs as the server's does, and the engine is driven by the
server's rule — after each input the session advances to its watermark
(:func:`helpcue.session.watermark_s`: ``min(newest gaze time, newest audio time) -
lateness_budget_s``, the audio time left out once it lags the gaze by more than
``audio_stall_s``), and ``End`` advances to the newest input. So ``helpcue score`` and a
live session give identical estimates for the same inputs, utterances that would arrive
late included.

Where batching pays it is used: gaze between two other inputs is pushed as one block of
arrays; all ticks of the recording go through fusion in one call; decode, vision and
speech recognition run on separate threads. Utterances are scored one text-model call
each, as the server scores them: a batched MiniLM call pads texts and changes P(help) in
the 7th digit, which would break the equality.

With an observer (:mod:`helpcue.observer`) the recording is watched as a live session
is: frames and what vision saw on them (from the vision stage), the engine's inputs and
Center calibration (from the :class:`~helpcue.scoring.driver.Driver`), then the estimates.
The estimates are the same with or without it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from helpcue.engine import NeedEngine
from helpcue.errors import InputError, ParameterError
from helpcue.inputs import NeedEstimate, RobotSpeech, Utterance
from helpcue.observer import SessionInfo, SessionObserver, SessionWatch
from helpcue.recording import (
    LabelSpan,
    level_indices_at,
    read_labels_csv,
    read_recording_dir,
    read_robot_speech_csv,
    read_transcript_csv,
)
from helpcue.scoring.driver import Driver, Op, ScoredUtterance, compare_estimates, merged_ops, split_gaze_blocks
from helpcue.scoring.inputs import ScoreInput
from helpcue.scoring.replay import recorded_machine, replay_ops
from helpcue.scoring.stages import (
    Background,
    GazeArrays,
    SpeechResult,
    audio_chunks,
    run_speech,
    run_vision,
    video_frames,
    vision_config,
)

__all__ = ["ScoreOptions", "ScoreResult", "ScoredUtterance", "score_input"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True, slots=True)
class ScoreOptions:
    """How recordings are scored.

    - ``max_video_fps``: at most this many frames per second go through vision (the
      client's subsampling rule); 0 = every frame.
    - ``audio_chunk_s``: audio is fed in chunks of this length (the client's default).
    - ``lateness_budget_s``: the server's default budget, used for file inputs (an MCAP
      recording uses its session's own).
    - ``vision_models_dir`` / ``asr_backend`` / ``asr_model_dir``: as ``helpcue serve``'s.
    - ``camera_px``: (fx, fy, cx, cy) of video files, ``None`` entries = the default guess.
    """

    max_video_fps: float = 15.0
    audio_chunk_s: float = 0.1
    lateness_budget_s: float = 0.5
    vision_models_dir: Path | None = None
    asr_backend: str = "faster_whisper"
    asr_model_dir: str | None = None
    camera_px: tuple[float | None, float | None, float | None, float | None] = (None, None, None, None)

    def __post_init__(self) -> None:
        for name, lo, hi in (("max_video_fps", 0.0, 1000.0), ("audio_chunk_s", 0.01, 10.0),
                             ("lateness_budget_s", 0.0, 10.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo <= v <= hi):
                raise ParameterError(f"expected a number in [{lo:g}, {hi:g}], got {v!r}", field=f"score.{name}")


@dataclass
class ScoreResult:
    """Everything ``helpcue score`` knows about one scored recording."""

    name: str
    kind: str
    paths: dict[str, str]
    estimates: list[NeedEstimate]
    utterances: list[ScoredUtterance]
    labels: tuple[LabelSpan, ...]
    duration_s: float
    threshold: float
    bundle: str
    bundle_version: int
    timings_s: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    #: MCAP only: the reproduced estimates compared with the recorded ones.
    replay: dict[str, Any] | None = None


# ---------------------------------------------------------------------------- one recording


def _perception(options: ScoreOptions) -> Any:
    from helpcue.server.backends import PerceptionOptions

    return PerceptionOptions(vision_models_dir=options.vision_models_dir, asr_backend=options.asr_backend,
                             asr_model_dir=options.asr_model_dir)


def _speech_events(spec: ScoreInput, options: ScoreOptions, timings: dict[str, float], warnings: list[str],
                   tick: Callable[[int], None] | None) -> Background | None:
    """Start the speech stage on its own thread.

    An audio file named explicitly that cannot be read fails the recording
    (:class:`InputError`); a video's own sound track that is missing or unreadable is a
    warning and the recording is scored without speech (None).
    """
    from helpcue.server.backends import AudioStage

    assert spec.audio is not None
    t0 = time.perf_counter()
    try:
        chunks = audio_chunks(spec.audio, options.audio_chunk_s, warnings)
    except InputError as exc:
        if spec.audio != spec.video:
            raise
        warnings.append(f"no speech scored: {exc.detail}")
        return None
    timings["decode_audio"] = time.perf_counter() - t0
    stage = AudioStage(_perception(options))
    return Background(lambda: (chunks, run_speech(chunks, stage, finish=True, tick=tick)), "helpcue-score-asr")


def _audio_event_list(chunks: Sequence[Any], speech: SpeechResult) -> list[tuple[float, int, list[Op]]]:
    events: list[tuple[float, int, list[Op]]] = []
    for c, utts, end in zip(chunks, speech.per_chunk, speech.ends_s, strict=True):
        ops: list[Op] = [("utterance", (u, "asr")) for u in utts]
        if end is not None:
            ops.append(("audio_mark", end))
        events.append((c.capture_time_s, 1, ops))
    return events


def label_warnings(labels: Sequence[LabelSpan], duration_s: float, estimates: Sequence[NeedEstimate]) -> list[str]:
    """Warnings for labels that do not fit the recording: spans after its end, and
    labels that cover no estimate at all (so nothing is scored)."""
    if not labels:
        return []
    out: list[str] = []
    late = [s for s in labels if s.start_s >= duration_s]
    if late:
        first = min(late, key=lambda s: s.start_s)
        out.append(f"labels: {len(late)} of {len(labels)} span(s) start after the end of the recording "
                   f"({duration_s:.1f} s), the first [{first.start_s:g}, {first.end_s:g})")
    if estimates and not np.any(level_indices_at(labels, [e.t_s for e in estimates]) >= 0):
        out.append("labels: no estimate falls in a labelled span; nothing is scored")
    return out


def score_input(
    spec: ScoreInput,
    engine: NeedEngine,
    options: ScoreOptions | None = None,
    *,
    progress: Callable[[str, int], Callable[[int], None]] | None = None,
    observer: SessionObserver | None = None,
) -> ScoreResult:
    """Score one recording. ``progress(label, total)`` may return a per-item tick callback;
    ``observer`` watches it (module docstring).

    Raises :class:`~helpcue.errors.HelpcueError` for a recording that cannot be scored.
    """
    watch = None if observer is None else observer.watch(SessionInfo.of(spec.name, engine, spec.kind))
    try:
        result = _score(spec, engine, options, progress, watch)
    finally:
        if watch is not None:
            watch.close()
    return result


def _score(
    spec: ScoreInput,
    engine: NeedEngine,
    options: ScoreOptions | None,
    progress: Callable[[str, int], Callable[[int], None]] | None,
    watch: SessionWatch | None,
) -> ScoreResult:
    opts = options or ScoreOptions()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    warnings: list[str] = []
    counts: dict[str, int] = {}
    labels: tuple[LabelSpan, ...] = ()
    replay: dict[str, Any] | None = None
    duration = 0.0

    recorded: list[Any] | None = None
    machine: dict[str, Any] | None = None
    if spec.kind == "mcap":
        driver, recording, duration = replay_ops(spec, engine, opts.lateness_budget_s, _perception(opts), timings,
                                                 warnings, counts, progress, watch=watch)
        recorded = recording.estimates
        machine = recorded_machine(recording)
    else:
        session = engine.new_session()
        driver = Driver(session, opts.lateness_budget_s, watch=watch)
        events: list[tuple[float, int, list[Op]]] = []
        utterances: tuple[Utterance, ...] = ()
        robot: tuple[RobotSpeech, ...] = ()
        speech_job: Background | None = None
        if spec.audio is not None:
            tick = progress("speech", 0) if progress else None
            speech_job = _speech_events(spec, opts, timings, warnings, tick)
        t0 = time.perf_counter()
        if spec.kind == "folder":
            assert spec.folder is not None
            rec = read_recording_dir(spec.folder)
            gaze = GazeArrays.of(rec.gaze)
            counts["frames"] = len(gaze)
            counts["frames_with_face"] = int(gaze.face.sum())
            utterances, robot, labels = rec.utterances, rec.robot_speech, rec.labels
            duration = rec.duration_s
            timings["decode"] = time.perf_counter() - t0
        elif spec.kind == "openface":
            from helpcue.openface import read_openface_frames

            assert spec.openface is not None
            of = read_openface_frames(spec.openface)
            gaze = GazeArrays(of.t_s.astype(np.float64), np.where(of.success, of.gaze_angle_x, 0.0),
                              np.where(of.success, of.gaze_angle_y, 0.0), of.confidence.astype(np.float64),
                              of.success.astype(bool))
            counts["frames"] = len(gaze)
            counts["frames_with_face"] = int(gaze.face.sum())
            timings["decode"] = time.perf_counter() - t0
        else:
            from helpcue.vision.pipeline import FaceGazePipeline

            assert spec.video is not None
            pipeline = FaceGazePipeline(vision_config(opts.camera_px, opts.vision_models_dir))
            tick = progress("frames", 0) if progress else None

            def see(frame: Any, t: float) -> Any:
                fg = pipeline.process(frame, t)
                if watch is not None:
                    watch.frame(frame, None, fg)
                return fg.to_sample()

            results, bad = run_vision(video_frames(spec.video, opts.max_video_fps, warnings), see, timings, tick=tick)
            warnings += [f"frame {i}: {err}" for i, err in bad[:20]]
            samples = [x for x in results if x is not None]
            gaze = GazeArrays.of(samples)
            counts["frames"] = len(samples)
            counts["frames_with_face"] = int(gaze.face.sum())
        if spec.transcript is not None:
            utterances = read_transcript_csv(spec.transcript)
        if spec.robot_speech is not None:
            robot = read_robot_speech_csv(spec.robot_speech)
        events += [(u.end_s, 1, [("utterance", (u, "transcript"))]) for u in utterances]
        events += [(r.end_s, 2, [("robot_speech", r)]) for r in robot]
        final: list[Op] = []
        if speech_job is not None:
            chunks, speech = speech_job.result()
            timings["asr"] = speech.seconds
            events += _audio_event_list(chunks, speech)
            final = [("utterance", (u, "asr")) for u in speech.final]
            warnings += [f"audio chunk {i}: {e}" for i, e in speech.rejected]
            if chunks:
                last = chunks[-1]
                duration = max(duration, last.capture_time_s + len(last.pcm16) / (2 * last.channels
                                                                                   * last.sample_rate_hz))
        if counts.get("frames_with_face") == 0:
            warnings.append("no frame with a tracked face" + (" (the file has no rows)" if not len(gaze) else
                                                              f" in {len(gaze)} frames: gaze is scored as absent"))
        ops = merged_ops(gaze, events) + final + [("finish", None)]
        if watch is not None:
            ops = split_gaze_blocks(ops, 1.0 / engine.params.fusion.rate_hz)
        driver.apply(ops)
        counts["gaze_samples"] = len(gaze)
        if len(gaze):
            duration = max(duration, float(gaze.t_s[-1]))
    if spec.labels is not None:
        labels = read_labels_csv(spec.labels)
    t0 = time.perf_counter()
    estimates = driver.fuse()
    timings["fusion"] = time.perf_counter() - t0
    if watch is not None:
        watch.estimates(estimates)
    warnings[:0] = list(spec.notes)
    warnings += label_warnings(labels, duration, estimates)
    timings["text"] = driver.text_s
    timings["engine"] = driver.engine_s
    if recorded is not None:
        replay = {**compare_estimates(recorded, estimates), "machine": machine}
    timings["total"] = time.perf_counter() - t_start
    counts["estimates"] = len(estimates)
    counts["utterances"] = len(driver.utterances)
    counts["late_utterances"] = driver.session.state.late_utterances
    counts["inputs_rejected"] = len(driver.rejected)
    warnings += driver.rejected[:20]
    engine_ = driver.session.engine
    return ScoreResult(
        name=spec.name, kind=spec.kind, paths=spec.paths(), estimates=estimates, utterances=driver.utterances,
        labels=labels, duration_s=duration, threshold=engine_.params.fusion.threshold, bundle=engine_.name,
        bundle_version=engine_.version, timings_s=timings, counts=counts, warnings=warnings, replay=replay,
    )
