"""Real-input sessions: real gaze of real people, with labelled speech rendered by espeak-ng.

No public data set has gaze, speech and need labels together (DESIGN.md). These sessions
come as close as the material we may use allows, and say what they are: **synthetic
speech on real gaze**. Each session is a recording folder (``docs/recordings.md``):

* ``gaze.csv`` — a real gaze track, repeated end to end from a seeded start to the
  session's length (the values are untouched; only time is tiled). Tracks
  (:data:`TRACKS`): our own vision over the vendored py-feat clip of a real person
  (``tests/data/vision``, MIT), and real OpenFace 2.0 output of a real person in
  conversation (FACSvatar, LGPL-3.0: read from ``../shared/data`` when present, never
  vendored, evaluation only);
* ``speech.wav`` — 16 kHz mono: utterances of our labelled text set
  (``data/text/utterances.csv``) and the closers written for this project
  (``data/text/closers.csv``), **of the session's split only** (``train`` for training
  sessions, ``heldout`` for evaluation), spoken by espeak-ng with a voice
  (:data:`VOICES`) and a rate (:data:`RATE_WPM`) drawn per session from its seed, over a
  faint seeded noise floor;
* ``transcript.csv`` — what the server hears: ``speech.wav`` through the server's own
  voice-activity detection and speech recognition, with the default bundle's task
  vocabulary (``data/text/task_vocabulary.txt``; :func:`transcribe_like_the_server`);
* ``script.csv`` — what was said, when, its label and its role (``help``, ``calm``,
  ``retract``, ``thanks``; for reference and for the per-scenario evaluation);
* ``labels.csv`` — :func:`labels_of`: a help request (label 1) means *needs help*
  (level 3) from its start until the next utterance starts or :data:`NEED_HORIZON_S`
  after it ends, whichever is first; everything else (calm remarks, closers, silence)
  is ``flow``;
* ``recording.json`` — name, duration and how the session was made (``metadata``, whose
  ``scenario`` and ``plan`` both name the session's scenario).

Scenarios (:data:`PLANS`, :mod:`helpcue_export.scenarios`; a set's sessions take them in
turn, each with its own seed): the sparse plans — ``mixed`` (help and calm talk, an
utterance every ~18 s), ``calm_then_help``, ``help_then_calm``, ``silent_stretches``
(long quiet gaps) — and the conversation scenarios — ``dense`` (an utterance every
2–5 s, help and calm interleaved, a closer now and then after a request), ``calm_runs``,
``retracted`` ("never mind" at once, or a thank-you a few seconds later), ``silence_after_request``,
``calm_only`` and ``never_speaks``. :func:`plan_script` writes a script from a scenario
without rendering anything. Rendering is deterministic given the seed, the
versions of espeak-ng and the speech recogniser, and the CPU's kernels; so each set is
rendered once and frozen as data (:mod:`helpcue_export.real_input_data`), and builds and
evaluations read the frozen sets (:func:`helpcue_export.real_input_data.frozen_sessions`),
the same on every machine.
"""

from __future__ import annotations

import csv
import json
import logging
import subprocess
import tempfile
import wave
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from helpcue.inputs import GazeSample, Utterance
from helpcue.openface import read_openface_csv, write_openface_csv
from helpcue.recordings.folders import write_transcript_csv
from helpcue.recordings.labels import write_labels_csv

from helpcue_export.real_input_scripts import NEED_HORIZON_S, PLANS, Pools, labels_of, plan_script, utterance_pools
from helpcue_export.scenarios import scenario_of
from helpcue_export.shared_data import shared_data_dir

__all__ = [
    "NEED_HORIZON_S",
    "PLANS",
    "TRACKS",
    "VOICES",
    "GazeTrack",
    "SessionSpec",
    "build_sessions",
    "load_track",
    "session_specs",
    "shared_dir",
    "transcribe_like_the_server",
]

