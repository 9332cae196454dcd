"""Read and write OpenFace CSV output as gaze samples.

OpenFace (Baltrušaitis et al.) writes one CSV row per frame and face. Two generations
of its output exist and both are read here:

* **2.x** (``FeatureExtraction``, ``FaceLandmarkVidMulti``): header
  ``frame, face_id, timestamp, confidence, success, gaze_0_x .. gaze_1_z,
  gaze_angle_x, gaze_angle_y, eye_lmk_*, pose_Tx .. pose_Rz, ...``. Names and values are
  separated by ``", "``; names are stripped. ``FaceLandmarkVidMulti`` writes several
  rows per frame, one per ``face_id``.
* **1.x**: no ``face_id`` and no ``gaze_angle_*`` columns, only the two eyes' unit gaze
  vectors ``gaze_0_*`` and ``gaze_1_*``. The angles are then computed the way OpenFace
  2.0 does (``GazeAnalysis::GetGazeAngle``): average the two vectors ``g``, then
  ``gaze_angle_x = atan2(g.x, -g.z)`` and ``gaze_angle_y = atan2(g.y, -g.z)``.

Rows with ``success`` = 0 carry garbage angles; they become samples with
``face=False`` and zeroed angles (their confidence is clipped into [0, 1]).

**Image sequences.** ``FaceLandmarkImg`` (one image at a time) writes ``face, confidence,
gaze_*, ...`` with neither ``frame``, ``timestamp`` nor ``success``; published data sets
ship such rows of numbered images as ``frame, face, confidence, ...``. They are read with
a :class:`FrameTiming`: times from the frame rate (frame *n* at ``(n - 1) / fps``, as
OpenFace numbers frames from 1; a file whose frames start at 0 is taken as numbered from
0) or from a named frame-time column in seconds. ``face`` is read as ``face_id`` (for
single images it is the detection's index in its image). Without ``success``, a row is
successful when its ``confidence`` is above :data:`DERIVED_SUCCESS_MIN_CONFIDENCE`
(0.725: OpenFace 2.x's own rule, ``success = confidence > validation_boundary``).

When a file holds several faces, ``face_id`` picks one; without it the face with the
most successful frames is used (ties: the smallest id). Head-pose columns are optional
(OpenFace omits them unless asked for pose); missing pose reads as 0.

Every problem with a file is an :class:`~helpcue.errors.InputError` whose ``field`` is
``"FILE:LINE:COLUMN"`` (1-based line of the file, column by name), so a user can go
straight to the bad cell.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from helpcue.csv_columns import NumericColumns, check_range, read_header_and_rows, shown_number, whole_numbers
from helpcue.errors import InputError
from helpcue.inputs import MAX_TIME_S, GazeSample

__all__ = [
    "DERIVED_SUCCESS_MIN_CONFIDENCE",
    "WRITTEN_COLUMNS",
    "FrameTiming",
    "OpenFaceFrames",
    "looks_like_openface",
    "read_openface_csv",
    "read_openface_frames",
    "write_openface_csv",
]

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

#: The 2.x subset of columns :func:`write_openface_csv` writes, in order.
WRITTEN_COLUMNS: tuple[str, ...] = (
    "frame",
    "face_id",
    "timestamp",
    "confidence",
    "success",
    "gaze_angle_x",
    "gaze_angle_y",
    "pose_Rx",
    "pose_Ry",
    "pose_Rz",
)
#: A row of a file without ``success`` is successful when its confidence is above this:
#: OpenFace 2.x writes ``success = detection_certainty > validation_boundary`` (0.725) and
#: ``confidence = detection_certainty``.
DERIVED_SUCCESS_MIN_CONFIDENCE = 0.725
#: Highest frame rate :class:`FrameTiming` accepts (frames per second).
MAX_FPS = 1000.0
_GAZE_VECTOR_COLUMNS = ("gaze_0_x", "gaze_0_y", "gaze_0_z", "gaze_1_x", "gaze_1_y", "gaze_1_z")
_POSE_COLUMNS = ("pose_Rx", "pose_Ry", "pose_Rz")
#: Columns only OpenFace writes: a header with one of them is an OpenFace CSV, complete or not.
_OPENFACE_MARKERS = frozenset(
    {"face_id", "gaze_angle_x", "gaze_angle_y", *_GAZE_VECTOR_COLUMNS, *_POSE_COLUMNS, "pose_Tx", "pose_Ty", "pose_Tz"}
)


def looks_like_openface(columns: Iterable[str]) -> bool:
    """True when a CSV header (stripped names) has a column only OpenFace writes.

    ``gaze_angle_x``, ``gaze_0_x``, ``face_id``, ``pose_Rx``, an action unit (``AU01_r``)
    or an eye landmark (``eye_lmk_x_0``). Such a file is meant as OpenFace output even
    when a required column (``timestamp``, ``confidence``, ``success``) is missing, so
    :func:`read_openface_frames` can name the missing column instead of a caller
    rejecting the file as of unknown kind.
    """
    for c in columns:
        if c in _OPENFACE_MARKERS or (c.startswith("AU") and c[2:4].isdigit()) or c.startswith("eye_lmk_"):
            return True
    return False


@dataclass(frozen=True, kw_only=True, slots=True)
class FrameTiming:
    """How rows are timed when a file has no ``timestamp`` column (an image sequence).

    ``fps``: frames per second, in (0, 1000]; row times come from the ``frame`` column
    (frame *n* at ``(n - 1) / fps``, or ``n / fps`` when the file's frames start at 0).
    ``time_column``: the name of a column holding each row's time in seconds (it is used
    even when the file has a ``timestamp`` column). At most one of the two; with neither,
    a file must have ``timestamp``. Errors name ``fps`` / ``time_column``.
    """

    fps: float | None = None
    time_column: str | None = None

    def __post_init__(self) -> None:
        f = self.fps
        if f is not None and (isinstance(f, bool) or not isinstance(f, (int, float))
                              or not (math.isfinite(f) and 0.0 < f <= MAX_FPS)):
            raise InputError(f"expected frames per second in (0, {MAX_FPS:g}], got {f!r}", field="fps")
        c = self.time_column
        if c is not None and (not isinstance(c, str) or not c.strip() or c != c.strip()):
            raise InputError(f"expected a column name without surrounding spaces, got {c!r}", field="time_column")
        if f is not None and c is not None:
            raise InputError("give a frame rate or a frame-time column, not both", field="time_column")


@dataclass(frozen=True)
class OpenFaceFrames:
    """The columns of one face of an OpenFace CSV, as arrays (one entry per row).

    This is the fast form for batch work; :meth:`samples` turns it into
    :class:`~helpcue.inputs.GazeSample` objects. ``lines`` holds each row's 1-based line
    number in the file, for error messages further down the line.
    """

    path: str
    face_id: int
    lines: npt.NDArray[np.int64]
    t_s: FloatArray
    confidence: FloatArray
    success: npt.NDArray[np.bool_]
    gaze_angle_x: FloatArray
    gaze_angle_y: FloatArray
    pose_rx: FloatArray
    pose_ry: FloatArray
    pose_rz: FloatArray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def samples(self) -> tuple[GazeSample, ...]:
        """The rows as gaze samples (``face=False`` where OpenFace reported no success)."""
        cols = zip(
            self.t_s.tolist(),
            self.gaze_angle_x.tolist(),
            self.gaze_angle_y.tolist(),
            self.pose_rx.tolist(),
            self.pose_ry.tolist(),
            self.pose_rz.tolist(),
            self.confidence.tolist(),
            self.success.tolist(),
            strict=True,
        )
        return tuple(GazeSample(t, ax, ay, rx, ry, rz, c, s) for t, ax, ay, rx, ry, rz, c, s in cols)


def read_openface_csv(
    path: Path, *, face_id: int | None = None, timing: FrameTiming | None = None
) -> tuple[GazeSample, ...]:
    """Read an OpenFace 1.x or 2.x CSV file into gaze samples of one face, in file order."""
    return read_openface_frames(path, face_id=face_id, timing=timing).samples()


def read_openface_frames(
    path: Path, *, face_id: int | None = None, timing: FrameTiming | None = None
) -> OpenFaceFrames:
    """Read an OpenFace 1.x or 2.x CSV file into column arrays of one face.

    ``timing`` times a file without ``timestamp`` (see :class:`FrameTiming`). Raises
    :class:`InputError` (field ``FILE:LINE:COLUMN``) on a missing file or column, a short
    row, a non-numeric or out-of-range value, an unknown ``face_id``, or times that go
    backwards within the chosen face.
    """
    timing = timing or FrameTiming()
    name, header, numbered = read_header_and_rows(path, "an OpenFace header line")
    index = {h: i for i, h in enumerate(header)}

    def need(col: str) -> int:
        if col not in index:
            raise InputError(f"missing column {col!r} (is this an OpenFace CSV?)", field=f"{name}:1:{col}")
        return index[col]

    if timing.time_column is not None:
        time_col = timing.time_column
    elif "timestamp" in index or timing.fps is None:
        time_col = "timestamp"
        if "timestamp" not in index:
            raise InputError(
                "missing column 'timestamp' (an image sequence without it needs its frame rate or a frame-time "
                "column: helpcue score --fps/--time-column, recording.json gaze_fps/gaze_time_column)",
                field=f"{name}:1:timestamp",
            )
    else:
        time_col = "frame"
        if "frame" not in index:
            raise InputError("missing column 'frame': a frame rate times rows by their frame numbers",
                             field=f"{name}:1:frame")
    wanted: dict[str, int] = {c: need(c) for c in (time_col, "confidence")}
    if "success" in index:
        wanted["success"] = index["success"]
    face_col = "face_id" if "face_id" in index else "face"
    has_angles = "gaze_angle_x" in index and "gaze_angle_y" in index
    if has_angles:
        wanted["gaze_angle_x"] = index["gaze_angle_x"]
        wanted["gaze_angle_y"] = index["gaze_angle_y"]
    else:
        if "gaze_0_x" not in index and "gaze_angle_x" not in index:
            raise InputError(
                "missing gaze columns: expected gaze_angle_x/gaze_angle_y (2.x) or gaze_0_x..gaze_1_z (1.x)",
                field=f"{name}:1:gaze_angle_x",
            )
        for c in _GAZE_VECTOR_COLUMNS:
            wanted[c] = need(c)
    for c in (*_POSE_COLUMNS, face_col):
        if c in index:
            wanted[c] = index[c]
    if not all(c in index for c in _POSE_COLUMNS):
        logger.debug("%s has no head-pose columns; pose reads as 0", name)

    table = NumericColumns(name, header, numbered, wanted)
    n, lines, column = table.n, table.lines, table.column

    if "success" in wanted:
        success_raw = column("success")
        bad = ~np.isin(success_raw, (0.0, 1.0))
        if bad.any():
            k = int(np.argmax(bad))
            raise InputError(f"expected 0 or 1, got {shown_number(success_raw[k])}", field=f"{name}:{lines[k]}:success")
        success_all = success_raw == 1.0
    else:  # OpenFace's own rule (module docstring); NaN is not above it
        success_all = column("confidence") > DERIVED_SUCCESS_MIN_CONFIDENCE

    if face_col in table:
        face_ids = whole_numbers(column(face_col), face_col, name, lines)
    else:
        face_ids = np.zeros(n, dtype=np.int64)
    frames = whole_numbers(column("frame"), "frame", name, lines) if time_col == "frame" else None
    chosen = _choose_face(face_ids, success_all, face_id, name)
    keep = face_ids == chosen
    must = success_all & keep  # garbage is tolerated in failed rows and in other faces' rows
    lines = lines[keep]
    success = success_all[keep]
    m = int(keep.sum())

    if frames is not None and timing.fps is not None:
        first = 0 if frames.size and frames.min() == 0 else 1  # one clock for every face
        times = frames[keep].astype(np.float64)
        t_s = (times - first) / float(timing.fps)
    else:
        t_s = times = column(time_col, keep)[keep]
    check_range(t_s, 0.0, MAX_TIME_S, time_col, name, lines, None)
    back = np.flatnonzero(np.diff(t_s) < 0.0)
    if back.size:
        k = int(back[0]) + 1
        raise InputError(
            f"{time_col} goes backwards ({shown_number(times[k - 1])} then {shown_number(times[k])}) "
            f"within face {chosen}",
            field=f"{name}:{lines[k]}:{time_col}",
        )
    confidence = column("confidence", must)[keep]
    check_range(confidence, 0.0, 1.0, "confidence", name, lines, success)
    confidence = np.where(success, confidence, np.clip(np.nan_to_num(confidence, nan=0.0), 0.0, 1.0))

    if has_angles:
        ax = column("gaze_angle_x", must)[keep]
        ay = column("gaze_angle_y", must)[keep]
    else:
        g = [column(c, must)[keep] for c in _GAZE_VECTOR_COLUMNS]
        gx, gy, gz = (g[0] + g[3]) / 2.0, (g[1] + g[4]) / 2.0, (g[2] + g[5]) / 2.0
        with np.errstate(invalid="ignore"):
            ax = np.arctan2(gx, -gz)
            ay = np.arctan2(gy, -gz)
    pose = [column(c, must)[keep] if c in wanted else np.zeros(m) for c in _POSE_COLUMNS]
    for col, arr in (("gaze_angle_x", ax), ("gaze_angle_y", ay), *zip(_POSE_COLUMNS, pose, strict=True)):
        check_range(arr, -math.pi, math.pi, col, name, lines, success)
    zero = np.zeros(m)
    ax, ay = np.where(success, ax, zero), np.where(success, ay, zero)
    pose = [np.where(success, p, zero) for p in pose]
    return OpenFaceFrames(
        path=name,
        face_id=chosen,
        lines=lines,
        t_s=t_s,
        confidence=confidence,
        success=success,
        gaze_angle_x=ax,
        gaze_angle_y=ay,
        pose_rx=pose[0],
        pose_ry=pose[1],
        pose_rz=pose[2],
    )


def _choose_face(face_ids: npt.NDArray[np.int64], success: npt.NDArray[np.bool_], wanted: int | None, name: str) -> int:
    present = np.unique(face_ids)
    if wanted is not None:
        if wanted not in present.tolist():
            raise InputError(f"face_id {wanted} not in file (present: {present.tolist()})", field=f"{name}:face_id")
        return int(wanted)
    if present.size == 0:
        return 0
    counts = [int(np.count_nonzero(success & (face_ids == f))) for f in present]
    best = int(present[int(np.argmax(counts))])  # argmax takes the first maximum: smallest id
    if present.size > 1:
        logger.info("%s holds faces %s; using face %d (most successful frames)", name, present.tolist(), best)
    return best


def write_openface_csv(samples: Iterable[GazeSample], path: Path) -> None:
    """Write gaze samples as an OpenFace 2.x CSV with the columns in :data:`WRITTEN_COLUMNS`.

    Values are separated by ``", "`` like OpenFace's own output; floats are written in
    their shortest exact form, so :func:`read_openface_csv` gives back equal samples
    (angles of ``face=False`` samples are written as 0, as OpenFace does).
    """
    out: list[str] = [", ".join(WRITTEN_COLUMNS)]
    for frame, s in enumerate(samples, start=1):
        if s.face:
            angles: Sequence[float] = (s.gaze_angle_x, s.gaze_angle_y, s.pose_rx, s.pose_ry, s.pose_rz)
        else:
            angles = (0.0, 0.0, 0.0, 0.0, 0.0)
        out.append(
            f"{frame}, 0, {float(s.t_s)!r}, {float(s.confidence)!r}, {int(s.face)}, "
            + ", ".join(repr(float(a)) for a in angles)
        )
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")
