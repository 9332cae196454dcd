"""Recordings given as files, turned into the stream a client would send and driven through a session.

Every kind but the MCAP replay comes through here: a video, an OpenFace CSV, a recording
folder, a ROS bag, or an audio file alone. Each gives a gaze stream (vision over frames,
or samples read from a CSV; none for audio alone) and speech (audio through the server's
``AudioStage``, or a transcript), plus robot speech and labels where it has them.

Where the speech comes from, in order: a transcript or audio file in the argument's
``+`` group; a video's own sound track; a recording folder's audio file (``speech.wav``)
or its ``transcript.csv`` — with both, :attr:`ScoreOptions.folder_speech` picks (default
the audio: what the server would hear) and the other is named in a warning; a bag's
audio topic. Streams that end apart are checked and gaze that stops early continues as
face-absent samples (:mod:`helpcue.scoring.stream_ends`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from helpcue.calibration import CenterSetting
from helpcue.driver import SessionDriver
from helpcue.engine import NeedEngine
from helpcue.errors import InputError
from helpcue.inputs import RobotSpeech, Utterance
from helpcue.observer import SessionWatch
from helpcue.ops import AudioMarkOp, FinishOp, Op, RobotSpeechOp, UtteranceOp
from helpcue.perception import AudioStage
from helpcue.perception.video import FrameRateLimit, video_frames, vision_config
from helpcue.recordings.folder_audio import find_folder_audio
from helpcue.recordings.folders import Recording, read_recording_dir, read_robot_speech_csv, read_transcript_csv
from helpcue.recordings.labels import LabelSpan
from helpcue.rosbag import RosBag
from helpcue.scoring.inputs import ScoreInput
from helpcue.scoring.offline import OfflineRun, merged_ops, split_gaze_blocks
from helpcue.scoring.options import ScoreOptions
from helpcue.scoring.stages import (
    AudioChunk,
    Background,
    GazeArrays,
    SpeechResult,
    audio_chunks,
    run_speech,
    run_vision,
)
from helpcue.scoring.stream_ends import StreamEnds, continue_gaze, stream_end_warnings
from helpcue.scoring.vision_runs import run_overlapped_vision
from helpcue.vocabulary import MAX_SESSION_ENTRIES, VOCABULARY_FILE, Vocabulary, read_vocabulary_file

__all__ = ["FileScore", "drive_files", "recording_vocabulary"]

Progress = Callable[[str, int], Callable[[int], None]] | None


@dataclass
class FileScore:
    """A driven session of one file recording, and what scoring it needs besides."""

    run: OfflineRun
    duration_s: float
    labels: tuple[LabelSpan, ...]


def recording_vocabulary(spec: ScoreInput, opts: ScoreOptions) -> Vocabulary:
    """The session words of one recording: its folder's ``vocabulary.txt``, then
    ``--vocabulary``'s (together at most :data:`~helpcue.vocabulary.MAX_SESSION_ENTRIES`)."""
    if spec.folder is None or not (spec.folder / VOCABULARY_FILE).is_file():
        return opts.vocabulary
    own = read_vocabulary_file(spec.folder / VOCABULARY_FILE)
    words = own.merged(opts.vocabulary)
    if len(words) > MAX_SESSION_ENTRIES:
        raise InputError(f"{len(own)} words of {VOCABULARY_FILE} and {len(opts.vocabulary)} of --vocabulary make "
                         f"{len(words)} distinct entries; at most {MAX_SESSION_ENTRIES}",
                         field=str(spec.folder / VOCABULARY_FILE))
    return words


#: Decodes a recording's audio into chunks (None: no speech to score), appending what it
#: notes (a file read only in part, ...) to the list it is given.
AudioDecode = Callable[[list[str]], "list[AudioChunk] | None"]


