"""Replay an MCAP session recording (:mod:`helpcue.recordings.mcap`) through the engine.

The recorded inputs are applied in the order they arrived (their MCAP ``sequence``),
through the server's own perception stages (:class:`helpcue.perception.FrameStage`
for frames, :class:`~helpcue.perception.AudioStage` for audio) and the server's
watermark rule with the session's own lateness budget, start time, calibration and
camera. The estimates come out identical to those the server sent, which
:func:`helpcue.scoring.offline.compare_estimates` checks against the recorded ones.

A session resumed from a snapshot carries the snapshot in its config and replays from it,
watermark and all (:meth:`helpcue.driver.SessionDriver.restore`); so does one resumed with
a token, whose recording holds the snapshot the server resumed it from. (A recording made
before the server wrote that snapshot cannot be replayed alone: an error says so.) A move
to another version is replayed where the server applied it, with that version from the
models folder; a replay on another version than the recorded one (``allow_other_bundle``)
stays on it and says that the recorded moves were not followed.

Which bundle version replays it (:func:`replay_engine`): the one the session ran on, as its
``SessionStarted`` records it, looked up in the models folder, so the replay reproduces
the session. A bundle named on purpose (``helpcue score --bundle`` or ``--from-server``)
that is another version, or a recorded version that is not in the models folder, fails
the recording with an error saying which, unless ``allow_other_bundle`` (then it replays
with the other version and warns that estimates will differ).
"""

from __future__ import annotations

import functools
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from helpcue.bundle import default_models_dir, resolve_bundle
from helpcue.driver import SessionDriver
from helpcue.engine import NeedEngine
from helpcue.errors import BundleError, HelpcueError, InputError, ParameterError
from helpcue.inputs import MAX_TIME_S
from helpcue.observer import SessionWatch
from helpcue.ops import AudioMarkOp, FinishOp, GazeOp, MigrateOp, Op, RobotSpeechOp, UtteranceOp
from helpcue.perception import AudioStage, FrameInput, FrameStage, PerceptionOptions
from helpcue.proto_inputs import CALIBRATION_MODES, gaze_sample_of, robot_speech_of, utterance_of
from helpcue.recordings.mcap import RecordedSession, input_time_s, read_session_recording
from helpcue.scoring.inputs import ScoreInput
from helpcue.scoring.offline import OfflineRun
from helpcue.scoring.stages import AudioChunk, Background, run_speech, run_vision
from helpcue.snapshots import open_unchecked
from helpcue.threads import machine_fingerprint, same_kernels
from helpcue.vocabulary import MAX_SESSION_ENTRIES, Vocabulary
from helpcue.watermark import DEFAULT_AUDIO_STALL_S

__all__ = ["describe_machine", "recorded_bundle", "recorded_machine", "replay_engine", "replay_ops"]


def recorded_bundle(rec: RecordedSession) -> tuple[str, int] | None:
    """The (bundle, version) the recorded session ran on (None: no SessionStarted in it)."""
    if rec.started is None or not rec.started.bundle_name:
        return None
    return rec.started.bundle_name, rec.started.bundle_version


@functools.lru_cache(maxsize=4)
def _load(folder: Path) -> NeedEngine:
    return NeedEngine.load(folder)


def _migration_engine(rec: RecordedSession, engine: NeedEngine, version: int, models_dir: Path | None) -> NeedEngine:
    """The version of ``engine``'s bundle a recorded move went to, from the models folder
    (InputError naming the file)."""
    name = engine.name
    try:
        folder = resolve_bundle(name, version, models_dir=models_dir)
    except (BundleError, ParameterError, InputError):
        raise InputError(f"the session moved to bundle {name} v{version}, which is not in the models folder "
                         f"{models_dir or default_models_dir()}: copy that version there (or give --models-dir)",
                         field=str(rec.path)) from None
    return _load(folder.resolve())


def replay_engine(rec: RecordedSession, engine: NeedEngine, *, given: bool, allow_other_bundle: bool,
                  models_dir: Path | None) -> tuple[NeedEngine, str]:
    """The engine that replays ``rec``, and why (see the module docstring).

    ``engine`` is the one asked for (``given``: named on purpose, not just the default).
    Raises :class:`InputError` naming the file when the replay would not run on the
    recorded version and ``allow_other_bundle`` is false.
    """
    recorded = recorded_bundle(rec)
    if recorded is None or recorded == (engine.name, engine.version):
        return engine, "recorded in the session" if recorded is not None else ""
    name, version = recorded
    asked = f"{engine.name} v{engine.version}"
    where = str(rec.path)
    if given:
        if allow_other_bundle:
            return engine, "asked for (not the recorded version)"
        raise InputError(f"recorded with bundle {name} v{version}, but {asked} was asked for: the replay would not "
                         f"reproduce the session's estimates; leave out --bundle/--from-server to replay with the "
                         f"recorded version, or add --allow-other-bundle to replay with {asked}", field=where)
    try:
        folder = resolve_bundle(name, version, models_dir=models_dir)
    except (BundleError, ParameterError, InputError):
        if allow_other_bundle:
            return engine, "the default (the recorded version is not in the models folder)"
        raise InputError(f"recorded with bundle {name} v{version}, which is not in the models folder "
                         f"{models_dir or default_models_dir()}: copy that version there (or give --models-dir), "
                         f"or add --allow-other-bundle to replay with {asked}", field=where) from None
    return _load(folder.resolve()), "recorded in the session"

