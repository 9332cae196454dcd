"""The gaze rules on hand-built timelines: exact values at known times."""

from __future__ import annotations

import math

import pytest
from helpcue.gaze_analyzer import NO_FACE, GazeAnalyzer, classify_direction
from helpcue.gaze_models import GazeClassifier
from helpcue.inputs import GazeSample
from helpcue.params import CalibrationParams, EngineParams, GazeAnalyzerParams, GazeModelParams
from helpcue.session import SessionState

ROBOT = (0.0, 0.0)
TASK = (0.0, 0.45)
AWAY = (0.0, -0.5)
P = GazeAnalyzerParams(min_dwell_s=0.0)
#: The paper's rules with Center where the robot is (automatic calibration is tested in
#: test_calibration.py).
FIXED = CalibrationParams(mode="fixed")


def timeline(*segments: tuple[tuple[float, float], float], rate_hz: float = 30.0) -> list[GazeSample]:
    """Samples at ``rate_hz`` looking at each (x, y) for the given seconds."""
    out: list[GazeSample] = []
    t0 = 0.0
    for (x, y), dur in segments:
        n = round(dur * rate_hz)
        out += [GazeSample(t_s=round(t0 + i / rate_hz, 9), gaze_angle_x=x, gaze_angle_y=y) for i in range(n)]
        t0 += dur
    return out


def run(samples: list[GazeSample], params: EngineParams | None = None) -> dict[float, tuple[float, float, str]]:
    s = SessionState(params or EngineParams(gaze_analyzer=P, calibration=FIXED))
    for x in samples:
        s.push_gaze(x)
    return {round(t.t_s, 6): (t.mutual_gaze, t.confirmatory_gaze, t.gaze_direction) for t in s.collect(samples[-1].t_s)}


@pytest.mark.parametrize(
    ("xy", "expected"),
    [
        ((0.0, 0.0), "Center"),
        ((0.0, 0.45), "Down"),
        ((-0.4, 0.3), "DownRight"),
        ((0.4, 0.3), "DownLeft"),
        ((0.0, -0.4), "Up"),
        ((-0.4, 0.0), "Right"),
        ((0.4, 0.0), "Left"),
        ((0.3, -0.3), "UpLeft"),
        ((-0.3, -0.3), "UpRight"),
    ],
)
def test_nine_directions_from_the_users_point_of_view(xy: tuple[float, float], expected: str) -> None:
    assert classify_direction(*xy, GazeAnalyzerParams()) == expected


def test_hysteresis_keeps_the_current_direction_near_a_boundary() -> None:
    p = GazeAnalyzerParams()
    edge = p.center_radius_x_rad * 1.05  # just outside the ellipse
    assert classify_direction(edge, 0.0, p) == "Left"
    assert classify_direction(edge, 0.0, p, current="Center") == "Center"
    # 25° below the user's right: Right's sector ends at 22.5°, hysteresis adds 5°
    dx, dy = -math.cos(math.radians(25)), math.sin(math.radians(25))
    assert classify_direction(dx, dy, p) == "DownRight"
    assert classify_direction(dx, dy, p, current="Right") == "Right"


def test_mutual_gaze_is_min_1_d_over_2_5_after_a_redirect_to_the_robot() -> None:
    v = run(timeline((TASK, 3.0), (ROBOT, 4.0)))
    assert v[2.9][0] == 0.0  # looking at the task
    assert v[3.0][0] == 0.0  # d = 0
    assert v[4.0][0] == pytest.approx(1.0 / 2.5)
    assert v[4.2][0] < 0.5 < v[4.3][0]  # the pattern is shown from d = 1.25 s on
    assert v[5.5][0] == pytest.approx(1.0)
    assert v[6.9][0] == 1.0
    assert v[4.0][2] == "Center"


def test_no_mutual_gaze_without_a_redirect() -> None:
    v = run(timeline((ROBOT, 3.0)))
    assert all(m == 0.0 for m, _, _ in v.values())


