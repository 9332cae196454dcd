"""Recording folders: a folder of CSV files plus a JSON sidecar.

A recording folder (documented for users in ``docs/recordings.md``) holds::

    recording.json     {"name": ..., "duration_s": ..., "face_id": ..., "gaze_fps": ..., "center": ...,
                        "metadata": {...}}                                                  (optional)
    gaze.csv           OpenFace 1.x/2.x CSV (any OpenFace output, image sequences too)      (required)
    transcript.csv     start_s,end_s,text        what the user said                         (optional)
    speech.wav         the user's audio, for VAD + ASR (helpcue.recordings.folder_audio)   (optional)
    robot_speech.csv   start_s,end_s             when the robot spoke                       (optional)
    labels.csv         start_s,end_s,level       need level per span (helpcue.recordings.labels) (optional)

Every problem with a file is an :class:`~helpcue.errors.InputError` whose ``field`` is
``"FILE:LINE:COLUMN"``, so a user sees exactly which cell to fix.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from helpcue.calibration import CenterSetting
from helpcue.errors import InputError
from helpcue.inputs import MAX_TIME_S, GazeSample, RobotSpeech, Utterance
from helpcue.openface import FrameTiming, read_openface_csv, write_openface_csv
from helpcue.recordings.labels import LabelSpan, read_labels_csv, write_labels_csv
from helpcue.recordings.tables import read_table, shown, span, write_rows

__all__ = [
    "GAZE_FILE",
    "LABELS_FILE",
    "META_FILE",
    "ROBOT_SPEECH_FILE",
    "TRANSCRIPT_FILE",
    "Recording",
    "read_recording_dir",
    "read_recording_meta",
    "read_robot_speech_csv",
    "read_transcript_csv",
    "write_recording_dir",
    "write_robot_speech_csv",
    "write_transcript_csv",
]

GAZE_FILE = "gaze.csv"
TRANSCRIPT_FILE = "transcript.csv"
ROBOT_SPEECH_FILE = "robot_speech.csv"
LABELS_FILE = "labels.csv"
META_FILE = "recording.json"


@dataclass(frozen=True)
class Recording:
    """One recorded (or simulated) session: every input with its originating time, and labels.

    ``gaze`` is sorted by ``t_s``, ``utterances`` by ``end_s``, ``robot_speech`` by
    ``start_s``, ``labels`` by ``start_s`` without overlaps (empty when unlabelled).
    ``metadata`` is free JSON-compatible information (e.g. a simulator's parameters).
    ``center`` says how the session's Center is set (default: the bundle's, i.e. found
    automatically).
    """

    name: str
    gaze: tuple[GazeSample, ...]
    utterances: tuple[Utterance, ...]
    robot_speech: tuple[RobotSpeech, ...]
    labels: tuple[LabelSpan, ...]
    duration_s: float
    metadata: Mapping[str, Any] = field(default_factory=dict)
    center: CenterSetting = field(default_factory=CenterSetting)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError("expected a non-empty name", field="recording.name")
        d = self.duration_s
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 <= d <= MAX_TIME_S:
            raise InputError(
                f"expected seconds in [0, {MAX_TIME_S:.0f}], got {shown(d)}", field="recording.duration_s"
            )
        _check_sorted([g.t_s for g in self.gaze], "recording.gaze", "t_s")
        _check_sorted([u.end_s for u in self.utterances], "recording.utterances", "end_s")
        _check_sorted([r.start_s for r in self.robot_speech], "recording.robot_speech", "start_s")
        for i in range(1, len(self.labels)):
            if self.labels[i].start_s < self.labels[i - 1].end_s:
                raise InputError(
                    f"label span {i} starts at {self.labels[i].start_s} before span {i - 1} ends "
                    f"at {self.labels[i - 1].end_s}",
                    field=f"recording.labels[{i}].start_s",
                )


def _check_sorted(values: Sequence[float], what: str, key: str) -> None:
    for i in range(1, len(values)):
        if values[i] < values[i - 1]:
            raise InputError(f"expected sorted by {key}, item {i} is earlier than item {i - 1}", field=f"{what}[{i}]")


def read_transcript_csv(path: Path) -> tuple[Utterance, ...]:
    """Read ``start_s,end_s,text`` rows (text CSV-quoted when it holds commas); sorted by end."""
    name, rows = read_table(path, ("start_s", "end_s", "text"))
    out: list[Utterance] = []
    for lineno, row in rows:
        where = f"{name}:{lineno}"
        start, end = span(row, where)
        try:
            out.append(Utterance(start, end, row["text"].strip()))
        except InputError as exc:
            raise InputError(exc.detail, field=f"{where}:text") from None
    out.sort(key=lambda u: (u.end_s, u.start_s))
    return tuple(out)


def write_transcript_csv(utterances: Iterable[Utterance], path: Path) -> None:
    """Write ``start_s,end_s,text`` rows."""
    write_rows(path, ("start_s", "end_s", "text"), ((repr(u.start_s), repr(u.end_s), u.text) for u in utterances))


def read_robot_speech_csv(path: Path) -> tuple[RobotSpeech, ...]:
    """Read ``start_s,end_s`` rows (extra columns such as ``text`` are ignored); sorted by start."""
    name, rows = read_table(path, ("start_s", "end_s"))
    out = [RobotSpeech(*span(row, f"{name}:{lineno}")) for lineno, row in rows]
    out.sort(key=lambda r: (r.start_s, r.end_s))
    return tuple(out)


def write_robot_speech_csv(speech: Iterable[RobotSpeech], path: Path) -> None:
    """Write ``start_s,end_s`` rows."""
    write_rows(path, ("start_s", "end_s"), ((repr(r.start_s), repr(r.end_s)) for r in speech))


# ---------------------------------------------------------------------------- folders


def read_recording_meta(folder: Path) -> dict[str, Any]:
    """A folder's ``recording.json`` as a dict (``{}`` when there is none)."""
    meta_path = folder / META_FILE
    if not meta_path.exists():
        return {}
    try:
        loaded = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read JSON: {exc}", field=str(meta_path)) from None
    if not isinstance(loaded, dict):
        raise InputError("expected a JSON object", field=str(meta_path))
    return loaded