def recorded_machine(rec: RecordedSession) -> dict[str, Any]:
    """The machine a recording was made on and this one, and whether their kernels match.

    ``same_kernels`` is true when instruction set and library versions are equal, so the
    replay is expected bit-identical (helpcue.threads); ``None`` for a recording made
    before the fingerprint was stored.
    """
    here = machine_fingerprint()
    raw = rec.metadata.get("machine")
    there: dict[str, Any] | None = None
    if raw:
        try:
            loaded = json.loads(raw)
        except ValueError:
            loaded = None
        there = loaded if isinstance(loaded, dict) else None
    return {"recorded": there, "replayed": here, "same_kernels": None if there is None else same_kernels(there, here)}


def describe_machine(fp: dict[str, Any]) -> str:
    """``CPU model, ISA flags, library versions`` in one line."""
    libs = ", ".join(f"{k} {v}" for k, v in sorted(dict(fp.get("libraries") or {}).items()))
    return f"{fp.get('cpu_model', '?')}; {' '.join(fp.get('isa') or []) or 'no ISA flags'}; {libs}"


def read_recording(spec: ScoreInput, timings: dict[str, float]) -> RecordedSession:
    """The MCAP recording of ``spec`` (its read time in ``timings["read"]``)."""
    assert spec.mcap is not None
    t0 = time.perf_counter()
    rec = read_session_recording(spec.mcap)
    timings["read"] = time.perf_counter() - t0
    return rec