def _speech_source(spec: ScoreInput, rec: Recording | None, bag: RosBag | None, opts: ScoreOptions,
                   warnings: list[str]) -> tuple[AudioDecode | None, tuple[Utterance, ...]]:
    """How the audio to recognise is decoded (None: no audio), and the transcript
    utterances to use. Warnings about the choice are appended to ``warnings`` here; those
    of decoding by the decoder, which may run on another thread (a bag's audio, read from
    the file its frames come from, is read here)."""
    bag_topic = bag.audio_topic if bag is not None else None
    if spec.audio is not None:
        path, video = spec.audio, spec.video

        def decode(notes: list[str]) -> list[AudioChunk] | None:
            try:
                chunks = audio_chunks(path, opts.audio_chunk_s, notes)
            except InputError as exc:
                if path != video:  # an audio file named explicitly must be readable
                    raise
                notes.append(f"no speech scored: {exc.detail}")
                return None
            if bag_topic is not None:
                notes.append(f"{path.name} is scored, not the bag's audio topic {bag_topic}")
            return chunks

        return decode, ()
    if spec.transcript is not None:
        if bag_topic is not None:
            warnings.append(f"{spec.transcript.name} is scored, not the bag's audio topic {bag_topic}")
        return None, read_transcript_csv(spec.transcript)
    if rec is not None and spec.folder is not None:
        audio = find_folder_audio(spec.folder)
        if audio is None:
            return None, rec.utterances
        if rec.utterances and opts.folder_speech == "transcript":
            warnings.append(f"{audio.path.name} is not scored: the folder's transcript.csv is (folder speech: "
                            "transcript)")
            return None, rec.utterances
        if rec.utterances:
            warnings.append(f"transcript.csv is not scored: the folder's {audio.path.name} is, through speech "
                            "recognition, as the server would hear it (--folder-speech transcript scores the "
                            "transcript)")
        return (lambda notes: audio_chunks(audio.path, opts.audio_chunk_s, notes, start_s=audio.start_s)), ()
    if bag is not None and bag_topic is not None:
        chunks = [AudioChunk(*c) for c in bag.audio()]
        return (lambda _notes: chunks), ()
    return None, ()


@dataclass
class _Heard:
    """A recording's audio: its chunks, what speech recognition made of them, and the
    seconds its decoding took."""

    chunks: list[AudioChunk]
    speech: SpeechResult
    decode_s: float


def _hear(decode: AudioDecode, notes: list[str], spec: ScoreInput, opts: ScoreOptions, engine: NeedEngine,
          progress: Progress) -> _Heard | None:
    """Decode the audio and run the server's speech stage over it (None: no audio)."""
    t0 = time.perf_counter()
    chunks = decode(notes)
    decode_s = time.perf_counter() - t0
    if not chunks:
        return None
    tick = progress("speech", 0) if progress else None
    stage = AudioStage(opts.perception, recording_vocabulary(spec, opts).merged(engine.vocabulary))
    return _Heard(chunks, run_speech(chunks, stage, finish=True, tick=tick), decode_s)


def _vision(frames: Any, opts: ScoreOptions, timings: dict[str, float], warnings: list[str],
            counts: dict[str, int], progress: Progress, watch: SessionWatch | None) -> GazeArrays:
    from helpcue.vision.pipeline import FaceGazePipeline

    pipeline = FaceGazePipeline(vision_config(opts.camera_px, opts.perception.vision_models_dir))
    tick = progress("frames", 0) if progress else None

    def seen(frame: Any, fg: Any) -> Any:
        if watch is not None:
            watch.frame(frame, None, fg)
        return fg.to_sample()

    if opts.vision_threads == 2:
        results, bad = run_overlapped_vision(frames, pipeline, seen, timings, tick=tick)
    else:
        results, bad = run_vision(frames, lambda frame, t: seen(frame, pipeline.process(frame, t)), timings,
                                  tick=tick)
    warnings += [f"frame {i}: {err}" for i, err in bad[:20]]
    samples = [x for x in results if x is not None]
    counts["frames"] = len(samples)
    return GazeArrays.of(samples)


def _gaze(spec: ScoreInput, rec: Recording | None, bag: RosBag | None, opts: ScoreOptions,
          timings: dict[str, float], warnings: list[str], counts: dict[str, int], progress: Progress,
          watch: SessionWatch | None) -> GazeArrays:
    t0 = time.perf_counter()
    if rec is not None:
        gaze = GazeArrays.of(rec.gaze)
    elif spec.openface is not None:
        from helpcue.openface import read_openface_frames

        of = read_openface_frames(spec.openface, timing=opts.frame_timing)
        gaze = GazeArrays(of.t_s.astype(np.float64), np.where(of.success, of.gaze_angle_x, 0.0),
                          np.where(of.success, of.gaze_angle_y, 0.0), of.confidence.astype(np.float64),
                          of.success.astype(bool))
    elif spec.video is not None:
        return _vision(video_frames(spec.video, opts.max_video_fps, warnings), opts, timings, warnings, counts,
                       progress, watch)
    elif bag is not None and bag.image_topic is not None:
        return _vision(bag.frames(FrameRateLimit(opts.max_video_fps)), opts, timings, warnings, counts, progress,
                       watch)
    else:
        return GazeArrays.of(())
    counts["frames"] = len(gaze)
    timings["decode"] = time.perf_counter() - t0
    return gaze