logger = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
#: espeak-ng voices (accents and voice variants); each session draws one with its seed.
VOICES = ("en-us", "en-gb", "en-gb-x-rp", "en-us+f3", "en-gb+f2", "en-us+m3", "en-gb-scotland", "en-029",
          "en-gb-x-gbclan", "en-gb-x-gbcwmd", "en-us+f4", "en-gb-x-rp+f5")
#: espeak-ng speaking rates (words per minute, inclusive); each session draws one with its seed.
RATE_WPM = (125, 195)
#: A session's length (s), drawn uniformly with its seed.
SESSION_S = (150.0, 300.0)
_RATE_HZ = 16_000


def shared_dir() -> Path:
    """The shared folder that holds ``data/`` (:mod:`helpcue_export.shared_data`)."""
    return shared_data_dir().parent


@dataclass(frozen=True)
class GazeTrack:
    """A real gaze track and where it came from."""

    name: str
    samples: tuple[GazeSample, ...]
    source: str
    licence: str
    trainable: bool


#: name → (how it is read, source, licence, may it be used for training)
TRACKS: dict[str, tuple[str, str, str, bool]] = {
    "pexels_woman": ("vision:tests/data/vision/pyfeat_WolfgangLanger_Pexels.mp4",
                     "py-feat test clip (Pexels, Wolfgang Langer) through helpcue's vision", "MIT", True),
    "facsvatar_p0": ("openface:data/openface/FACSvatar_2people_60fps_p0_clean.csv",
                     "FACSvatar: real OpenFace 2.0 output of a person in conversation", "LGPL-3.0 (not vendored)",
                     False),
}


def frozen_track_path(name: str) -> Path:
    """Where a vision track's frozen gaze lives (:mod:`helpcue_export.real_input_data`)."""
    return REPO / "data" / "real_input" / "tracks" / f"{name}.csv"


def load_track(name: str, *, frozen: bool = True) -> GazeTrack | None:
    """The track, or None when its file is not on this machine (the FACSvatar track
    lives in ``../shared`` only). A vision track is read from its frozen copy
    (:func:`frozen_track_path`, the same on every machine) unless ``frozen`` is off or
    there is none; then our vision runs over its video."""
    how, source, licence, trainable = TRACKS[name]
    kind, rel = how.split(":", 1)
    if kind == "openface":
        path = shared_dir() / rel
        if not path.is_file():
            return None
        samples = list(read_openface_csv(path))
    elif frozen and frozen_track_path(name).is_file():
        samples = list(read_openface_csv(frozen_track_path(name)))
    else:
        samples = _vision_track(REPO / rel)
    return GazeTrack(name, tuple(samples), source, licence, trainable)


def _vision_track(video: Path) -> list[GazeSample]:
    from helpcue.scoring.stages import run_vision, video_frames, vision_config
    from helpcue.vision.pipeline import FaceGazePipeline

    pipeline = FaceGazePipeline(vision_config((None, None, None, None), None))
    samples, _bad = run_vision(video_frames(video, 0.0), lambda f, t: pipeline.process(f, t).to_sample(), {})
    return [s for s in samples if s is not None]


# ----------------------------------------------------------------------------- audio
def _espeak(text: str, voice: str, rate_wpm: int, folder: Path) -> np.ndarray:
    """espeak-ng's rendering at 16 kHz, float32 in [-1, 1]."""
    from helpcue.audio.pcm import pcm16_to_float, resample

    wav = folder / "tts.wav"
    subprocess.run(["espeak-ng", "-v", voice, "-s", str(rate_wpm), "-w", str(wav), text], check=True,
                   capture_output=True)
    with wave.open(str(wav)) as w:
        rate, data = w.getframerate(), w.readframes(w.getnframes())
    x: np.ndarray = resample(pcm16_to_float(data), rate)
    nz = np.flatnonzero(np.abs(x) > 1e-3)  # espeak pads with silence; keep the speech
    return x[nz[0]:nz[-1] + 1] if nz.size else x