def _gaze_timing(meta: Mapping[str, Any], meta_path: Path, default: FrameTiming | None) -> FrameTiming | None:
    """``recording.json``'s ``gaze_fps`` / ``gaze_time_column``, else ``default``."""
    if "gaze_fps" not in meta and "gaze_time_column" not in meta:
        return default
    try:
        return FrameTiming(fps=meta.get("gaze_fps"), time_column=meta.get("gaze_time_column"))
    except InputError as exc:
        raise InputError(exc.detail, field=f"{meta_path}:gaze_{exc.field}") from None


def read_recording_dir(path: Path, *, timing: FrameTiming | None = None) -> Recording:
    """Read a recording folder (see the module docstring and ``docs/recordings.md``).

    Without ``recording.json`` (or without its keys) the name is the folder's name and
    the duration is the latest time found in any file. ``timing`` times a ``gaze.csv``
    without timestamps when ``recording.json`` has no ``gaze_fps`` / ``gaze_time_column``.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise InputError("expected a recording folder", field=str(folder))
    meta_path = folder / META_FILE
    meta = read_recording_meta(folder)
    face_id = meta.get("face_id")
    if face_id is not None and (isinstance(face_id, bool) or not isinstance(face_id, int)):
        raise InputError(f"expected an integer, got {face_id!r}", field=f"{meta_path}:face_id")
    gaze = read_openface_csv(folder / GAZE_FILE, face_id=face_id, timing=_gaze_timing(meta, meta_path, timing))
    utterances = read_transcript_csv(folder / TRANSCRIPT_FILE) if (folder / TRANSCRIPT_FILE).exists() else ()
    robot = read_robot_speech_csv(folder / ROBOT_SPEECH_FILE) if (folder / ROBOT_SPEECH_FILE).exists() else ()
    labels = read_labels_csv(folder / LABELS_FILE) if (folder / LABELS_FILE).exists() else ()
    name = meta.get("name", folder.name)
    if not isinstance(name, str) or not name:
        raise InputError(f"expected a non-empty string, got {name!r}", field=f"{meta_path}:name")
    duration = meta.get("duration_s")
    if duration is None:
        ends = [gaze[-1].t_s if gaze else 0.0]
        ends += [u.end_s for u in utterances[-1:]] + [r.end_s for r in robot] + [s.end_s for s in labels[-1:]]
        duration = max(ends)
    elif isinstance(duration, bool) or not isinstance(duration, (int, float)):
        raise InputError(f"expected a number of seconds, got {duration!r}", field=f"{meta_path}:duration_s")
    extra = meta.get("metadata", {})
    if not isinstance(extra, dict):
        raise InputError(f"expected a JSON object, got {extra!r}", field=f"{meta_path}:metadata")
    center = _center_of(meta.get("center"), f"{meta_path}:center")
    try:
        return Recording(name, gaze, utterances, robot, labels, float(duration), extra, center)
    except InputError as exc:
        raise InputError(exc.detail, field=f"{folder}:{exc.field}") from None


def _center_of(value: Any, where: str) -> CenterSetting:
    """``recording.json``'s ``center``: absent/null (the bundle's), ``"auto"``, or
    ``[x_rad, y_rad]`` (fixed, in gaze angles)."""
    if value is None:
        return CenterSetting()
    if isinstance(value, str):
        return CenterSetting.parse(value, where) if value.strip().lower() == "auto" else _bad_center(value, where)
    if isinstance(value, list) and len(value) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        return CenterSetting.parse(f"{value[0]},{value[1]}", where)
    return _bad_center(value, where)


def _bad_center(value: Any, where: str) -> CenterSetting:
    raise InputError(f'expected "auto" or [x_rad, y_rad], got {value!r}', field=where)


def write_recording_dir(rec: Recording, path: Path) -> None:
    """Write ``rec`` as a recording folder (created if needed; our files are overwritten).

    ``transcript.csv`` and ``robot_speech.csv`` are always written (possibly header
    only); ``labels.csv`` only when the recording has labels.
    """
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {"name": rec.name, "duration_s": rec.duration_s, "metadata": dict(rec.metadata)}
    if rec.center.mode is not None:
        meta["center"] = "auto" if rec.center.mode == "auto" else [rec.center.x_rad, rec.center.y_rad]
    (folder / META_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    write_openface_csv(rec.gaze, folder / GAZE_FILE)
    write_transcript_csv(rec.utterances, folder / TRANSCRIPT_FILE)
    write_robot_speech_csv(rec.robot_speech, folder / ROBOT_SPEECH_FILE)
    if rec.labels:
        write_labels_csv(rec.labels, folder / LABELS_FILE)
    elif (folder / LABELS_FILE).exists():
        (folder / LABELS_FILE).unlink()
