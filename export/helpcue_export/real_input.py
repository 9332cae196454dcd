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
  (``data/text/utterances.csv``; the ``train`` split for training sessions, ``heldout``
  for evaluation) spoken by espeak-ng with a seeded voice and rate per session, over a
  faint seeded noise floor;
* ``transcript.csv`` — what the server hears: ``speech.wav`` through the server's own
  voice-activity detection and speech recognition, with the default bundle's task
  vocabulary (``data/text/task_vocabulary.txt``; :func:`transcribe_like_the_server`);
* ``script.csv`` — what was said, when, and its label (for reference);
* ``labels.csv`` — a help request (label 1) means *needs help* (level 3) from its start
  until the next utterance starts or :data:`NEED_HORIZON_S` after it ends, whichever is
  first; everything else is ``flow``;
* ``recording.json`` — name, duration and how the session was made (``metadata``).

Session plans (:data:`PLANS`, seeded): ``mixed`` (help and calm talk interleaved),
``calm_then_help``, ``help_then_calm``, ``silent_stretches`` (long quiet gaps) and
``never_speaks`` (no speech at all). Rendering is deterministic given the seed, the
versions of espeak-ng and the speech recogniser, and the CPU's kernels; so each set is
rendered once and frozen as data (:mod:`helpcue_export.real_input_data`), and builds and
evaluations read the frozen sets (:func:`cached_sessions`), the same on every machine.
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
from helpcue.recordings.labels import LabelSpan, write_labels_csv

from helpcue_export.shared_data import shared_data_dir

__all__ = [
    "NEED_HORIZON_S",
    "PLANS",
    "TRACKS",
    "GazeTrack",
    "build_sessions",
    "load_track",
    "shared_dir",
    "transcribe_like_the_server",
]

logger = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
#: How long (s) after a help request ends it still counts as a need, unless the user speaks again.
NEED_HORIZON_S = 20.0
PLANS = ("mixed", "calm_then_help", "help_then_calm", "silent_stretches", "never_speaks")
_VOICES = ("en-us", "en-gb", "en-gb-x-rp", "en-us+f3", "en-gb+f2", "en-us+m3", "en-gb-scotland", "en-029")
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


# ----------------------------------------------------------------------------- plans
@dataclass(frozen=True)
class _Said:
    start_s: float
    end_s: float
    text: str
    label: int


def _utterance_pool(split: str) -> tuple[list[str], list[str]]:
    with (REPO / "data" / "text" / "utterances.csv").open(newline="", encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if r["split"] == split]
    help_ = sorted({r["text"] for r in rows if r["label"] == "1" and 2 <= len(r["text"].split()) <= 18})
    calm = sorted({r["text"] for r in rows if r["label"] == "0" and len(r["text"].split()) <= 18})
    return help_, calm


def _plan(kind: str, duration_s: float, rng: np.random.Generator) -> list[tuple[float, int]]:
    """(time the utterance starts, label) pairs of one session."""
    if kind == "never_speaks":
        return []
    out: list[tuple[float, int]] = []
    t = float(rng.uniform(3.0, 15.0))
    while t < duration_s - 10.0:
        frac = t / duration_s
        if kind == "calm_then_help":
            p_help = 0.1 if frac < 0.5 else 0.6
        elif kind == "help_then_calm":
            p_help = 0.6 if frac < 0.5 else 0.1
        else:
            p_help = 0.4
        out.append((t, int(rng.random() < p_help)))
        gap = float(rng.exponential(14.0)) + 4.0
        if kind == "silent_stretches" and rng.random() < 0.35:
            gap += float(rng.uniform(60.0, 120.0))
        t += gap
    return out


def _labels(said: Sequence[_Said], duration_s: float) -> tuple[LabelSpan, ...]:
    spans: list[LabelSpan] = []
    t = 0.0
    for i, s in enumerate(said):
        if s.label != 1:
            continue
        nxt = said[i + 1].start_s if i + 1 < len(said) else duration_s
        end = min(nxt, s.end_s + NEED_HORIZON_S, duration_s)
        if s.start_s > t:
            spans.append(LabelSpan(t, s.start_s, "flow"))
        spans.append(LabelSpan(s.start_s, end, "3"))
        t = end
    if t < duration_s:
        spans.append(LabelSpan(t, duration_s, "flow"))
    return tuple(spans)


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