def _audio_events(chunks: Sequence[AudioChunk], speech: SpeechResult) -> list[tuple[float, int, list[Op]]]:
    events: list[tuple[float, int, list[Op]]] = []
    for c, utts, end in zip(chunks, speech.per_chunk, speech.ends_s, strict=True):
        ops: list[Op] = [UtteranceOp(u, "asr") for u in utts]
        if end is not None:
            ops.append(AudioMarkOp(end))
        events.append((c.capture_time_s, 1, ops))
    return events


def drive_files(spec: ScoreInput, engine: NeedEngine, opts: ScoreOptions, timings: dict[str, float],
                warnings: list[str], counts: dict[str, int], progress: Progress, *,
                watch: SessionWatch | None = None) -> FileScore:
    """Drive a session over one file recording (module docstring); the estimates are fused
    by the caller (``run.fuse()``). ``watch`` sees the frames and the driver's inputs
    (:mod:`helpcue.observer`); the gaze then goes in blocks of one fusion period, which
    changes nothing the engine computes."""
    rec = read_recording_dir(spec.folder, timing=opts.frame_timing) if spec.folder is not None else None
    bag = RosBag(spec.rosbag, opts.bag) if spec.rosbag is not None else None
    try:
        decode, utterances = _speech_source(spec, rec, bag, opts, warnings)
        at = len(warnings)  # where the audio's notes go: before those of the frames
        notes: list[str] = []
        speech_job: Background | None = None
        if decode is not None:  # decoded and recognised while vision runs
            speech_job = Background(lambda: _hear(decode, notes, spec, opts, engine, progress), "helpcue-score-asr")
        try:
            gaze = _gaze(spec, rec, bag, opts, timings, warnings, counts, progress, watch)
        except BaseException:
            if speech_job is not None:
                speech_job.result()  # an audio error first, as when the audio was read before the frames
            raise
    finally:
        if bag is not None:
            warnings += bag.notes
            bag.close()
    robot: tuple[RobotSpeech, ...] = rec.robot_speech if rec is not None else ()
    if spec.robot_speech is not None:
        robot = read_robot_speech_csv(spec.robot_speech)
    events: list[tuple[float, int, list[Op]]] = [(u.end_s, 1, [UtteranceOp(u, "transcript")]) for u in utterances]
    events += [(r.end_s, 2, [RobotSpeechOp(r)]) for r in robot]
    final: list[Op] = []
    audio_end: float | None = None
    heard: _Heard | None = speech_job.result() if speech_job is not None else None
    warnings[at:at] = notes
    if heard is not None:
        chunks, speech = heard.chunks, heard.speech
        timings["decode_audio"] = heard.decode_s
        timings["asr"] = speech.seconds
        events += _audio_events(chunks, speech)
        final = [UtteranceOp(u, "asr") for u in speech.final]
        warnings += [f"audio chunk {i}: {e}" for i, e in speech.rejected]
        last = chunks[-1]
        audio_end = last.capture_time_s + len(last.pcm16) / (2 * last.channels * last.sample_rate_hz)
    has_gaze = spec.kind in ("video", "openface", "folder") or (bag is not None and bag.image_topic is not None)
    counts["frames_with_face"] = int(gaze.face.sum())
    if has_gaze and counts["frames_with_face"] == 0:
        warnings.append("no frame with a tracked face" + (" (the file has no rows)" if not len(gaze) else
                                                          f" in {len(gaze)} frames: gaze is scored as absent"))
    ends = StreamEnds(gaze_s=float(gaze.t_s[-1]) if len(gaze) else None, audio_s=audio_end,
                      transcript_s=max((u.end_s for u in utterances), default=None),
                      robot_speech_s=max((r.end_s for r in robot), default=None))
    warnings += stream_end_warnings(ends, engine.params.gaze_analyzer.dropout_hold_s)
    counts["gaze_samples"] = len(gaze)
    gaze = continue_gaze(gaze, ends)
    counts["face_absent_samples_added"] = len(gaze) - counts["gaze_samples"]
    center = spec.center or (rec.center if rec is not None else CenterSetting())
    ga = engine.params.gaze_analyzer
    run = OfflineRun(SessionDriver(engine.new_session(**center.session_kwargs(ga.robot_x_rad, ga.robot_y_rad)),
                                      lateness_budget_s=opts.lateness_budget_s), watch=watch)
    ops = merged_ops(gaze, events) + final + [FinishOp()]
    if watch is not None:
        ops = split_gaze_blocks(ops, 1.0 / engine.params.fusion.rate_hz)
    run.apply(ops)
    duration = max([rec.duration_s if rec is not None else 0.0, *(e for e in (ends.gaze_s, audio_end) if e)])
    return FileScore(run, duration, rec.labels if rec is not None else ())