def _write_wav(path: Path, x: np.ndarray) -> None:
    pcm = (np.clip(x, -1.0, 1.0) * 32767.0).round().astype("<i2")
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(_RATE_HZ)
        w.writeframes(pcm.tobytes())


def transcribe_like_the_server(wav: Path) -> list[Utterance]:
    """The utterances the server would hear in ``wav``: its audio in 0.1 s chunks through
    the server's own speech stage (voice activity, then speech recognition with the
    default bundle's task vocabulary), as ``helpcue score`` feeds a recording's audio."""
    from helpcue.perception import AudioStage, PerceptionOptions
    from helpcue.scoring.stages import audio_chunks, run_speech

    from helpcue_export.task_vocabulary import load_task_vocabulary

    chunks = audio_chunks(wav, 0.1)
    speech = run_speech(chunks, AudioStage(PerceptionOptions(), load_task_vocabulary()), finish=True)
    out = [u for per in speech.per_chunk for u in per] + list(speech.final)
    return sorted(out, key=lambda u: u.end_s)


# ----------------------------------------------------------------------------- sessions
def track_period_s(track: GazeTrack) -> float:
    """How long one pass of ``track`` lasts when it is tiled end to end."""
    t0, t1 = track.samples[0].t_s, track.samples[-1].t_s
    return (t1 - t0) + (t1 - t0) / max(1, len(track.samples) - 1)


def tiled_gaze(track: GazeTrack, duration_s: float, phase_s: float) -> list[GazeSample]:
    """``track`` repeated end to end over ``duration_s``, starting ``phase_s`` into it
    (values untouched, times shifted)."""
    src = track.samples
    t0 = src[0].t_s
    period, phase = track_period_s(track), phase_s
    out: list[GazeSample] = []
    k = 0
    while True:
        base = k * period - phase
        for g in src:
            t = base + (g.t_s - t0)
            if t < 0.0:
                continue
            if t > duration_s:
                return out
            out.append(GazeSample(t_s=round(t, 6), gaze_angle_x=g.gaze_angle_x, gaze_angle_y=g.gaze_angle_y,
                                  pose_rx=g.pose_rx, pose_ry=g.pose_ry, pose_rz=g.pose_rz, confidence=g.confidence,
                                  face=g.face))
        k += 1


@dataclass(frozen=True)
class SessionSpec:
    """What a session is before it is rendered: its name, gaze track, split, scenario,
    seed, and the length, espeak-ng voice and rate the seed gives it
    (:func:`session_specs`)."""

    name: str
    track: str
    split: str
    scenario: str
    seed: int
    duration_s: float
    voice: str
    rate_wpm: int

    def rng(self) -> np.random.Generator:
        """The session's generator, past the draws of its length, voice and rate: the
        script, the noise floor and the gaze phase come from it, in that order."""
        rng = np.random.default_rng(self.seed)
        _session_draws(rng)
        return rng


def _session_draws(rng: np.random.Generator) -> tuple[float, str, int]:
    duration = float(rng.uniform(*SESSION_S))
    voice = VOICES[int(rng.integers(len(VOICES)))]
    rate = int(rng.integers(RATE_WPM[0], RATE_WPM[1] + 1))
    return duration, voice, rate


def session_specs(*, split: str, tracks: Sequence[str], per_track: int, seed: int) -> list[SessionSpec]:
    """The sessions of a set (the arguments of :func:`build_sessions`): ``per_track`` per
    track, scenarios in turn (:data:`PLANS`), each with its own seed, so its own length,
    voice and rate."""
    out: list[SessionSpec] = []
    for ti, tname in enumerate(tracks):
        for k in range(per_track):
            plan = PLANS[k % len(PLANS)]
            s = seed * 1000 + ti * 100 + k
            duration, voice, rate = _session_draws(np.random.default_rng(s))
            out.append(SessionSpec(f"{split}-{tname}-{k:02d}-{plan}", tname, split, plan, s, duration, voice, rate))
    return out


