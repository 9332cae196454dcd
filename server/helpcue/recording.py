"""Recorded sessions on disk: a folder of CSV files plus a JSON sidecar, and need labels.

A recording folder (documented for users in ``docs/recordings.md``) holds::

    recording.json     {"name": ..., "duration_s": ..., "face_id": ..., "gaze_fps": ..., "center": ...,
                        "metadata": {...}}                                                  (optional)
    gaze.csv           OpenFace 1.x/2.x CSV (any OpenFace output, image sequences too)      (required)
    transcript.csv     start_s,end_s,text        what the user said                         (optional)
    speech.wav         the user's audio, for VAD + ASR (helpcue.folder_audio)              (optional)
    robot_speech.csv   start_s,end_s             when the robot spoke                       (optional)
    labels.csv         start_s,end_s,level       need level per span (Flow, 0, 1, 2, 3)     (optional)

Labels follow the paper: five levels of need, ``flow`` and ``0`` .. ``3``; the binary
target is "needs the robot's help" = level 2 or 3 (:data:`NEED_LEVELS`). Spans are
half-open ``[start_s, end_s)``, must not overlap, and may leave gaps (unlabelled time).

Every problem with a file is an :class:`~helpcue.errors.InputError` whose ``field`` is
``"FILE:LINE:COLUMN"``, so a user sees exactly which cell to fix.
"""

from __future__ import annotations

import bisect
import csv
import itertools
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from helpcue.calibration import CenterSetting
from helpcue.errors import InputError
from helpcue.fusion import LEVEL_NAMES
from helpcue.inputs import MAX_TIME_S, GazeSample, RobotSpeech, Utterance
from helpcue.openface import FrameTiming, read_openface_csv, write_openface_csv

__all__ = [
    "LEVELS",
    "NEED_LEVELS",
    "LabelSpan",
    "Recording",
    "level_at",
    "level_indices_at",
    "levels_at",
    "parse_level",
    "read_labels_csv",
    "read_recording_dir",
    "read_recording_meta",
    "read_robot_speech_csv",
    "read_transcript_csv",
    "write_labels_csv",
    "write_recording_dir",
    "write_robot_speech_csv",
    "write_transcript_csv",
]

#: The paper's five need levels, in increasing need (the fusion model's own list).
LEVELS: tuple[str, ...] = LEVEL_NAMES
#: Levels that count as "needs the robot's help" in the binary target.
NEED_LEVELS: frozenset[str] = frozenset({"2", "3"})

GAZE_FILE = "gaze.csv"
TRANSCRIPT_FILE = "transcript.csv"
ROBOT_SPEECH_FILE = "robot_speech.csv"
LABELS_FILE = "labels.csv"
META_FILE = "recording.json"


def _shown(value: object) -> str:
    """``value`` for an error message; numbers plainly (``0.5``, ``nan``), not as ``np.float64(0.5)``."""
    if isinstance(value, float):  # numpy's float64 is a float too
        return repr(float(value))
    return repr(value)


def parse_level(text: str, field_name: str = "level") -> str:
    """Return the canonical level (``flow``, ``0`` .. ``3``) for ``text`` (``Flow``, ``FLOW``, ``2``...)."""
    v = text.strip().lower() if isinstance(text, str) else text
    if v in LEVELS:
        return str(v)
    raise InputError(f"expected a level in {{Flow, 0, 1, 2, 3}}, got {text!r}", field=field_name)


