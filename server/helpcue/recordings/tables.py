"""The headed CSV tables of recording folders: reading them with errors that name the cell.

Every problem is an :class:`~helpcue.errors.InputError` whose ``field`` is
``"FILE:LINE:COLUMN"``, so a user sees exactly which cell to fix.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from helpcue.errors import InputError
from helpcue.inputs import MAX_TIME_S

__all__ = ["read_table", "seconds", "shown", "span", "write_rows"]


def read_table(path: Path, required: Sequence[str]) -> tuple[str, list[tuple[int, dict[str, str]]]]:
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


def seconds(row: Mapping[str, str], col: str, where: str) -> float:
    s = row[col].strip()
    try:
        v = float(s)
    except ValueError:
        raise InputError(f"expected a number of seconds, got {s!r}", field=f"{where}:{col}") from None
    if not math.isfinite(v) or not 0.0 <= v <= MAX_TIME_S:
        raise InputError(f"expected finite seconds in [0, {MAX_TIME_S:.0f}], got {s!r}", field=f"{where}:{col}")
    return v


def span(row: Mapping[str, str], where: str) -> tuple[float, float]:
    start, end = seconds(row, "start_s", where), seconds(row, "end_s", where)
    if end < start:
        raise InputError(f"expected end_s >= start_s, got start_s={start!r} end_s={end!r}", field=f"{where}:end_s")
    return start, end


def write_rows(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]]) -> None:
    with Path(path).open("w", encoding="utf-8", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)



def shown(value: object) -> str:
    """``value`` for an error message; numbers plainly (``0.5``, ``nan``), not as ``np.float64(0.5)``."""
    if isinstance(value, float):  # numpy's float64 is a float too
        return repr(float(value))
    return repr(value)
