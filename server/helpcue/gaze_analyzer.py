"""Gaze Analyzer: quantitative gaze angles → the paper's nine qualitative directions.

Geometry (OpenFace convention, radians): ``gaze_angle_x`` > 0 toward the image's right,
which is the user's left; ``gaze_angle_y`` > 0 down. Directions are named from the
user's point of view, so a look to the user's right (image left, x < 0) is ``Right``.

Center is an ellipse around where the robot is in this user's gaze angles: found from the
gaze itself (:mod:`helpcue.calibration`, the default: until it is found there is no Center),
or the bundle's robot position plus the session's explicit offset. Outside it, the
direction is the 45° sector of the offset from the centre (while auto calibration still
searches: from the robot's nominal position): ``Right`` covers [-22.5°, 22.5°) measured
from the user's right, counter-clockwise with up positive, then ``UpRight``, ``Up``, ...
``DownRight``. When the face is lost for longer than ``dropout_hold_s`` the direction is
``NO_FACE``.

The analyzer is a small deterministic state machine; :meth:`GazeAnalyzer.state` and
:meth:`GazeAnalyzer.from_state` carry it through a session snapshot.
"""

from __future__ import annotations

import math
from typing import Any

from helpcue.calibration import CenterCalibrator
from helpcue.params import DIRECTIONS, CalibrationParams, GazeAnalyzerParams
from helpcue.snapshots import Fields

__all__ = ["NO_FACE", "SECTORS", "GazeAnalyzer", "classify_direction"]

#: Direction reported while no face has been seen for longer than the dropout hold.
NO_FACE = "None"
#: The eight outer sectors, counter-clockwise from the user's right.
SECTORS: tuple[str, ...] = ("Right", "UpRight", "Up", "UpLeft", "Left", "DownLeft", "Down", "DownRight")
_SECTOR_INDEX = {name: i for i, name in enumerate(SECTORS)}
_SECTOR_DEG = 45.0


def _sector_angle_deg(dx: float, dy: float) -> float:
    """Angle of an offset in degrees in [0, 360): 0 = user's right, 90 = up."""
    return math.degrees(math.atan2(-dy, -dx)) % 360.0


