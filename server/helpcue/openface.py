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
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from helpcue.errors import InputError
from helpcue.inputs import MAX_TIME_S, GazeSample

__all__ = [
    "WRITTEN_COLUMNS",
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


def read_openface_csv(path: Path, *, face_id: int | None = None) -> tuple[GazeSample, ...]:
    """Read an OpenFace 1.x or 2.x CSV file into gaze samples of one face, in file order."""
    return read_openface_frames(path, face_id=face_id).samples()


def read_openface_frames(path: Path, *, face_id: int | None = None) -> OpenFaceFrames:
    """Read an OpenFace 1.x or 2.x CSV file into column arrays of one face.

    Raises :class:`InputError` (field ``FILE:LINE:COLUMN``) on a missing file or column,
    a short row, a non-numeric or out-of-range value, an unknown ``face_id``, or
    timestamps that go backwards within the chosen face.
    """
    name = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError("no such file", field=name) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read as UTF-8 text: {exc}", field=name) from None
    all_lines = text.splitlines()
    if not all_lines or not all_lines[0].strip():
        raise InputError("empty file: expected an OpenFace header line", field=f"{name}:1")
    header = [h.strip() for h in all_lines[0].split(",")]
    index = {h: i for i, h in enumerate(header)}

    def need(col: str) -> int:
        if col not in index:
            raise InputError(f"missing column {col!r} (is this an OpenFace CSV?)", field=f"{name}:1:{col}")
        return index[col]

    wanted: dict[str, int] = {c: need(c) for c in ("timestamp", "confidence", "success")}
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
    for c in (*_POSE_COLUMNS, "face_id"):
        if c in index:
            wanted[c] = index[c]
    if not all(c in index for c in _POSE_COLUMNS):
        logger.debug("%s has no head-pose columns; pose reads as 0", name)

    numbered = [(i + 1, ln) for i, ln in enumerate(all_lines[1:], start=1) if ln.strip()]
    n = len(numbered)
    lines = np.fromiter((i for i, _ in numbered), dtype=np.int64, count=n)
    max_col = max(wanted.values())
    used = sorted(set(wanted.values()))
    position = {j: k for k, j in enumerate(used)}
    table = _fast_table([ln for _, ln in numbered], used)
    rows: list[list[str]] = []
    if table is None:
        rows = [ln.split(",", max_col + 1) for _, ln in numbered]
        for (lineno, _), parts in zip(numbered, rows, strict=True):
            if len(parts) <= max_col:
                missing = next(c for c, i in sorted(wanted.items(), key=lambda kv: kv[1]) if i >= len(parts))
                raise InputError(
                    f"row has {len(parts)} values, header has {len(header)}", field=f"{name}:{lineno}:{missing}"
                )

    def column(col: str, must: npt.NDArray[np.bool_] | None = None) -> FloatArray:
        """All n values of a column; unparsable cells raise where ``must`` (or always), else read 0."""
        j = wanted[col]
        if table is not None:
            values: FloatArray = table[:, position[j]]
            return values
        strings = [p[j] for p in rows]
        try:
            return np.fromiter(map(float, strings), dtype=np.float64, count=n)
        except ValueError:
            out = np.zeros(n, dtype=np.float64)
            for k, s in enumerate(strings):
                try:
                    out[k] = float(s)
                except ValueError:
                    if must is None or must[k]:
                        raise InputError(
                            f"expected a number, got {s.strip()!r}", field=f"{name}:{lines[k]}:{col}"
                        ) from None
            return out

    success_raw = column("success")
    bad = ~np.isin(success_raw, (0.0, 1.0))
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"expected 0 or 1, got {_num(success_raw[k])}", field=f"{name}:{lines[k]}:success")
    success_all = success_raw == 1.0

    if "face_id" in wanted:
        faces = column("face_id")
        bad = (faces != np.floor(faces)) | (faces < 0)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputError(
                f"expected a non-negative integer, got {_num(faces[k])}", field=f"{name}:{lines[k]}:face_id"
            )
        face_ids = faces.astype(np.int64)
    else:
        face_ids = np.zeros(n, dtype=np.int64)
    chosen = _choose_face(face_ids, success_all, face_id, name)
    keep = face_ids == chosen
    must = success_all & keep  # garbage is tolerated in failed rows and in other faces' rows
    lines = lines[keep]
    success = success_all[keep]
    m = int(keep.sum())

    t_s = column("timestamp", keep)[keep]
    _check_range(t_s, 0.0, MAX_TIME_S, "timestamp", name, lines, None)
    back = np.flatnonzero(np.diff(t_s) < 0.0)
    if back.size:
        k = int(back[0]) + 1
        raise InputError(
            f"timestamp goes backwards ({_num(t_s[k - 1])} then {_num(t_s[k])}) within face {chosen}",
            field=f"{name}:{lines[k]}:timestamp",
        )
    confidence = column("confidence", must)[keep]
    _check_range(confidence, 0.0, 1.0, "confidence", name, lines, success)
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
        _check_range(arr, -math.pi, math.pi, col, name, lines, success)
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


def _num(value: float) -> str:
    """A number as a user reads it in an error message: ``1.671``, ``1e+30``, ``inf``, ``nan``.

    ``repr`` of a numpy scalar is ``np.float64(1.671)``; the shortest exact Python form is
    what the file held.
    """
    return repr(float(value))


def _fast_table(lines: list[str], columns: list[int]) -> FloatArray | None:
    """The used ``columns`` of all rows, parsed by numpy's C reader in one call.

    Returns None (the caller then parses column by column, with precise errors) when a
    row is short or a used cell does not parse (e.g. garbage in a failed frame).
    """
    if not lines:
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            table: FloatArray = np.loadtxt(
                lines, delimiter=",", usecols=columns, dtype=np.float64, comments=None, ndmin=2
            )
    except (ValueError, IndexError, UserWarning):
        return None
    if table.shape != (len(lines), len(columns)):
        return None
    return table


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


def _check_range(
    values: FloatArray,
    low: float,
    high: float,
    col: str,
    name: str,
    lines: npt.NDArray[np.int64],
    only: npt.NDArray[np.bool_] | None,
) -> None:
    """Raise on the first non-finite value or value outside [low, high] (among ``only`` rows)."""
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(values) | (values < low) | (values > high)
    if only is not None:
        bad &= only
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(
            f"expected a finite value in [{low:g}, {high:g}], got {_num(values[k])}", field=f"{name}:{lines[k]}:{col}"
        )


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
