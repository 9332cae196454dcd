"""Numeric columns of a headed CSV file as float arrays, with errors that name the cell.

The reader of OpenFace output (:mod:`helpcue.openface`) is built on this: the file's
used columns are parsed by numpy's C reader in one call when every cell parses, and
column by column otherwise, so that a bad cell is reported as ``FILE:LINE:COLUMN`` (line
1-based, column by name) while garbage in rows that do not matter can be tolerated.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import numpy.typing as npt

from helpcue.errors import InputError

__all__ = ["NumericColumns", "check_range", "read_header_and_rows", "shown_number", "whole_numbers"]

FloatArray = npt.NDArray[np.float64]


def shown_number(value: float) -> str:
    """A number as a user reads it in an error message: ``1.671``, ``1e+30``, ``inf``, ``nan``.

    ``repr`` of a numpy scalar is ``np.float64(1.671)``; the shortest exact Python form is
    what the file held.
    """
    return repr(float(value))


def read_header_and_rows(path: Path, what: str) -> tuple[str, list[str], list[tuple[int, str]]]:
    """``(name, stripped header names, [(line number, row text)])`` of a CSV file (blank rows
    skipped). ``what`` names the expected header in the error for an empty file."""
    name = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError("no such file", field=name) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read as UTF-8 text: {exc}", field=name) from None
    all_lines = text.splitlines()
    if not all_lines or not all_lines[0].strip():
        raise InputError(f"empty file: expected {what}", field=f"{name}:1")
    header = [h.strip() for h in all_lines[0].split(",")]
    rows = [(i + 1, ln) for i, ln in enumerate(all_lines[1:], start=1) if ln.strip()]
    return name, header, rows


class NumericColumns:
    """The columns ``wanted`` (name → index in the header) of the rows of one file."""

    def __init__(self, name: str, header: list[str], rows: list[tuple[int, str]], wanted: Mapping[str, int]) -> None:
        self.name = name
        self.n = len(rows)
        #: 1-based line number in the file of each row.
        self.lines = np.fromiter((i for i, _ in rows), dtype=np.int64, count=self.n)
        self._wanted = dict(wanted)
        used = sorted(set(self._wanted.values()))
        self._position = {j: k for k, j in enumerate(used)}
        self._table = _fast_table([ln for _, ln in rows], used)
        self._rows: list[list[str]] = []
        if self._table is None:
            max_col = max(self._wanted.values())
            self._rows = [ln.split(",", max_col + 1) for _, ln in rows]
            for (lineno, _), parts in zip(rows, self._rows, strict=True):
                if len(parts) <= max_col:
                    missing = next(c for c, i in sorted(self._wanted.items(), key=lambda kv: kv[1]) if i >= len(parts))
                    raise InputError(
                        f"row has {len(parts)} values, header has {len(header)}", field=f"{name}:{lineno}:{missing}"
                    )

    def __contains__(self, col: object) -> bool:
        return col in self._wanted

    def column(self, col: str, must: npt.NDArray[np.bool_] | None = None) -> FloatArray:
        """All values of a column; an unparsable cell raises where ``must`` (or always), else reads 0."""
        j = self._wanted[col]
        if self._table is not None:
            values: FloatArray = self._table[:, self._position[j]]
            return values
        strings = [p[j] for p in self._rows]
        try:
            return np.fromiter(map(float, strings), dtype=np.float64, count=self.n)
        except ValueError:
            out = np.zeros(self.n, dtype=np.float64)
            for k, s in enumerate(strings):
                try:
                    out[k] = float(s)
                except ValueError:
                    if must is None or must[k]:
                        raise InputError(
                            f"expected a number, got {s.strip()!r}", field=f"{self.name}:{self.lines[k]}:{col}"
                        ) from None
            return out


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


def whole_numbers(values: FloatArray, col: str, name: str, lines: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """``values`` as non-negative integers (ids, frame numbers); raises on the first that is not."""
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(values) | (values != np.floor(values)) | (values < 0) | (values > 2.0**53)
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(
            f"expected a non-negative integer, got {shown_number(values[k])}", field=f"{name}:{lines[k]}:{col}"
        )
    return values.astype(np.int64)


def check_range(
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
            f"expected a finite value in [{low:g}, {high:g}], got {shown_number(values[k])}",
            field=f"{name}:{lines[k]}:{col}",
        )