def classify_direction(
    dx: float,
    dy: float,
    params: GazeAnalyzerParams,
    current: str | None = None,
    *,
    center: bool = True,
) -> str:
    """Direction of a gaze offset ``(dx, dy)`` from the calibrated centre (``center=False``:
    no Center is known yet, so only the eight sectors).

    With ``current`` given, hysteresis favours staying in it.
    """
    if center:
        r2 = (dx / params.center_radius_x_rad) ** 2 + (dy / params.center_radius_y_rad) ** 2
        h = params.center_hysteresis
        limit = (1.0 + h) if current == "Center" else (1.0 - h)
        if r2 <= limit * limit:
            return "Center"
    angle = _sector_angle_deg(dx, dy)
    if current is not None and current in _SECTOR_INDEX:
        centre = _SECTOR_INDEX[current] * _SECTOR_DEG
        off = (angle - centre + 180.0) % 360.0 - 180.0
        if abs(off) <= _SECTOR_DEG / 2 + params.sector_hysteresis_deg:
            return current
    return SECTORS[int(((angle + _SECTOR_DEG / 2) % 360.0) // _SECTOR_DEG)]


class GazeAnalyzer:
    """Turns a time-ordered stream of gaze samples into (direction, since) pairs.

    ``since`` is the originating time at which the current direction was first seen
    (the start of its segment), so that durations are not shortened by the dwell time.
    """

    __slots__ = (
        "_cand",
        "_cand_since",
        "_cur",
        "_cur_since",
        "_last_face_t",
        "calibrator",
        "offset_x",
        "offset_y",
        "params",
    )

    def __init__(
        self,
        params: GazeAnalyzerParams,
        *,
        center_offset_x_rad: float = 0.0,
        center_offset_y_rad: float = 0.0,
        calibrator: CenterCalibrator | None = None,
    ) -> None:
        self.params = params
        self.offset_x = center_offset_x_rad
        self.offset_y = center_offset_y_rad
        #: Finds Center from the gaze (auto calibration); None: Center = robot + offset.
        self.calibrator = calibrator
        self._cur = NO_FACE
        self._cur_since = 0.0
        self._cand: str | None = None
        self._cand_since = 0.0
        self._last_face_t: float | None = None

    @property
    def direction(self) -> str:
        return self._cur

    @property
    def since_s(self) -> float:
        return self._cur_since

    @property
    def center(self) -> tuple[float, float] | None:
        """Where Center is in gaze angles (x, y), or None while auto calibration searches."""
        if self.calibrator is not None:
            return self.calibrator.center
        p = self.params
        return (p.robot_x_rad + self.offset_x, p.robot_y_rad + self.offset_y)

    @property
    def center_source(self) -> str:
        """``fixed`` (robot position + explicit offset), ``auto`` (found from the gaze) or
        ``searching`` (auto, not found yet)."""
        if self.calibrator is None:
            return "fixed"
        return "auto" if self.calibrator.center is not None else "searching"

    def update(self, t: float, x: float, y: float, confidence: float, face: bool) -> bool:
        """Consume one sample (originating time ``t``, non-decreasing).

        Returns True when the current direction changed.
        """
        p = self.params
        if not face or confidence < p.min_confidence:
            last = self._last_face_t
            self._cand = None
            if self._cur != NO_FACE and (last is None or t - last > p.dropout_hold_s):
                # The face has been gone for longer than the hold: the look ended when
                # it was last seen.
                self._switch(NO_FACE, last if last is not None else t)
                return True
            return False
        self._last_face_t = t
        before = self._cur
        cal = self.calibrator
        if cal is None:
            d = classify_direction(x - (p.robot_x_rad + self.offset_x), y - (p.robot_y_rad + self.offset_y), p,
                                   self._cur)
        else:
            cal.observe(t, x, y)
            c = cal.center
            if c is None:
                d = classify_direction(x - p.robot_x_rad, y - p.robot_y_rad, p, self._cur, center=False)
            else:
                d = classify_direction(x - c[0], y - c[1], p, self._cur)
        cur = self._cur
        if d == cur:
            self._cand = None
        elif cur == NO_FACE:
            self._switch(d, t)
        else:
            if self._cand != d:
                self._cand = d
                self._cand_since = t
            if t - self._cand_since >= p.min_dwell_s:
                self._switch(d, self._cand_since)
        if p.center_adapt_rate > 0.0 and self._cur == "Center" and cal is None:
            a = p.center_adapt_rate
            m = p.max_center_offset_rad
            self.offset_x = min(m, max(-m, self.offset_x + a * (x - p.robot_x_rad - self.offset_x)))
            self.offset_y = min(m, max(-m, self.offset_y + a * (y - p.robot_y_rad - self.offset_y)))
        return self._cur != before

    def _switch(self, direction: str, since: float) -> None:
        self._cur = direction
        self._cur_since = since
        self._cand = None

    def state(self) -> dict[str, Any]:
        return {
            "cur": self._cur,
            "cur_since": self._cur_since,
            "cand": self._cand,
            "cand_since": self._cand_since,
            "last_face_t": self._last_face_t,
            "offset_x": self.offset_x,
            "offset_y": self.offset_y,
            "calibrator": self.calibrator.state() if self.calibrator is not None else None,
        }

    @classmethod
    def from_state(cls, params: GazeAnalyzerParams, calibration: CalibrationParams, state: Fields,
                   max_time_s: float) -> GazeAnalyzer:
        """The analyzer of a snapshot, every value checked (times in [0, ``max_time_s``])."""
        m = params.max_center_offset_rad if params.center_adapt_rate > 0.0 else 1.0
        limit = max(m, 1.0)
        a = cls(params, center_offset_x_rad=state.real("offset_x", -limit, limit),
                center_offset_y_rad=state.real("offset_y", -limit, limit))
        allowed = (*DIRECTIONS, NO_FACE)
        a._cur = str(state.choice("cur", allowed))
        a._cur_since = state.real("cur_since", 0.0, max_time_s)
        a._cand = state.choice("cand", allowed, optional=True)
        a._cand_since = state.real("cand_since", 0.0, max_time_s)
        a._last_face_t = state.number("last_face_t", 0.0, max_time_s, optional=True)
        if state.data.get("calibrator") is not None:
            a.calibrator = CenterCalibrator.from_state(calibration, params.robot_x_rad, params.robot_y_rad,
                                                       state.child("calibrator"), max_time_s)
        return a