def _one_session(name: str, track: GazeTrack, split: str, plan: str, seed: int, out: Path,
                 pools: tuple[list[str], list[str]], tmp: Path) -> Path:
    rng = np.random.default_rng(seed)
    duration = float(rng.uniform(150.0, 300.0))
    voice = _VOICES[int(rng.integers(len(_VOICES)))]
    rate = int(rng.integers(135, 186))
    help_, calm = pools
    audio = rng.normal(0.0, 10 ** (-50 / 20), int(duration * _RATE_HZ)).astype(np.float32)
    said: list[_Said] = []
    for start, label in _plan(plan, duration, rng):
        if said and start < said[-1].end_s + 1.5:
            start = said[-1].end_s + 1.5
        pool = help_ if label else calm
        text = pool[int(rng.integers(len(pool)))]
        x = _espeak(text, voice, rate, tmp)
        i0 = int(start * _RATE_HZ)
        if i0 + len(x) >= len(audio) - _RATE_HZ:
            break
        audio[i0:i0 + len(x)] += 0.7 * x
        said.append(_Said(round(start, 3), round(start + len(x) / _RATE_HZ, 3), text, label))
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    _write_wav(folder / "speech.wav", audio)
    phase = float(rng.uniform(0.0, track_period_s(track)))
    write_openface_csv(tiled_gaze(track, duration, phase), folder / "gaze.csv")
    heard = transcribe_like_the_server(folder / "speech.wav")
    write_transcript_csv(heard, folder / "transcript.csv")
    write_labels_csv(_labels(said, duration), folder / "labels.csv")
    with (folder / "script.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(("start_s", "end_s", "text", "label"))
        w.writerows((s.start_s, s.end_s, s.text, s.label) for s in said)
    meta = {
        "name": name, "duration_s": duration,
        "metadata": {"synthetic_speech": True, "real_gaze": True, "gaze_track": track.name,
                     "gaze_source": track.source, "gaze_licence": track.licence, "plan": plan, "split": split,
                     "voice": voice, "rate_wpm": rate, "seed": seed, "transcript": "asr (speech.wav)",
                     "gaze_phase_s": phase,
                     "need_horizon_s": NEED_HORIZON_S},
    }
    (folder / "recording.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return folder


def build_sessions(out: Path, *, split: str, tracks: Sequence[str], per_track: int, seed: int) -> list[Path]:
    """Write ``per_track`` sessions per available track under ``out`` (plans in turn);
    returns their folders. Tracks that are not on this machine are skipped (logged)."""
    pools = _utterance_pool(split)
    folders: list[Path] = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for ti, tname in enumerate(tracks):
            track = load_track(tname)
            if track is None:
                logger.warning("gaze track %s is not on this machine: skipped", tname)
                continue
            if split == "train" and not track.trainable:
                raise ValueError(f"track {tname} is for evaluation only ({track.licence})")
            for k in range(per_track):
                plan = PLANS[k % len(PLANS)]
                s = seed * 1000 + ti * 100 + k
                folders.append(_one_session(f"{split}-{tname}-{k:02d}-{plan}", track, split, plan, s, out, pools,
                                            tmp))
    return folders


def cached_sessions(cache: Path, *, split: str, tracks: Sequence[str], per_track: int, seed: int) -> list[Path]:
    """The frozen set of these arguments (:func:`helpcue_export.real_input_data.frozen_sessions`)
    as recording folders under ``cache``; :func:`build_sessions` renders a set anew."""
    from helpcue_export.real_input_data import frozen_sessions

    return frozen_sessions(cache, {"split": split, "tracks": tuple(tracks), "per_track": per_track, "seed": seed})


def describe(folders: Sequence[Path]) -> dict[str, Any]:
    """Counts of a set of sessions, for reports."""
    metas = [json.loads((f / "recording.json").read_text())["metadata"] for f in folders]
    return {"sessions": len(folders), "tracks": sorted({m["gaze_track"] for m in metas}),
            "plans": sorted({m["plan"] for m in metas}), "voices": sorted({m["voice"] for m in metas})}
