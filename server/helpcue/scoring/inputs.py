"""What a recording to score is, and how ``helpcue score`` arguments name one.

A recording is one of:

* a **video** file with its own audio track, or with a separate audio file (wav, flac, ...);
  frames go through the vision stage, audio through VAD + speech recognition;
* an **OpenFace CSV** (1.x or 2.x) with an audio file, or with a transcript CSV
  ``start_s,end_s,text`` (and optionally a robot-speech CSV ``start_s,end_s``);
* an **MCAP session recording** written by the server (:mod:`helpcue.recordings.mcap`),
  replayed in the order its inputs arrived;
* a **recording folder** (``docs/recordings.md``: ``gaze.csv``, ``transcript.csv``,
  ``speech.wav``, ...);
* a **ROS bag** (``run.bag``, ROS 1; or a ROS 2 bag folder, the one with
  ``metadata.yaml``): an image topic through the vision stage, an audio topic through
  VAD + speech recognition (:mod:`helpcue.rosbag`); a separate audio file or transcript
  replaces the bag's audio;
* an **audio file** alone (``talk.wav``): speech only, as a robot without a camera sends.

On the command line one recording is one argument: a single path, or several paths joined
with ``+`` (``clip.mp4+speech.wav``, ``p07.csv+p07_transcript.csv+p07_labels.csv``). The
role of each CSV is read from its header (OpenFace, transcript, robot speech or labels);
a path that exists as typed is never split, so file names may contain ``+``.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from helpcue.calibration import CenterSetting
from helpcue.errors import InputError
from helpcue.openface import looks_like_openface

__all__ = ["AUDIO_SUFFIXES", "MAX_NAME_CHARS", "VIDEO_SUFFIXES", "ScoreInput", "argument_name", "check_name",
           "csv_role", "parse_input", "resolve_inputs"]

VIDEO_SUFFIXES = frozenset({".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg"})
AUDIO_SUFFIXES = frozenset({".wav", ".wave", ".flac", ".mp3", ".ogg", ".opus", ".m4a", ".aac"})
#: Longest recording name (it names the recording's output folder).
MAX_NAME_CHARS = 100
#: What a recording is scored from, by :attr:`ScoreInput.kind`.
_SOURCES = ("video", "openface", "mcap", "folder", "rosbag")


@dataclass(frozen=True, kw_only=True, slots=True)
class ScoreInput:
    """One recording to score (see module docstring); paths that are ``None`` are absent.

    Exactly one of ``video``, ``openface``, ``mcap``, ``folder`` and ``rosbag`` is set, or
    none and ``audio`` (an audio file alone). ``audio`` may be the video file itself (its
    sound track). ``labels`` is a ``start_s,end_s,level`` CSV to score against. ``notes`` are warnings about the
    arguments (e.g. no labels found for it) that go into the recording's summary.
    """

    name: str
    video: Path | None = None
    audio: Path | None = None
    openface: Path | None = None
    transcript: Path | None = None
    robot_speech: Path | None = None
    mcap: Path | None = None
    folder: Path | None = None
    rosbag: Path | None = None
    labels: Path | None = None
    notes: tuple[str, ...] = ()
    #: How the session's Center is set (``--center``); None: the recording folder's
    #: ``recording.json``, else the bundle's (found automatically).
    center: CenterSetting | None = None

    def __post_init__(self) -> None:
        if not self.name:
            raise InputError("expected a non-empty name", field="input.name")
        sources = [f for f in _SOURCES if getattr(self, f) is not None]
        if len(sources) > 1 or (not sources and self.audio is None):
            raise InputError(
                "expected exactly one of a video, an OpenFace CSV, an MCAP recording, a recording folder, a ROS bag "
                f"or an audio file alone, got {', '.join(sources) or 'none'}",
                field="input",
            )
        if self.audio is not None and self.transcript is not None:
            raise InputError("give an audio file or a transcript, not both", field="input")
        if (self.mcap or self.folder) and (self.audio or self.transcript or self.robot_speech):
            raise InputError(
                "an MCAP recording or a recording folder carries its own speech; give no audio or transcript",
                field="input",
            )

    @property
    def kind(self) -> str:
        """``"video"``, ``"openface"``, ``"mcap"``, ``"folder"``, ``"rosbag"`` or ``"audio"`` (audio alone)."""
        return next((f for f in _SOURCES if getattr(self, f) is not None), "audio")

    def paths(self) -> dict[str, str]:
        """The paths given, by role (for summaries)."""
        return {f.name: str(v) for f in fields(self) if isinstance(v := getattr(self, f.name), Path)}


def check_name(name: str, field_name: str) -> str:
    """``name`` if it can name a recording (and its output folder), else :class:`InputError`."""
    if not isinstance(name, str) or not name.strip():
        raise InputError("expected a non-empty name", field=field_name)
    if len(name) > MAX_NAME_CHARS:
        raise InputError(f"expected at most {MAX_NAME_CHARS} characters, got {len(name)}", field=field_name)
    if name in (".", "..") or any(c in name for c in "/\\\0") or name != name.strip():
        raise InputError(f"expected a folder name (no /, \\, surrounding spaces, . or ..), got {name!r}",
                         field=field_name)
    return name


def csv_role(path: Path) -> str:
    """``"openface"``, ``"transcript"``, ``"labels"`` or ``"robot_speech"`` from a CSV's header."""
    try:
        with Path(path).open(encoding="utf-8-sig", newline="") as f:
            header = next(csv.reader(f), None)
    except FileNotFoundError:
        raise InputError("no such file", field=str(path)) from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"cannot read CSV: {exc}", field=str(path)) from None
    cols = {h.strip() for h in header or ()}
    if {"timestamp", "confidence", "success"} <= cols:
        return "openface"
    if {"start_s", "end_s", "text"} <= cols:
        return "transcript"
    if {"start_s", "end_s", "level"} <= cols:
        return "labels"
    if {"start_s", "end_s"} <= cols:
        return "robot_speech"
    if looks_like_openface(cols):  # the reader names the missing column
        return "openface"
    raise InputError(
        "not an OpenFace, transcript (start_s,end_s,text), labels (start_s,end_s,level) or robot speech "
        f"(start_s,end_s) CSV; header: {','.join(sorted(cols))}",
        field=f"{path}:1",
    )


