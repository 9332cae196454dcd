"""Automatic calibration of Center on hand-built tracks, and on real ones.

The hand-built users look at the robot and the task the way OpenFace reports people who
face a camera: everything shifted down by +0.35 rad (DESIGN.md), the task a further 0.45
rad below the robot; the camera above or below the robot's face shifts both again. With
noise and blinks. The calibration must find the robot within ``TOLERANCE_RAD`` and give
mutual gaze where the user looks at it; a user who never looks at the robot must never
get a Center (mutual gaze stays 0).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpcue.inputs import GazeSample
from helpcue.openface import read_openface_csv
from helpcue.params import CalibrationParams, EngineParams
from helpcue.session import SessionState, Tick
from helpcue_export.shared_data import shared_data_dir

TOLERANCE_RAD = 0.05
BIAS_Y = 0.35
FACSVATAR = shared_data_dir() / "openface" / "FACSvatar_2people_60fps_p0_clean.csv"


def track(segments: list[tuple[tuple[float, float], float]], *, seed: int = 0, rate_hz: float = 30.0,
          noise_rad: float = 0.03, blink_every_s: float = 4.0) -> list[GazeSample]:
    """Samples looking at each (x, y) for the given seconds, with noise and blinks."""
    rng = np.random.default_rng(seed)
    out: list[GazeSample] = []
    t0 = 0.0
    for (x, y), dur in segments:
        for i in range(round(dur * rate_hz)):
            t = round(t0 + i / rate_hz, 6)
            blink = (t % blink_every_s) < 0.15
            out.append(GazeSample(t_s=t, gaze_angle_x=float(x + rng.normal(0, noise_rad)),
                                  gaze_angle_y=float(y + rng.normal(0, noise_rad)), confidence=0.2 if blink else 0.95,
                                  face=not blink))
        t0 += dur
    return out


def run(samples: list[GazeSample], params: EngineParams | None = None) -> list[Tick]:
    s = SessionState(params or EngineParams())
    for g in samples:
        s.push_gaze(g)
    return s.collect(samples[-1].t_s)


def building(robot: tuple[float, float], task: tuple[float, float], minutes: float = 1.0) -> list[GazeSample]:
    """Mostly the task, looking up at the robot now and then (as the paper's users do)."""
    segs: list[tuple[tuple[float, float], float]] = []
    while sum(d for _, d in segs) < minutes * 60:
        segs += [(task, 6.0), (robot, 3.0), (task, 4.0), (robot, 1.5)]
    return track(segs)


@pytest.mark.parametrize(("name", "robot"), [
    ("camera on the robot's face", (0.02, BIAS_Y)),
    ("camera above the face", (0.0, BIAS_Y + 0.12)),
    ("camera below the face", (-0.03, BIAS_Y - 0.15)),
    ("unbiased estimator", (0.0, 0.0)),
])
def test_center_is_found_where_the_user_looks_at_the_robot(name: str, robot: tuple[float, float]) -> None:
    task = (robot[0], robot[1] + 0.45)
    ticks = run(building(robot, task))
    last = ticks[-1]
    assert last.center_source == "auto" and last.center is not None, name
    assert abs(last.center[0] - robot[0]) < TOLERANCE_RAD and abs(last.center[1] - robot[1]) < TOLERANCE_RAD
    found = next(t.t_s for t in ticks if t.center_source == "auto")
    assert found <= 20.0  # within the first robot looks
    # Mutual gaze where the user looks at the robot after the task (from the second cycle on).
    after = [t for t in ticks if t.t_s > 20.0]
    assert any(t.mutual_gaze > 0.5 for t in after)
    in_task = [t for t in after if t.gaze_direction in ("Down", "DownLeft", "DownRight")]
    assert in_task and all(t.mutual_gaze == 0.0 for t in in_task)
    assert {t.gaze_direction for t in after if t.mutual_gaze > 0} == {"Center"}


@pytest.mark.parametrize(("name", "segments"), [
    ("only the task", [((0.0, BIAS_Y + 0.45), 60.0)]),
    ("the task and the picture beside it", [((0.0, BIAS_Y + 0.45), 8.0), ((-0.45, BIAS_Y + 0.3), 4.0)] * 5),
    ("away to the sides", [((0.55, BIAS_Y), 5.0), ((-0.55, BIAS_Y - 0.1), 5.0)] * 6),
    ("the task, and up at the ceiling briefly", [((0.0, BIAS_Y + 0.45), 12.0), ((0.0, -0.6), 0.8)] * 5),
])
def test_a_user_who_never_looks_at_the_robot_gets_no_center(name: str,
                                                             segments: list[tuple[tuple[float, float], float]]) -> None:
    ticks = run(track(segments))
    assert all(t.center_source == "searching" and t.center is None for t in ticks), name
    assert all(t.mutual_gaze == 0.0 and t.confirmatory_gaze == 0.0 for t in ticks)
    assert "Center" not in {t.gaze_direction for t in ticks}


def test_with_two_places_in_the_region_the_upper_one_is_the_robot() -> None:
    """A task close under the robot (0.3 rad) falls inside the region too; the robot is above."""
    robot, task = (0.0, 0.05), (0.0, 0.35)
    ticks = run(building(robot, task))
    assert ticks[-1].center is not None and abs(ticks[-1].center[1] - robot[1]) < TOLERANCE_RAD


def test_hysteresis_keeps_center_through_small_drift() -> None:
    robot = (0.0, BIAS_Y)
    segs = [((0.0, BIAS_Y + 0.45), 5.0), (robot, 4.0), ((0.0, BIAS_Y + 0.45), 5.0), ((0.02, BIAS_Y + 0.02), 4.0)] * 4
    ticks = run(track(segs, noise_rad=0.01))
    centers = {t.center for t in ticks if t.center is not None}
    assert len(centers) <= 2  # set once, perhaps refined once; never following every wobble


def test_snapshot_mid_calibration_continues_identically() -> None:
    samples = building((0.0, BIAS_Y), (0.0, BIAS_Y + 0.45), minutes=0.5)
    whole = run(samples)
    s = SessionState(EngineParams())
    first = [g for g in samples if g.t_s <= 7.0]
    for g in first:
        s.push_gaze(g)
    a = s.collect(7.0)
    state = json.loads(s.snapshot())
    assert state["analyzer"]["calibrator"]["cells"]
    r = SessionState.restore(EngineParams(), s.snapshot())
    for g in samples[len(first):]:
        r.push_gaze(g)
    b = r.collect(samples[-1].t_s)
    assert [(t.t_s, t.mutual_gaze, t.center) for t in a + b] == [(t.t_s, t.mutual_gaze, t.center) for t in whole]


def test_fixed_center_from_an_offset_or_the_bundle() -> None:
    samples = building((0.0, BIAS_Y), (0.0, BIAS_Y + 0.45), minutes=0.3)
    s = SessionState(EngineParams(), center_offset_y_rad=BIAS_Y)  # an explicit offset: fixed
    for g in samples:
        s.push_gaze(g)
    ticks = s.collect(samples[-1].t_s)
    assert {t.center_source for t in ticks} == {"fixed"} and ticks[0].center == (0.0, BIAS_Y)
    assert any(t.mutual_gaze > 0.5 for t in ticks)
    fixed = run(samples, EngineParams(calibration=CalibrationParams(mode="fixed")))
    assert {t.center_source for t in fixed} == {"fixed"}
    assert "Center" not in {t.gaze_direction for t in fixed}  # (0, 0) is nowhere near this user's robot


@pytest.mark.skipif(not FACSVATAR.is_file(), reason=f"needs {FACSVATAR} (LGPL-3.0: not vendored)")
def test_center_is_found_on_a_real_openface_track() -> None:
    """A real person in conversation (OpenFace 2.0, facing the partner): found, at the
    dominant fixation, and most ticks are Center."""
    gaze = read_openface_csv(FACSVATAR)
    ticks = run(list(gaze))
    found = [t for t in ticks if t.center_source == "auto"]
    assert found and found[0].t_s <= 10.0
    c = ticks[-1].center
    assert c is not None and 0.15 < c[1] < 0.45  # OpenFace's vertical bias, not 0
    assert sum(t.gaze_direction == "Center" for t in found) > 0.5 * len(found)


def test_center_never_jumps_down_to_the_task() -> None:
    """Found on the robot, then minutes at a task close enough to lie in the region: the
    robot's cluster falls below its share, the task's grows, and Center stays put."""
    robot, task = (0.0, 0.0), (0.0, 0.45)
    ticks = run(track([(robot, 5.0), (task, 150.0), (robot, 2.0), (task, 30.0)]))
    found = [t for t in ticks if t.center is not None]
    assert found and found[0].t_s <= 6.0
    assert all(abs(t.center[1] - robot[1]) < TOLERANCE_RAD for t in found if t.center is not None)