def replay_ops(
    rec: RecordedSession,
    engine: NeedEngine,
    lateness_budget_s: float,
    perception: PerceptionOptions,
    timings: dict[str, float],
    warnings: list[str],
    counts: dict[str, int],
    progress: Callable[[str, int], Callable[[int], None]] | None = None,
    *,
    watch: SessionWatch | None = None,
    models_dir: Path | None = None,
) -> tuple[OfflineRun, float]:
    """Drive a session through the recording's inputs; returns the run (ticks not yet
    fused) and the recording's duration (newest input time). ``watch`` sees the frames and
    the driver's inputs (:mod:`helpcue.observer`); ``models_dir`` holds the versions the
    session moved to."""
    cfg = rec.config
    where = str(rec.path)
    if cfg.resume_token and not cfg.resume_snapshot:
        raise InputError("this session was resumed with a token and recorded without the snapshot it resumed "
                         "from: its state before the resume is in an earlier recording, so it cannot be replayed "
                         "alone", field=where)
    if rec.truncated:
        warnings.append("the recording has no footer (the server stopped before closing it); replayed as far as "
                        "it goes")
    # The session's audio_stall_s as the server reported it; recordings made before the
    # setting existed (their SessionStarted lacks it) waited for the audio for ever. Without
    # a SessionStarted, the value asked for, else the server's default.
    stall = cfg.audio_stall_s if cfg.HasField("audio_stall_s") else DEFAULT_AUDIO_STALL_S
    # The server's limits on what a session holds ahead of its ticks, as it reported them
    # (0 in recordings made before it did: none), so the replay refuses what it refused.
    gaze_limit = utterance_limit = None
    if rec.started is not None:
        gaze_limit = rec.started.max_pending_gaze_samples or None
        utterance_limit = rec.started.max_pending_utterances or None
        budget = rec.started.lateness_budget_s
        stall = rec.started.audio_stall_s if rec.started.HasField("audio_stall_s") else math.inf
        if (rec.started.bundle_name, rec.started.bundle_version) != (engine.name, engine.version):
            warnings.append(f"recorded with bundle {rec.started.bundle_name} v{rec.started.bundle_version}, "
                            f"replayed with {engine.name} v{engine.version}: estimates will differ")
    else:
        budget = cfg.lateness_budget_s if cfg.HasField("lateness_budget_s") else lateness_budget_s
    if rec.ended is not None and rec.ended.frames_dropped:
        # The recording holds every frame as it arrived; the live queue dropped some of them.
        warnings.append(f"the live session dropped {rec.ended.frames_dropped} video frame(s) (keep-newest queue "
                        "policy); the replay processes every recorded frame, so its estimates may differ (record "
                        "with QUEUE_POLICY_BACKPRESSURE for an exact replay)")
    machine = recorded_machine(rec)
    if machine["recorded"] is not None and not machine["same_kernels"]:
        warnings.append(f"recorded on another machine ({describe_machine(machine['recorded'])}), replayed on "
                        f"{describe_machine(machine['replayed'])}: estimates may differ in the last bits")
    if cfg.resume_snapshot:
        # A file the user replays is trusted: its times are checked, but not held to a server's lead.
        driver = SessionDriver.restore(engine, open_unchecked(bytes(cfg.resume_snapshot)), max_lead_s=MAX_TIME_S,
                                       lateness_budget_s=budget, audio_stall_s=stall,
                                       max_pending_gaze_samples=gaze_limit, max_pending_utterances=utterance_limit)
    else:
        driver = SessionDriver(engine.new_session(
            start_s=cfg.start_s if cfg.HasField("start_s") else 0.0,
            center_offset_x_rad=cfg.calibration.center_offset_x_rad,
            center_offset_y_rad=cfg.calibration.center_offset_y_rad,
            calibration=CALIBRATION_MODES.get(cfg.calibration.mode),
        ), lateness_budget_s=budget, audio_stall_s=stall, max_pending_gaze_samples=gaze_limit,
            max_pending_utterances=utterance_limit)
    run = OfflineRun(driver, watch=watch)
    ended = any(kind == "end" for _s, kind, _m in rec.inputs)
    inputs = rec.inputs
    if ended:
        stop = next(i for i, (_s, kind, _m) in enumerate(inputs) if kind == "end")
        inputs = inputs[: stop + 1]

    chunks = [AudioChunk(m.capture_time_s, m.sample_rate_hz, m.channels, bytes(m.pcm16))
              for _s, kind, m in inputs if kind == "audio_chunk"]
    speech_job: Background | None = None
    if chunks:
        # The recorded config's words, then the replaying bundle's, as the server merges them.
        words = Vocabulary.of(cfg.vocabulary, field=f"{where}:config.vocabulary", max_entries=MAX_SESSION_ENTRIES)
        stage = AudioStage(perception, words.merged(engine.vocabulary))
        tick = progress("speech", len(chunks)) if progress else None
        speech_job = Background(lambda: run_speech(chunks, stage, finish=ended, tick=tick), "helpcue-replay-asr")
    frames = [FrameInput(m.capture_time_s, m.encoding, bytes(m.data), m.width_px, m.height_px)
              for _s, kind, m in inputs if kind == "video_frame"]
    samples: list[Any] = []
    if frames:
        c = cfg.camera
        fstage = FrameStage(perception, (c.fx_px or None, c.fy_px or None, c.cx_px or None, c.cy_px or None),
                            watch=watch)
        tick = progress("frames", len(frames)) if progress else None
        samples, bad = run_vision(((f.capture_time_s, f) for f in frames), lambda f, _t: fstage.process(f)[0],
                                  timings, tick=tick)
        warnings += [f"frame {i}: {e}" for i, e in bad[:20]]
        counts["frames"] = len(frames)
        counts["frames_with_face"] = sum(1 for s in samples if s is not None and s.face)
    speech = speech_job.result() if speech_job is not None else None
    if speech is not None:
        timings["asr"] = speech.seconds
        warnings += [f"audio chunk {i}: {e}" for i, e in speech.rejected[:20]]

    ops: list[Op] = []
    fi = ai = 0
    rejected = moves_skipped = 0
    for _seq, kind, m in inputs:
        try:
            if kind == "video_frame":
                sample = samples[fi]
                fi += 1
                if sample is not None:
                    ops.append(GazeOp(sample, "video_frame"))
            elif kind == "gaze_sample":
                ops.append(GazeOp(gaze_sample_of(m)))
            elif kind == "gaze_samples":
                ops += [GazeOp(gaze_sample_of(g), f"gaze_samples.samples[{k}]") for k, g in enumerate(m.samples)]
            elif kind == "audio_chunk":
                assert speech is not None
                ops += [UtteranceOp(u, "asr") for u in speech.per_chunk[ai]]
                if speech.ends_s[ai] is not None:
                    ops.append(AudioMarkOp(speech.ends_s[ai]))
                ai += 1
            elif kind == "utterance":
                ops.append(UtteranceOp(utterance_of(m), "client"))
            elif kind == "robot_speech":
                ops.append(RobotSpeechOp(robot_speech_of(m)))
            elif kind == "migrate":
                if recorded_bundle(rec) not in (None, (engine.name, engine.version)):
                    moves_skipped += 1  # replaying on another version: stay on it
                    continue
                cal = cfg.calibration
                ops.append(MigrateOp(_migration_engine(rec, engine, m.bundle_version, models_dir), "recorded",
                                     cal.center_offset_x_rad, cal.center_offset_y_rad))
            elif kind == "end":
                if speech is not None:
                    ops += [UtteranceOp(u, "asr") for u in speech.final]
                ops.append(FinishOp())
        except HelpcueError as exc:
            if kind == "migrate":  # not a refused input: the replay cannot follow the session
                raise
            rejected += 1
            if rejected <= 20:
                warnings.append(f"{kind}: {exc}")
    if moves_skipped:
        warnings.append(f"the session moved to another version {moves_skipped} time(s); replayed with "
                        f"{engine.name} v{engine.version} throughout")
    counts["inputs"] = len(inputs)
    counts["inputs_rejected_in_replay"] = rejected
    counts["gaze_samples"] = sum(1 for op in ops if isinstance(op, GazeOp))
    run.apply(ops)
    duration = max((input_time_s(kind, m) for _s, kind, m in inputs if kind != "migrate"), default=0.0)
    return run, duration
