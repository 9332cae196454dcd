"""Need labels: the paper's five levels over spans of a recording's time.

Labels follow the paper: five levels of need, ``flow`` and ``0`` .. ``3``; the binary
target is "needs the robot's help" = level 2 or 3 (:data:`NEED_LEVELS`). Spans are
half-open ``[start_s, end_s)``, must not overlap, and may leave gaps (unlabelled time).
A recording folder keeps them in ``labels.csv`` (``start_s,end_s,level``).
"""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from helpcue.errors import InputError
from helpcue.fusion import LEVEL_NAMES, NEED_LEVELS
from helpcue.inputs import check_time
from helpcue.recordings.tables import read_table, shown, span, write_rows

__all__ = [
    "LEVELS",
    "NEED_LEVELS",
    "LabelSpan",
    "level_at",
    "level_indices_at",
    "levels_at",
    "parse_level",
    "read_labels_csv",
    "write_labels_csv",
]

#: The paper's five need levels, in increasing need; and those that count as "needs the
#: robot's help" in the binary target (both defined once, by the fusion model).
LEVELS: tuple[str, ...] = LEVEL_NAMES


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
        check_time(self.start_s, "label.start_s")
        check_time(self.end_s, "label.end_s")
        if self.end_s <= self.start_s:
            raise InputError(
                f"expected end_s > start_s, got start_s={shown(self.start_s)} end_s={shown(self.end_s)}",
                field="label.end_s",
            )
        if self.level not in LEVELS:
            raise InputError(f"expected a level in {LEVELS}, got {self.level!r}", field="label.level")

    @property
    def needs_help(self) -> bool:
        """True for levels 2 and 3 (the binary target)."""
        return self.level in NEED_LEVELS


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


def read_labels_csv(path: Path) -> tuple[LabelSpan, ...]:
    """Read ``start_s,end_s,level`` rows; sorted by start, checked for overlaps.

    ``level`` accepts ``flow``/``Flow``/``FLOW`` and ``0`` .. ``3``. Extra columns are ignored.
    """
    name, rows = read_table(path, ("start_s", "end_s", "level"))
    spans: list[tuple[LabelSpan, int]] = []
    for lineno, row in rows:
        where = f"{name}:{lineno}"
        start, end = span(row, where)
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
    write_rows(path, ("start_s", "end_s", "level"), ((repr(s.start_s), repr(s.end_s), s.level) for s in labels))
