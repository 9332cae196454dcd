"""The real-input sessions as data: rendered and heard once, then read the same on every machine.

Rendering a real-input session (:func:`helpcue_export.real_input.build_sessions`) speaks
its script with espeak-ng and hears it through the server's own speech recognition, and
the vendored py-feat track is our vision's output on a video. All three depend on the
machine: the espeak-ng release sets the utterances' lengths (and so their times and the
labels), and CTranslate2 and onnxruntime pick their kernels by the CPU's instruction set,
so a transcript or a borderline gaze direction can change from one machine to the next,
and a model trained on them with it. So each set is rendered once and frozen here, in the
recording-folder format (``docs/recordings.md``) without its two large files::

    data/real_input/tracks/pexels_woman.csv       our vision's gaze on the vendored clip (OpenFace CSV)
    data/real_input/<set>/sessions.json           how the set was made (parameters, versions, machine)
    data/real_input/<set>/<session>/recording.json  name, duration, voice, rate, scenario, gaze track, phase
    data/real_input/<set>/<session>/script.csv      what was said, when, its label and role
    data/real_input/<set>/<session>/transcript.csv  what the server's speech stage heard
    data/real_input/<set>/<session>/labels.csv      the need labels that follow from the script

A session's gaze is its real track tiled from the stored phase (the FACSvatar track is
LGPL and lives in ``../shared`` only, so its sessions exist only where that does); the
audio is not kept. Every build and evaluation reads these (:func:`frozen_sessions`);
only a deliberate refresh renders again::

    python -m helpcue_export.real_input_data --refresh           # both sets (minutes: espeak-ng + ASR)

A set is refused (:class:`StaleDataError`) when the parameters it was made with are not
those asked for, or the utterance set, the closers or the task vocabulary it was made
from changed, or it was made by another :data:`GENERATOR_VERSION`.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import platform
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from importlib.metadata import version as dist_version
from pathlib import Path
from typing import Any

from helpcue.errors import BundleError
from helpcue.openface import write_openface_csv

from helpcue_export import real_input

__all__ = ["DATA", "FROZEN_FILES", "GENERATOR_VERSION", "REAL_INPUT", "StaleDataError", "freeze", "freeze_track",
           "frozen_sessions", "frozen_track_path"]

logger = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "data" / "real_input"
#: The files of a session folder that are kept (the gaze is tiled again; the audio is dropped).
FROZEN_FILES = ("recording.json", "script.csv", "transcript.csv", "labels.csv")
#: Raised when what a session is made of changes (scenarios, voices, rates, label rule): a
#: frozen set made by another generator version is refused. 2: the conversation scenarios
#: (:mod:`helpcue_export.scenarios`), twelve voices, rates 125–195 wpm, script.csv's role.
GENERATOR_VERSION = 2
#: Source files whose content a frozen set depends on (besides the generator version).
_DATA_INPUTS = ("data/text/utterances.csv", "data/text/closers.csv", "data/text/task_vocabulary.txt")


#: The real-input sessions of training and evaluation (the arguments of
#: :func:`helpcue_export.real_input.build_sessions` each set is rendered with).
#: Sessions take the scenarios in turn (``helpcue_export.real_input.PLANS``, ten): the
#: training set has 4 of each, the held-out set 3 of each per track (6 where both are).
REAL_INPUT: dict[str, dict[str, Any]] = {
    "train": {"split": "train", "tracks": ("pexels_woman",), "per_track": 40, "seed": 1},
    "heldout": {"split": "heldout", "tracks": ("facsvatar_p0", "pexels_woman"), "per_track": 30, "seed": 2},
}


class StaleDataError(BundleError):
    """A frozen real-input set does not match what is asked for (refresh it)."""


def frozen_track_path(name: str) -> Path:
    return real_input.frozen_track_path(name)


def _inputs_sha256() -> str:
    h = hashlib.sha256()
    for rel in _DATA_INPUTS:
        h.update(rel.encode() + b"\0" + (REPO / rel).read_bytes())
    return h.hexdigest()


def _wanted(params: Mapping[str, Any]) -> dict[str, Any]:
    return {"generator_version": GENERATOR_VERSION, "params": {**params, "tracks": list(params["tracks"])},
            "inputs_sha256": _inputs_sha256()}


def _check(meta: dict[str, Any], want: dict[str, Any], where: Path) -> None:
    for key, value in want.items():
        if meta.get(key) != value:
            raise StaleDataError(
                f"{where}: {key} is {meta.get(key)!r}, expected {value!r}; refresh the frozen real-input sessions "
                "with python -m helpcue_export.real_input_data --refresh", field=f"real_input.{key}")


def frozen_sessions(cache: Path, params: Mapping[str, Any]) -> list[Path]:
    """The frozen set ``params`` (``split``, ``tracks``, ``per_track``, ``seed``: the
    arguments of :func:`helpcue_export.real_input.build_sessions`) as complete recording
    folders under ``cache`` (gaze tiled from each session's track and phase), written on
    first use. Sessions whose track is not on this machine are left out (logged)."""
    split = str(params["split"])
    src = DATA / split
    meta_path = src / "sessions.json"
    if not meta_path.is_file():
        raise StaleDataError(f"no frozen real-input set {split!r} ({meta_path}); make it with "
                             "python -m helpcue_export.real_input_data --refresh", field="real_input")
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    _check(meta, _wanted(params), meta_path)
    h = hashlib.sha256(meta_path.read_bytes())
    for name in meta["sessions"]:
        for f in FROZEN_FILES:
            h.update((src / name / f).read_bytes())
    tracks: dict[str, real_input.GazeTrack | None] = {}
    for tname in params["tracks"]:
        track = tracks[tname] = real_input.load_track(tname)
        if track is None:
            logger.warning("gaze track %s is not on this machine: its real-input sessions are left out", tname)
            continue
        h.update(tname.encode())
        h.update(repr([(g.t_s, g.gaze_angle_x, g.gaze_angle_y) for g in track.samples[:50]]).encode())
        h.update(str(len(track.samples)).encode())
    out = cache / f"{split}-{h.hexdigest()[:16]}"
    done = out / "done.json"
    if done.is_file():
        return [out / n for n in json.loads(done.read_text(encoding="utf-8"))]
    shutil.rmtree(out, ignore_errors=True)
    folders: list[Path] = []
    for name in meta["sessions"]:
        rec = json.loads((src / name / "recording.json").read_text(encoding="utf-8"))
        track = tracks.get(rec["metadata"]["gaze_track"])
        if track is None:
            continue
        folder = out / name
        folder.mkdir(parents=True)
        for f in FROZEN_FILES:
            shutil.copyfile(src / name / f, folder / f)
        gaze = real_input.tiled_gaze(track, float(rec["duration_s"]), float(rec["metadata"]["gaze_phase_s"]))
        write_openface_csv(gaze, folder / "gaze.csv")
        folders.append(folder)
    done.write_text(json.dumps([f.name for f in folders]), encoding="utf-8")
    return folders


def _made_with() -> dict[str, Any]:
    """Versions and machine a set is rendered with (for the record; never compared)."""
    espeak = subprocess.run(["espeak-ng", "--version"], capture_output=True, text=True, check=False).stdout.strip()
    flags = set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    except OSError:
        pass
    isa = [f for f in ("avx2", "avx512f", "avx512_vnni", "avx512_bf16", "avx_vnni", "amx_tile") if f in flags]
    return {"espeak_ng": espeak, "ctranslate2": dist_version("ctranslate2"),
            "faster_whisper": dist_version("faster-whisper"), "onnxruntime": dist_version("onnxruntime"),
            "machine": platform.machine(), "cpu_flags": isa}


def freeze_track(name: str) -> Path:
    """Run the track's source (our vision over its video) again and store the result."""
    track = real_input.load_track(name, frozen=False)
    if track is None:
        raise StaleDataError(f"track {name} is not on this machine", field="real_input.tracks")
    path = frozen_track_path(name)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_openface_csv(track.samples, path)
    logger.info("froze gaze track %s: %d samples -> %s", name, len(track.samples), path)
    return path


def freeze(params: Mapping[str, Any]) -> list[str]:
    """Render the set ``params`` (espeak-ng, the server's speech stage) and store it under
    ``data/real_input/<split>/``, replacing what was there; returns the session names."""
    split = str(params["split"])
    dest = DATA / split
    with tempfile.TemporaryDirectory() as tmp:
        folders = real_input.build_sessions(Path(tmp), split=split, tracks=tuple(params["tracks"]),
                                            per_track=int(params["per_track"]), seed=int(params["seed"]))
        shutil.rmtree(dest, ignore_errors=True)
        for folder in folders:
            (dest / folder.name).mkdir(parents=True)
            for f in FROZEN_FILES:
                shutil.copyfile(folder / f, dest / folder.name / f)
    names = [f.name for f in folders]
    meta = _wanted(params) | {"sessions": names, "made_with": _made_with()}
    (dest / "sessions.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    logger.info("froze %d %s real-input sessions -> %s", len(names), split, dest)
    return names


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m helpcue_export.real_input_data", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--refresh", nargs="*", choices=sorted(REAL_INPUT), metavar="SET",
                    help="render and freeze these sets again (default: all); the vendored vision track too")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.refresh is None:
        ap.print_usage(sys.stderr)
        return 2
    for name, (how, *_rest) in real_input.TRACKS.items():
        if how.startswith("vision:"):
            freeze_track(name)
    for which in args.refresh or sorted(REAL_INPUT):
        freeze(REAL_INPUT[which])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