@dataclass(frozen=True, slots=True)
class LabelSpan:
    """Need level ``level`` over the half-open time span ``[start_s, end_s)``."""

    start_s: float
    end_s: float
    level: str

    def __post_init__(self) -> None:
        for name in ("start_s", "end_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(f"expected a finite number of seconds, got {_shown(v)}", field=f"label.{name}")
            if not 0.0 <= v <= MAX_TIME_S:
                raise InputError(f"expected seconds in [0, {MAX_TIME_S:.0f}], got {_shown(v)}", field=f"label.{name}")
        if self.end_s <= self.start_s:
            raise InputError(
                f"expected end_s > start_s, got start_s={_shown(self.start_s)} end_s={_shown(self.end_s)}",
                field="label.end_s",
            )
        if self.level not in LEVELS:
            raise InputError(f"expected a level in {LEVELS}, got {self.level!r}", field="label.level")

    @property
    def needs_help(self) -> bool:
        """True for levels 2 and 3 (the binary target)."""
        return self.level in NEED_LEVELS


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
                f"expected seconds in [0, {MAX_TIME_S:.0f}], got {_shown(d)}", field="recording.duration_s"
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


# ---------------------------------------------------------------------------- labels


def level_at(labels: Sequence[LabelSpan], t_s: float) -> str | None:
    """The level of the span covering ``t_s`` (spans sorted, non-overlapping), or None."""
    i = bisect.bisect_right([s.start_s for s in labels], t_s) - 1
    if i >= 0 and t_s < labels[i].end_s:
        return labels[i].level
    return None


def level_indices_at(labels: Sequence[LabelSpan], times: npt.ArrayLike) -> npt.NDArray[np.int8]:
    """Index into :data:`LEVELS` of the level at each time, -1 where no span covers it.

    Vectorised (one ``searchsorted``), for scoring many estimates against labels.
    """
    t = np.asarray(times, dtype=np.float64)
    if not labels:
        return np.full(t.shape, -1, dtype=np.int8)
    starts = np.array([s.start_s for s in labels])
    ends = np.array([s.end_s for s in labels])
    codes = np.array([LEVELS.index(s.level) for s in labels], dtype=np.int8)
    i = np.searchsorted(starts, t, side="right") - 1
    ok = (i >= 0) & (t < ends[np.maximum(i, 0)])
    return np.where(ok, codes[np.maximum(i, 0)], np.int8(-1)).astype(np.int8)


def levels_at(labels: Sequence[LabelSpan], times: npt.ArrayLike) -> list[str | None]:
    """The level at each time (None where no span covers it); see :func:`level_indices_at`."""
    return [LEVELS[c] if c >= 0 else None for c in level_indices_at(labels, times).tolist()]


# ---------------------------------------------------------------------------- CSV helpers


def _read_table(path: Path, required: Sequence[str]) -> tuple[str, list[tuple[int, dict[str, str]]]]:
    """Rows of a headed CSV as (line number, {column: value}); checks the required columns."""
    name = str(path)
    try:
        with Path(path).open(encoding="utf-8-sig", newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None:
                raise InputError(f"empty file: expected a header {','.join(required)}", field=f"{name}:1")
            cols = [h.strip() for h in header]
            for c in required:
                if c not in cols:
                    raise InputError(f"missing column {c!r} (header: {','.join(cols)})", field=f"{name}:1:{c}")
            rows: list[tuple[int, dict[str, str]]] = []
            for values in reader:
                if not any(v.strip() for v in values):
                    continue
                lineno = reader.line_num
                if len(values) != len(cols):
                    raise InputError(f"row has {len(values)} values, header has {len(cols)}", field=f"{name}:{lineno}")
                rows.append((lineno, dict(zip(cols, values, strict=True))))
    except FileNotFoundError:
        raise InputError("no such file", field=name) from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"cannot read CSV: {exc}", field=name) from None
    return name, rows


def _seconds(row: Mapping[str, str], col: str, where: str) -> float:
    s = row[col].strip()
    try:
        v = float(s)
    except ValueError:
        raise InputError(f"expected a number of seconds, got {s!r}", field=f"{where}:{col}") from None
    if not math.isfinite(v) or not 0.0 <= v <= MAX_TIME_S:
        raise InputError(f"expected finite seconds in [0, {MAX_TIME_S:.0f}], got {s!r}", field=f"{where}:{col}")
    return v


def _span(row: Mapping[str, str], where: str) -> tuple[float, float]:
    start, end = _seconds(row, "start_s", where), _seconds(row, "end_s", where)
    if end < start:
        raise InputError(f"expected end_s >= start_s, got start_s={start!r} end_s={end!r}", field=f"{where}:end_s")
    return start, end


def _write_rows(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]]) -> None:
    with Path(path).open("w", encoding="utf-8", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)


def read_labels_csv(path: Path) -> tuple[LabelSpan, ...]:
    """Read ``start_s,end_s,level`` rows; sorted by start, checked for overlaps.

    ``level`` accepts ``flow``/``Flow``/``FLOW`` and ``0`` .. ``3``. Extra columns are ignored.
    """
    name, rows = _read_table(path, ("start_s", "end_s", "level"))
    spans: list[tuple[LabelSpan, int]] = []
    for lineno, row in rows:
        where = f"{name}:{lineno}"
        start, end = _span(row, where)
        if end == start:
            raise InputError(f"expected end_s > start_s, got an empty span at {start!r}", field=f"{where}:end_s")
        spans.append((LabelSpan(start, end, parse_level(row["level"], f"{where}:level")), lineno))
    spans.sort(key=lambda p: p[0].start_s)
    for (prev, prev_line), (cur, line) in itertools.pairwise(spans):
        if cur.start_s < prev.end_s:
            raise InputError(
                f"span [{cur.start_s}, {cur.end_s}) overlaps [{prev.start_s}, {prev.end_s}) of line {prev_line}",
                field=f"{name}:{line}:start_s",
            )
    return tuple(s for s, _ in spans)


def write_labels_csv(labels: Iterable[LabelSpan], path: Path) -> None:
    """Write ``start_s,end_s,level`` rows (levels as ``flow``, ``0`` .. ``3``)."""
    _write_rows(path, ("start_s", "end_s", "level"), ((repr(s.start_s), repr(s.end_s), s.level) for s in labels))


def read_transcript_csv(path: Path) -> tuple[Utterance, ...]:
    """Read ``start_s,end_s,text`` rows (text CSV-quoted when it holds commas); sorted by end."""
    name, rows = _read_table(path, ("start_s", "end_s", "text"))
    out: list[Utterance] = []
    for lineno, row in rows:
        where = f"{name}:{lineno}"
        start, end = _span(row, where)
        try:
            out.append(Utterance(start, end, row["text"].strip()))
        except InputError as exc:
            raise InputError(exc.detail, field=f"{where}:text") from None
    out.sort(key=lambda u: (u.end_s, u.start_s))
    return tuple(out)


def write_transcript_csv(utterances: Iterable[Utterance], path: Path) -> None:
    """Write ``start_s,end_s,text`` rows."""
    _write_rows(path, ("start_s", "end_s", "text"), ((repr(u.start_s), repr(u.end_s), u.text) for u in utterances))


def read_robot_speech_csv(path: Path) -> tuple[RobotSpeech, ...]:
    """Read ``start_s,end_s`` rows (extra columns such as ``text`` are ignored); sorted by start."""
    name, rows = _read_table(path, ("start_s", "end_s"))
    out = [RobotSpeech(*_span(row, f"{name}:{lineno}")) for lineno, row in rows]
    out.sort(key=lambda r: (r.start_s, r.end_s))
    return tuple(out)


def write_robot_speech_csv(speech: Iterable[RobotSpeech], path: Path) -> None:
    """Write ``start_s,end_s`` rows."""
    _write_rows(path, ("start_s", "end_s"), ((repr(r.start_s), repr(r.end_s)) for r in speech))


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
