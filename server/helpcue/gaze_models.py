"""Gaze Classifier: the mutual-gaze and confirmatory-gaze models of the paper.

Directions are grouped into *targets*: ``robot`` (Center), ``task`` (the bundle's task
directions, by default the three Down*), ``away`` (any other direction) and ``none``
(no face). A *look* is a maximal run of one target; its duration ``d`` at time ``t`` is
``t - since``. The models, exactly as the paper states them (``S`` = saturation, 2.5 s;
``B`` = brief, 2.5 s):

* **mutual gaze** — the user redirected their gaze to the robot: the current look is at
  the robot and the previous look was at the task or away. Output ``min(1, d / S)``.
* **confirmatory gaze** — brief looks back and forth between task and robot: the current
  look is at the robot and the previous one was a brief (< B) look at the task, or the
  current look is at the task and the previous one was a brief look at the robot; the
  pattern holds while the current look is itself still brief (d < B). Output
  ``min(1, d / S)`` while it holds.

Otherwise each outputs 0. A value > 0.5 means the pattern is shown (``d`` ≥ 1.25 s).
"""

from __future__ import annotations

from typing import Any

from helpcue.gaze_analyzer import NO_FACE
from helpcue.params import DIRECTIONS, GazeModelParams
from helpcue.snapshots import Fields

__all__ = ["GazeClassifier", "confirmatory_gaze", "mutual_gaze", "target_of"]

ROBOT, TASK, AWAY, NONE = "robot", "task", "away", "none"


def target_of(direction: str, task_directions: tuple[str, ...]) -> str:
    """The target a direction looks at."""
    if direction == "Center":
        return ROBOT
    if direction == NO_FACE:
        return NONE
    return TASK if direction in task_directions else AWAY


def mutual_gaze(current: str, previous: str | None, d_s: float, params: GazeModelParams) -> float:
    """Mutual-gaze output for the current look (``current`` target, ``d_s`` long)."""
    if current == ROBOT and previous in (TASK, AWAY):
        return min(1.0, d_s / params.saturation_s)
    return 0.0


def confirmatory_gaze(
    current: str, previous: str | None, previous_d_s: float, d_s: float, params: GazeModelParams
) -> float:
    """Confirmatory-gaze output for the current look after a ``previous_d_s`` long one."""
    if d_s >= params.brief_s or previous_d_s >= params.brief_s:
        return 0.0
    if (current == ROBOT and previous == TASK) or (current == TASK and previous == ROBOT):
        return min(1.0, d_s / params.saturation_s)
    return 0.0


class GazeClassifier:
    """Tracks looks from the analyzer's (direction, since) and evaluates both models."""

    __slots__ = ("_cur", "_prev", "_prev_d", "_since", "_targets", "params", "task_directions")

    def __init__(self, params: GazeModelParams, task_directions: tuple[str, ...]) -> None:
        self.params = params
        self.task_directions = task_directions
        self._targets = {d: target_of(d, task_directions) for d in (*DIRECTIONS, NO_FACE)}
        self._cur = NONE
        self._since = 0.0
        self._prev: str | None = None
        self._prev_d = 0.0

    def observe(self, direction: str, since_s: float) -> None:
        """Tell the classifier the analyzer's current direction and its start time."""
        target = self._targets[direction]
        if target != self._cur:
            self._prev = self._cur
            self._prev_d = max(0.0, since_s - self._since)
            self._cur = target
            self._since = since_s

    def values(self, t_s: float, robot_speaking: bool = False) -> tuple[float, float]:
        """(mutual, confirmatory) at time ``t_s``."""
        d = max(0.0, t_s - self._since)
        p = self.params
        m = mutual_gaze(self._cur, self._prev, d, p)
        if robot_speaking and p.suppress_mutual_during_robot_speech:
            m = 0.0
        c = confirmatory_gaze(self._cur, self._prev, self._prev_d, d, p)
        return m, c

    def state(self) -> dict[str, Any]:
        return {"cur": self._cur, "since": self._since, "prev": self._prev, "prev_d": self._prev_d}

    @classmethod
    def from_state(
        cls, params: GazeModelParams, task_directions: tuple[str, ...], state: Fields, max_time_s: float
    ) -> GazeClassifier:
        """The classifier of a snapshot, every value checked (times in [0, ``max_time_s``])."""
        g = cls(params, task_directions)
        targets = (ROBOT, TASK, AWAY, NONE)
        g._cur = str(state.choice("cur", targets))
        g._since = state.real("since", 0.0, max_time_s)
        g._prev = state.choice("prev", targets, optional=True)
        g._prev_d = state.real("prev_d", 0.0, max_time_s)
        return g
