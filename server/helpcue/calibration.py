"""Automatic calibration of Center: where the robot is in this user's gaze angles.

Gaze estimators are biased: OpenFace 2.0 puts a person who faces a camera or a partner
at ``gaze_angle_y`` ≈ +0.27 … +0.46 rad (DESIGN.md), landmark gaze a few degrees off the
other way, and a camera above or below the robot's face shifts everything again. A
fixed Center at the robot's nominal position would then see no mutual gaze at all. So,
unless a session gives its Center explicitly, the engine finds it from the gaze itself.

The estimator (:class:`CenterCalibrator`), in the order it runs:

1. **Time spent per place.** Every sample with a face adds its time weight (the gap to
   the previous sample, at most ``max_sample_s``) to a grid of ``bin_rad`` cells over the
   *robot region*: ``robot_x ± region_x_rad`` across, from ``region_up_rad`` above to
   ``region_down_rad`` below the robot's nominal ``robot_y`` (wide enough downward for
   OpenFace's bias). Gaze outside the region — at the task on the table, far to a side —
   counts toward the total face time only.
2. **Candidates.** Every ``update_period_s`` of originating time the grid is smoothed
   (3 × 3 cells) and its local maxima become candidate fixation clusters; a cluster's
   time is the grid time within ``cluster_radius_rad`` of its peak, its place the
   time-weighted centroid of those cells.
3. **Acceptance.** A cluster qualifies when it holds at least ``min_cluster_s`` and at
   least ``min_cluster_share`` of the time spent in the region. Of the qualifying clusters the *upper*
   one (smallest ``y``) is the robot: in the paper's layout the robot stands in front of
   the user and the task lies on the table below it. A user who only ever looks at the
   task or away has no qualifying cluster in the region, so no Center is found and mutual
   gaze stays 0 — the estimator never makes the task the robot, as long as the task lies
   more than ``region_down_rad`` below the robot's nominal position in this user's angles.
4. **Hysteresis.** A found Center follows a drift of more than ``move_threshold_rad``
   (up to two cluster radii); it jumps to another place only upward (a place above it
   that now qualifies: what was taken for the robot before the user first looked up at
   it was the task), never down toward the task. The estimate is redone only when new
   gaze fell in the region.

Until a Center is found the Gaze Analyzer reports no ``Center`` at all. Everything is a
deterministic function of the samples' values and originating times (never of arrival
order), bounded (the grid's cells, clamped time weights) and part of the session
snapshot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import numpy as np

from helpcue.errors import InputError
from helpcue.params import CalibrationParams
from helpcue.snapshots import Fields, check_integer, check_number

__all__ = ["CenterCalibrator", "CenterSetting"]

@dataclass(frozen=True, slots=True)
class CenterSetting:
    """How one session's Center is set, as users give it (``--center``, ``recording.json``):
    ``auto`` (found from the gaze), or fixed at a place ``(x_rad, y_rad)`` in gaze angles.
    ``default()`` leaves it to the bundle (auto unless the bundle says fixed)."""

    mode: Literal["auto", "fixed"] | None = None
    x_rad: float = 0.0
    y_rad: float = 0.0

    @classmethod
    def parse(cls, text: str, field: str) -> CenterSetting:
        """``auto`` or ``X,Y`` (radians, each in [-1, 1]); InputError on ``field`` otherwise."""
        t = text.strip().lower()
        if t == "auto":
            return cls("auto")
        try:
            x, y = (float(v) for v in t.split(","))
        except ValueError:
            raise InputError(f"expected 'auto' or 'X,Y' in radians, got {text!r}", field=field) from None
        for v in (x, y):
            if not (math.isfinite(v) and abs(v) <= 1.0):
                raise InputError(f"expected radians in [-1, 1], got {v}", field=field)
        return cls("fixed", x, y)

    def session_kwargs(self, robot_x_rad: float, robot_y_rad: float) -> dict[str, Any]:
        """Keyword arguments of :meth:`helpcue.engine.NeedEngine.new_session`."""
        if self.mode != "fixed":
            return {"calibration": self.mode}
        return {"calibration": "fixed", "center_offset_x_rad": self.x_rad - robot_x_rad,
                "center_offset_y_rad": self.y_rad - robot_y_rad}

    def describe(self) -> str:
        return "bundle default" if self.mode is None else self.mode if self.mode == "auto" else \
            f"fixed at ({self.x_rad:g}, {self.y_rad:g}) rad"


#: A cell's time is capped (s) so a snapshot's numbers stay bounded in a week-long session.
_MAX_CELL_S = 7 * 24 * 3600.0


class CenterCalibrator:
    """Finds the robot's place in one user's gaze angles (see module docstring)."""

    __slots__ = ("_cx", "_cy", "_dirty", "_grid", "_kernels", "_last_t", "_neighbours", "_next_update_t", "center",
                 "found_at_s", "nx", "ny", "params", "robot", "total_s", "x0", "y0")

    def __init__(self, params: CalibrationParams, robot_x_rad: float, robot_y_rad: float) -> None:
        self.params = params
        self.robot = (robot_x_rad, robot_y_rad)
        b = params.bin_rad
        self.nx = max(1, math.ceil(2 * params.region_x_rad / b))
        self.ny = max(1, math.ceil((params.region_up_rad + params.region_down_rad) / b))
        self.x0 = robot_x_rad - params.region_x_rad
        self.y0 = robot_y_rad - params.region_up_rad
        self._grid = np.zeros((self.ny, self.nx), dtype=np.float64)
        self._cx, self._cy, self._kernels, self._neighbours = _cell_geometry(self.ny, self.nx, self.x0, self.y0, b,
                                                                              params.cluster_radius_rad)
        self.total_s = 0.0
        self._dirty = False
        self._last_t: float | None = None
        self._next_update_t: float | None = None
        #: The robot's place (x, y) in gaze angles once found, else None.
        self.center: tuple[float, float] | None = None
        #: Originating time at which the current Center was (last) set.
        self.found_at_s: float | None = None

    def observe(self, t: float, x: float, y: float) -> None:
        """One sample with a face, at originating time ``t`` (non-decreasing)."""
        p = self.params
        last = self._last_t
        w = 0.0 if last is None else min(max(t - last, 0.0), p.max_sample_s)
        self._last_t = t
        self.total_s = min(self.total_s + w, _MAX_CELL_S)
        j = math.floor((x - self.x0) / p.bin_rad)
        i = math.floor((y - self.y0) / p.bin_rad)
        if 0 <= i < self.ny and 0 <= j < self.nx and w > 0.0:
            self._grid[i, j] = min(self._grid[i, j] + w, _MAX_CELL_S)
            self._dirty = True
        if self._next_update_t is None:
            self._next_update_t = t + p.update_period_s
        elif t >= self._next_update_t:
            self._next_update_t = t + p.update_period_s
            self._update(t)

    def _update(self, t: float) -> None:
        # The result depends on the grid only: unchanged since the last update, so is it.
        if not self._dirty:
            return
        self._dirty = False
        p = self.params
        g = self._grid.reshape(-1)
        region_s = float(g.sum())
        if region_s <= 0.0:
            return
        # One product gives, for every cell, the 3 x 3 smoothed time (for the peaks), and
        # the time within cluster_radius_rad with its x and y moments (for the centroids).
        box, disk = self._kernels
        cols = np.zeros((3, g.size + 1))  # one extra zero column: the index of "outside the grid"
        cols[0, :-1], cols[1, :-1], cols[2, :-1] = g, g * self._cx, g * self._cy
        smooth = cols[0, box].sum(axis=0)
        mass, sum_x, sum_y = (row[disk].sum(axis=0) for row in cols)
        ring = np.append(smooth, -np.inf)[self._neighbours].max(axis=0)
        ok = ((smooth > 0) & (smooth >= ring) & (mass >= p.min_cluster_s)
              & (mass >= p.min_cluster_share * region_s))
        clusters = sorted(((float(mass[k]), float(sum_x[k] / mass[k]), float(sum_y[k] / mass[k]))
                           for k in np.flatnonzero(ok).tolist()), key=lambda c: (-c[0], c[2], c[1]))
        # One cluster per fixation place: a peak within two radii of a heavier one is part of it.
        kept: list[tuple[float, float, float]] = []
        for m, cx, cy in clusters:
            if all(math.hypot(cx - kx, cy - ky) > 2 * p.cluster_radius_rad for _m, kx, ky in kept):
                kept.append((m, cx, cy))
        best = min(((cx, cy) for _m, cx, cy in kept), key=lambda c: (c[1], c[0]), default=None)
        if best is None:
            return
        cur = self.center
        moved = math.hypot(best[0] - cur[0], best[1] - cur[1]) if cur is not None else math.inf
        # Found: set. Then it follows a drift of more than move_threshold_rad, and jumps
        # only up, to a place above it (the robot stands above the task: what was taken
        # for the robot before the user first looked up at it was the task), never down.
        drift = p.move_threshold_rad < moved <= 2 * p.cluster_radius_rad
        if cur is None or drift or (moved > 2 * p.cluster_radius_rad and best[1] < cur[1]):
            self.center = best
            self.found_at_s = t

    # ------------------------------------------------------------- snapshot
    def state(self) -> dict[str, Any]:
        nz = np.flatnonzero(self._grid)
        return {
            "cells": [[int(k), float(self._grid.flat[k])] for k in nz.tolist()],
            "total_s": self.total_s,
            "last_t": self._last_t,
            "next_update_t": self._next_update_t,
            "center": list(self.center) if self.center is not None else None,
            "found_at_s": self.found_at_s,
        }

    @classmethod
    def from_state(cls, params: CalibrationParams, robot_x_rad: float, robot_y_rad: float, state: Fields,
                   max_time_s: float) -> CenterCalibrator:
        """The calibrator of a snapshot, every value checked."""
        c = cls(params, robot_x_rad, robot_y_rad)
        size = c.nx * c.ny
        for n, (k, v) in enumerate(state.rows("cells", max_rows=size, width=2)):
            name = f"{state.path}.cells[{n}]"
            c._grid.flat[check_integer(k, f"{name}.index", 0, size - 1)] = check_number(
                v, f"{name}.seconds", 0.0, _MAX_CELL_S)
        c.total_s = state.real("total_s", 0.0, _MAX_CELL_S)
        c._dirty = True  # recomputing an unchanged grid changes nothing
        c._last_t = state.number("last_t", 0.0, max_time_s, optional=True)
        c._next_update_t = state.number("next_update_t", 0.0, max_time_s + params.update_period_s, optional=True)
        rows = state.data.get("center")
        if rows is not None:
            if not isinstance(rows, list) or len(rows) != 2:
                raise InputError("expected [x_rad, y_rad] or null", field=f"{state.path}.center")
            x = check_number(rows[0], f"{state.path}.center.x_rad", c.x0, c.x0 + c.nx * params.bin_rad)
            y = check_number(rows[1], f"{state.path}.center.y_rad", c.y0, c.y0 + c.ny * params.bin_rad)
            assert x is not None and y is not None
            c.center = (x, y)
        c.found_at_s = state.number("found_at_s", 0.0, max_time_s + params.update_period_s, optional=True)
        return c


@lru_cache(maxsize=16)
def _cell_geometry(ny: int, nx: int, x0: float, y0: float, bin_rad: float, radius_rad: float
                   ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray], np.ndarray]:
    """Cell centres (x, y per cell), and per cell the indices of the cells of its 3 x 3 box
    and of its disk of ``radius_rad`` (both with itself) and of its 8 neighbours, as
    (k, n) arrays where ``n`` (one past the last cell) stands for "outside the grid".
    Shared, read-only."""
    n = ny * nx
    iy, ix = np.divmod(np.arange(n), nx)
    cx = x0 + (ix + 0.5) * bin_rad
    cy = y0 + (iy + 0.5) * bin_rad

    def offsets(keep: Any) -> np.ndarray:
        reach = max(1, int(radius_rad / bin_rad) + 1)
        rows = []
        for di in range(-reach, reach + 1):
            for dj in range(-reach, reach + 1):
                if keep(di, dj):
                    inside = (iy + di >= 0) & (iy + di < ny) & (ix + dj >= 0) & (ix + dj < nx)
                    rows.append(np.where(inside, (iy + di) * nx + ix + dj, n))
        return np.stack(rows)

    box = offsets(lambda di, dj: abs(di) <= 1 and abs(dj) <= 1)
    disk = offsets(lambda di, dj: (di * bin_rad) ** 2 + (dj * bin_rad) ** 2 <= radius_rad ** 2)
    ring = offsets(lambda di, dj: abs(di) <= 1 and abs(dj) <= 1 and (di, dj) != (0, 0))
    for a in (cx, cy, box, disk, ring):
        a.setflags(write=False)
    return cx, cy, (box, disk), ring
