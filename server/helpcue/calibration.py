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
   least ``min_cluster_share`` of all face time. Of the qualifying clusters the *upper*
   one (smallest ``y``) is the robot: in the paper's layout the robot stands in front of
   the user and the task lies on the table below it. A user who only ever looks at the
   task or away has no qualifying cluster in the region, so no Center is found and mutual
   gaze stays 0 — the estimator never makes the task the robot, as long as the task lies
   more than ``region_down_rad`` below the robot's nominal position in this user's angles.
4. **Hysteresis.** A found Center moves only when the new one is more than
   ``move_threshold_rad`` away.

Until a Center is found the Gaze Analyzer reports no ``Center`` at all. Everything is a
deterministic function of the samples' values and originating times (never of arrival
order), bounded (the grid's cells, clamped time weights) and part of the session
snapshot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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

    __slots__ = ("_grid", "_last_t", "_next_update_t", "center", "found_at_s", "nx", "ny", "params", "robot",
                 "total_s", "x0", "y0")

    def __init__(self, params: CalibrationParams, robot_x_rad: float, robot_y_rad: float) -> None:
        self.params = params
        self.robot = (robot_x_rad, robot_y_rad)
        b = params.bin_rad
        self.nx = max(1, math.ceil(2 * params.region_x_rad / b))
        self.ny = max(1, math.ceil((params.region_up_rad + params.region_down_rad) / b))
        self.x0 = robot_x_rad - params.region_x_rad
        self.y0 = robot_y_rad - params.region_up_rad
        self._grid = np.zeros((self.ny, self.nx), dtype=np.float64)
        self.total_s = 0.0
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
        if self._next_update_t is None:
            self._next_update_t = t + p.update_period_s
        elif t >= self._next_update_t:
            self._next_update_t = t + p.update_period_s
            self._update(t)

    def _update(self, t: float) -> None:
        p = self.params
        g = self._grid
        if self.total_s <= 0.0 or not g.any():
            return
        padded = np.pad(g, 1)
        smooth = np.zeros_like(g)
        for di in range(3):
            for dj in range(3):
                smooth += padded[di:di + self.ny, dj:dj + self.nx]
        peaks = np.argwhere((smooth > 0) & (smooth >= _neighbour_max(smooth)))
        ys = self.y0 + (np.arange(self.ny) + 0.5) * p.bin_rad
        xs = self.x0 + (np.arange(self.nx) + 0.5) * p.bin_rad
        yy, xx = np.meshgrid(ys, xs, indexing="ij")
        clusters: list[tuple[float, float, float]] = []  # (mass, x, y)
        for i, j in peaks.tolist():
            near = (yy - ys[i]) ** 2 + (xx - xs[j]) ** 2 <= p.cluster_radius_rad ** 2
            mass = float(g[near].sum())
            if mass >= p.min_cluster_s and mass >= p.min_cluster_share * self.total_s:
                clusters.append((mass, float((g[near] * xx[near]).sum() / mass),
                                 float((g[near] * yy[near]).sum() / mass)))
        # One cluster per fixation place: a peak within two radii of a heavier one is part of it.
        kept: list[tuple[float, float, float]] = []
        for mass, cx, cy in sorted(clusters, key=lambda c: (-c[0], c[2], c[1])):
            if all(math.hypot(cx - kx, cy - ky) > 2 * p.cluster_radius_rad for _m, kx, ky in kept):
                kept.append((mass, cx, cy))
        best = min(((cx, cy) for _m, cx, cy in kept), key=lambda c: (c[1], c[0]), default=None)
        if best is None:
            return
        cur = self.center
        if cur is None or math.hypot(best[0] - cur[0], best[1] - cur[1]) > p.move_threshold_rad:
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


def _neighbour_max(a: np.ndarray) -> np.ndarray:
    """Each cell's largest 8-neighbour (edges padded with -inf)."""
    padded = np.pad(a, 1, constant_values=-np.inf)
    ny, nx = a.shape
    out: np.ndarray = np.full(a.shape, -np.inf)
    for di in range(3):
        for dj in range(3):
            if di == 1 and dj == 1:
                continue
            out = np.maximum(out, padded[di:di + ny, dj:dj + nx])
    return out