def test_confirmatory_gaze_needs_brief_looks_both_ways() -> None:
    # brief task look (1 s) then robot: confirmatory rises while the robot look is brief
    v = run(timeline((AWAY, 2.0), (TASK, 1.0), (ROBOT, 3.0)))
    assert v[3.0][1] == 0.0
    assert v[4.0][1] == pytest.approx(0.4)
    assert v[4.5][1] == pytest.approx(0.6)
    assert v[5.4][1] == pytest.approx(0.96)
    assert v[5.5][1] == 0.0  # the robot look is no longer brief (d = 2.5 s)
    # mutual gaze holds meanwhile
    assert v[5.5][0] == 1.0
    # robot → task after a brief robot look
    v = run(timeline((TASK, 3.0), (ROBOT, 1.0), (TASK, 2.0)))
    assert v[4.5][1] == pytest.approx(0.2)
    assert v[4.5][0] == 0.0


def test_a_long_previous_look_is_not_confirmatory() -> None:
    v = run(timeline((TASK, 3.0), (ROBOT, 2.0)))
    assert v[4.0][1] == 0.0  # previous task look lasted 3 s ≥ 2.5 s


def test_dwell_backdates_the_segment_start() -> None:
    p = EngineParams(gaze_analyzer=GazeAnalyzerParams(min_dwell_s=0.2), calibration=FIXED)
    v = run(timeline((TASK, 3.0), (ROBOT, 3.0)), p)
    assert v[3.1][2] == "Down"  # not yet confirmed
    assert v[3.2][2] == "Center"
    assert v[4.0][0] == pytest.approx(0.4)  # d counted from 3.0 s, not 3.2 s


def test_face_dropouts_shorter_than_the_hold_keep_the_direction() -> None:
    a = GazeAnalyzer(GazeAnalyzerParams(min_dwell_s=0.0, dropout_hold_s=0.5))
    a.update(0.0, *TASK, 1.0, True)
    a.update(0.3, 0.0, 0.0, 0.0, False)
    assert a.direction == "Down"
    a.update(0.6, 0.0, 0.0, 0.0, False)
    assert a.direction == NO_FACE
    assert a.since_s == 0.0  # the look ended when the face was last seen
    a.update(0.7, *TASK, 0.9, True)
    assert (a.direction, a.since_s) == ("Down", 0.7)


def test_low_confidence_counts_as_no_face() -> None:
    a = GazeAnalyzer(GazeAnalyzerParams(min_dwell_s=0.0, min_confidence=0.5, dropout_hold_s=0.0))
    a.update(0.0, *TASK, 1.0, True)
    a.update(0.1, *ROBOT, 0.2, True)
    assert a.direction == NO_FACE


def test_center_calibration_offset_moves_center() -> None:
    a = GazeAnalyzer(GazeAnalyzerParams(min_dwell_s=0.0), center_offset_x_rad=0.3)
    a.update(0.0, 0.3, 0.0, 1.0, True)
    assert a.direction == "Center"
    a.update(0.1, 0.0, 0.0, 1.0, True)
    assert a.direction == "Right"


def test_robot_speech_suppresses_mutual_gaze_when_the_bundle_says_so() -> None:
    g = GazeClassifier(GazeModelParams(suppress_mutual_during_robot_speech=True), ("Down",))
    g.observe("Down", 0.0)
    g.observe("Center", 2.0)
    mutual, confirmatory = g.values(3.0, robot_speaking=True)
    assert mutual == 0.0
    assert confirmatory == pytest.approx(0.4)
    assert g.values(3.0, robot_speaking=False)[0] == pytest.approx(0.4)
    g = GazeClassifier(GazeModelParams(), ("Down",))
    g.observe("Down", 0.0)
    g.observe("Center", 2.0)
    assert g.values(3.0, robot_speaking=True)[0] == pytest.approx(0.4)  # the paper's model ignores it