def _role(path: Path) -> str:
    if path.is_dir():
        return "rosbag" if (path / "metadata.yaml").is_file() else "folder"  # a ROS 2 bag is a folder
    if not path.is_file():
        raise InputError("no such file or folder", field=str(path))
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        return "rosbag" if _mcap_profile(path) in ("ros1", "ros2") else "mcap"  # a ROS 2 bag's own file
    if suffix == ".bag":
        return "rosbag"
    if suffix in VIDEO_SUFFIXES:
        return "video"
    if suffix in AUDIO_SUFFIXES:
        return "audio"
    if suffix in (".csv", ".tsv", ".txt"):
        return csv_role(path)
    raise InputError(
        f"unknown kind of file {suffix or '(no suffix)'}: expected a video, audio, CSV, .mcap, .bag or a folder",
        field=str(path),
    )


def _mcap_profile(path: Path) -> str:
    """The ``profile`` of an MCAP file's header record (``ros2`` for a ROS 2 bag; ``""`` when
    unset or unreadable): magic, opcode 0x01, u64 length, u32 string length, string."""
    try:
        with path.open("rb") as f:
            head = f.read(8 + 1 + 8 + 4 + 16)
    except OSError:
        return ""
    if len(head) < 21 or head[:5] != b"\x89MCAP" or head[8] != 0x01:
        return ""
    n = int.from_bytes(head[17:21], "little")
    return head[21:21 + n].decode("ascii", "replace") if n <= 16 else ""


def _split(text: str) -> list[str]:
    return [text] if Path(text).exists() or "+" not in text else text.split("+")