def _one_session(spec: SessionSpec, track: GazeTrack, out: Path, pools: Pools, tmp: Path) -> Path:
    rng = spec.rng()
    duration = spec.duration_s
    clips: dict[str, np.ndarray] = {}

    def say_s(text: str) -> float:
        if text not in clips:
            clips[text] = _espeak(text, spec.voice, spec.rate_wpm, tmp)
        return len(clips[text]) / _RATE_HZ

    said = plan_script(spec.scenario, duration, pools, say_s, rng)
    audio = rng.normal(0.0, 10 ** (-50 / 20), int(duration * _RATE_HZ)).astype(np.float32)
    for s in said:
        x = clips[s.text]
        i0 = int(s.start_s * _RATE_HZ)
        audio[i0:i0 + len(x)] += 0.7 * x
    folder = out / spec.name
    folder.mkdir(parents=True, exist_ok=True)
    _write_wav(folder / "speech.wav", audio)
    phase = float(rng.uniform(0.0, track_period_s(track)))
    write_openface_csv(tiled_gaze(track, duration, phase), folder / "gaze.csv")
    heard = transcribe_like_the_server(folder / "speech.wav")
    write_transcript_csv(heard, folder / "transcript.csv")
    write_labels_csv(labels_of(said, duration), folder / "labels.csv")
    with (folder / "script.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(("start_s", "end_s", "text", "label", "role"))
        w.writerows((s.start_s, s.end_s, s.text, s.label, s.role) for s in said)
    meta = {
        "name": spec.name, "duration_s": duration,
        "metadata": {"synthetic_speech": True, "real_gaze": True, "gaze_track": track.name,
                     "gaze_source": track.source, "gaze_licence": track.licence, "plan": spec.scenario,
                     "scenario": spec.scenario, "split": spec.split, "voice": spec.voice, "rate_wpm": spec.rate_wpm,
                     "seed": spec.seed, "transcript": "asr (speech.wav)", "gaze_phase_s": phase,
                     "need_horizon_s": NEED_HORIZON_S},
    }
    (folder / "recording.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return folder


def build_sessions(out: Path, *, split: str, tracks: Sequence[str], per_track: int, seed: int) -> list[Path]:
    """Write the sessions of :func:`session_specs` under ``out``; returns their folders.
    Tracks that are not on this machine are skipped (logged)."""
    pools = utterance_pools(split)
    folders: list[Path] = []
    loaded: dict[str, GazeTrack | None] = {}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for spec in session_specs(split=split, tracks=tracks, per_track=per_track, seed=seed):
            if spec.track not in loaded:
                track = loaded[spec.track] = load_track(spec.track)
                if track is None:
                    logger.warning("gaze track %s is not on this machine: skipped", spec.track)
                elif split == "train" and not track.trainable:
                    raise ValueError(f"track {spec.track} is for evaluation only ({track.licence})")
            track = loaded[spec.track]
            if track is not None:
                folders.append(_one_session(spec, track, out, pools, tmp))
                logger.info("rendered %s (%s, %d wpm)", spec.name, spec.voice, spec.rate_wpm)
    return folders


def describe(folders: Sequence[Path]) -> dict[str, Any]:
    """Counts of a set of sessions, for reports."""
    metas = [json.loads((f / "recording.json").read_text())["metadata"] for f in folders]
    scenarios = [scenario_of(m) for m in metas]
    return {"sessions": len(folders), "tracks": sorted({m["gaze_track"] for m in metas}),
            "plans": sorted(set(scenarios)), "voices": sorted({m["voice"] for m in metas}),
            "scenarios": {k: scenarios.count(k) for k in sorted(set(scenarios))},
            "rates_wpm": sorted({int(m["rate_wpm"]) for m in metas})}