def argument_name(text: str) -> str:
    """The recording name an argument would get, even when it cannot be parsed (for
    reporting a bad argument under the same kind of name as the good ones): the stem
    of its video, OpenFace-like CSV, .mcap, .bag or folder part, else of its first part."""
    parts = [p for p in _split(text) if p] or [text or "input"]
    for part in parts:
        p = Path(part)
        if p.is_dir() or p.suffix.lower() in VIDEO_SUFFIXES | {".mcap", ".bag"}:
            return p.name if p.is_dir() else p.stem
    return Path(parts[0]).stem or parts[0]


def parse_input(text: str) -> ScoreInput:
    """One command-line argument as a :class:`ScoreInput` (see module docstring)."""
    if not text:
        raise InputError("empty input argument", field="input")
    parts = _split(text)
    found: dict[str, Any] = {}  # role -> Path (Any: ScoreInput(**found) also has notes)
    for part in parts:
        p = Path(part)
        role = _role(p)
        if role in found:
            raise InputError(f"two {role} files in one input: {found[role]} and {p}", field=text)
        found[role] = p
    primary = next((found[r] for r in (*_SOURCES, "audio") if r in found), None)
    if primary is None:
        raise InputError("expected a video, an OpenFace CSV, an .mcap recording, a recording folder, a ROS bag or "
                         "an audio file", field=text)
    name = primary.name if primary.is_dir() else primary.stem
    spec = ScoreInput(name=name, **found)
    if spec.video is not None and spec.audio is None and spec.transcript is None:
        spec = replace(spec, audio=spec.video)  # the video's own sound track
    return spec


def resolve_inputs(
    texts: Sequence[str], labels: Sequence[Path] = (), names: Sequence[str] = ()
) -> tuple[list[ScoreInput], list[tuple[str, InputError]]]:
    """Parse every argument; give each recording a unique name and its labels.

    ``names``: none (each recording is named after its video, OpenFace CSV, .mcap, bag,
    folder or audio file; a repeated name gets ``-2``, ``-3``, ... in argument order), or
    one per argument, in order, all different. ``labels``: none; one CSV for a single
    recording; one CSV per argument (in order); or one folder holding ``<name>.csv`` per
    recording. Labels inside a ``+`` group or a recording folder's ``labels.csv`` are used
    when no ``labels`` are given for it.

    Returns the recordings and ``(argument, error)`` for each argument that does not
    name one (the others are still scored). A ``labels`` or ``names`` list that does not
    fit the arguments is an :class:`InputError` for the whole call.
    """
    if names:
        if len(names) != len(texts):
            raise InputError(f"got {len(names)} --name for {len(texts)} recordings: give one per recording, in order",
                             field="--name")
        for given in names:
            check_name(given, "--name")
        twice = sorted({g for g in names if list(names).count(g) > 1})
        if twice:
            raise InputError(f"the same name for two recordings: {', '.join(twice)}", field="--name")
    if labels and not (len(labels) == 1 and labels[0].is_dir()):
        if len(labels) != len(texts):
            raise InputError(
                f"got {len(labels)} --labels for {len(texts)} recordings: give one per recording (in order), "
                "or one folder of <name>.csv",
                field="--labels",
            )
        for lab in labels:
            if not lab.is_file():
                raise InputError("no such file", field=str(lab))
    specs: list[ScoreInput] = []
    failures: list[tuple[str, InputError]] = []
    seen: dict[str, int] = {}
    for i, text in enumerate(texts):
        try:
            s = parse_input(text)
        except InputError as exc:
            failures.append((text, exc))
            continue
        if names:
            s = replace(s, name=names[i])
        n = seen.get(s.name, 0)
        seen[s.name] = n + 1
        if n and not names:
            s = replace(s, name=f"{s.name}-{n + 1}")
        if labels and labels[0].is_dir():
            lab = labels[0] / f"{s.name}.csv"
            if lab.is_file():
                s = replace(s, labels=lab)
            elif s.labels is None and not (s.folder is not None and (s.folder / "labels.csv").is_file()):
                s = replace(s, notes=(*s.notes, f"no labels: {lab} does not exist; scored unlabelled"))
        elif labels:
            s = replace(s, labels=labels[i])
        specs.append(s)
    return specs, failures
