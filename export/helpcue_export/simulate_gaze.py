"""Gaze part of the session simulator: fixations per need level, rendered at camera rate.

The simulated user's gaze is a sequence of fixations on targets (robot, task, picture,
pouch, elsewhere). Each next target is drawn from the current need level's target
distribution, with re-fixating the current target down-weighted (which gives the
paper's back-and-forth looks); each fixation lasts a lognormal time whose median depends
on level and target. Intervals in which the user looks at the robot for a reason
(asking it, listening to it) are laid over the sequence. The angles are then what an
estimator like OpenFace reports: the true direction plus a per-participant bias, AR(1)
and white noise, blinks (a downward dip), low-confidence runs and dropouts
(``face=False``). Head pose follows a share of the gaze, smoothed. See ``docs/simulator.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.signal import lfilter

from helpcue_export.simulate_params import N_TARGETS, SimulatorParams

__all__ = ["GazeTrack", "simulate_gaze"]

FloatArray = npt.NDArray[np.float64]
ROBOT, TASK, PICTURE, POUCH, ELSEWHERE = range(N_TARGETS)  # indices into TARGETS
#: Index of need level "2" in helpcue.recordings.labels.LEVELS (flow, 0, 1, 2, 3).
_LEVEL_2 = 3


@dataclass(frozen=True)
class GazeTrack:
    """Per-sample columns of a simulated gaze stream (``target`` is the true target index)."""

    t_s: FloatArray
    gaze_angle_x: FloatArray
    gaze_angle_y: FloatArray
    pose_rx: FloatArray
    pose_ry: FloatArray
    pose_rz: FloatArray
    confidence: FloatArray
    face: npt.NDArray[np.bool_]
    target: npt.NDArray[np.int8]


def _fixations(
    levels: npt.NDArray[np.int8], duration_s: float, glance_scale: float, p: SimulatorParams, rng: np.random.Generator
) -> tuple[FloatArray, npt.NDArray[np.int8], FloatArray, list[tuple[float, float]]]:
    """Fixation starts, targets and centres (n x 2), and dropout intervals during far looks."""
    centres = p.target_xy_rad()
    target_p = np.array(p.fixation_target_p)
    medians = np.array(p.fixation_median_s)
    refix = np.array(p.refixation_weight)
    spread = np.array(p.target_spread_rad)
    starts: list[float] = []
    targets: list[int] = []
    xy: list[tuple[float, float]] = []
    drops: list[tuple[float, float]] = []
    t, cur = 0.0, TASK
    while t < duration_s:
        lv = int(levels[min(int(t), levels.shape[0] - 1)])
        w = target_p[lv].copy()
        w[cur] *= refix[cur]
        cur = int(rng.choice(N_TARGETS, p=w / w.sum()))
        d = max(p.fixation_min_s, medians[lv, cur] * glance_scale * math.exp(p.fixation_log_sd * rng.standard_normal()))
        if cur == ELSEWHERE:
            cx, cy = p.elsewhere_xy_rad[int(rng.integers(len(p.elsewhere_xy_rad)))]
            if rng.random() < p.elsewhere_dropout_p:
                drops.append((t + 0.2 * d, t + d))
        else:
            cx, cy = centres[cur]
        starts.append(t)
        targets.append(cur)
        xy.append((cx + spread[cur, 0] * rng.standard_normal(), cy + spread[cur, 1] * rng.standard_normal()))
        t += d
    return np.array(starts), np.array(targets, dtype=np.int8), np.array(xy).reshape(-1, 2), drops


def _ar1(n: int, sd: float, rho: float, rng: np.random.Generator) -> FloatArray:
    """Stationary AR(1) noise with standard deviation ``sd``."""
    e = rng.standard_normal(n)
    e[0] /= math.sqrt(1.0 - rho * rho) if rho < 1.0 else 1.0
    out: FloatArray = lfilter([sd * math.sqrt(1.0 - rho * rho)], [1.0, -rho], e)
    return out


def _lowpass(x: FloatArray, alpha: float) -> FloatArray:
    """First-order low-pass starting at ``x[0]``."""
    if x.size == 0:
        return x
    out, _ = lfilter([alpha], [1.0, alpha - 1.0], x, zi=[x[0] * (1.0 - alpha)])
    result: FloatArray = out
    return result


def _mask(t: FloatArray, intervals: Sequence[tuple[float, float]]) -> npt.NDArray[np.bool_]:
    m = np.zeros(t.shape, dtype=bool)
    for a, b in intervals:
        m[np.searchsorted(t, a) : np.searchsorted(t, b)] = True
    return m


def _events(rate_per_min: float, duration_s: float, rng: np.random.Generator) -> FloatArray:
    n = int(rng.poisson(rate_per_min * duration_s / 60.0))
    out: FloatArray = np.sort(rng.uniform(0.0, duration_s, n))
    return out


def simulate_gaze(
    levels: npt.NDArray[np.int8],
    duration_s: float,
    robot_looks: Sequence[tuple[float, float]],
    *,
    bias_xy_rad: tuple[float, float],
    glance_scale: float,
    roll_rad: float,
    params: SimulatorParams,
    rng: np.random.Generator,
) -> GazeTrack:
    """Render one participant's gaze at ``params.camera_rate_hz``.

    ``levels`` holds the level index for each whole second; ``robot_looks`` are
    intervals in which the user looks at the robot whatever the level says.
    """
    p = params
    n = round(duration_s * p.camera_rate_hz)
    t = np.arange(n, dtype=np.float64) / p.camera_rate_hz
    starts, targets, xy, far_drops = _fixations(levels, duration_s, glance_scale, p, rng)
    idx = np.searchsorted(starts, t, side="right") - 1
    target = targets[idx].copy()
    gx, gy = xy[idx, 0].copy(), xy[idx, 1].copy()
    spread = p.target_spread_rad[ROBOT]
    for a, b in robot_looks:
        sl = slice(int(np.searchsorted(t, a)), int(np.searchsorted(t, b)))
        target[sl] = ROBOT
        gx[sl] = p.robot_xy_rad[0] + spread[0] * rng.standard_normal()
        gy[sl] = p.robot_xy_rad[1] + spread[1] * rng.standard_normal()
    lv = levels[np.minimum(t.astype(np.int64), levels.shape[0] - 1)]

    # Head pose: a share of the true gaze, plus the level-2 turn toward the picture, smoothed.
    alpha = 1.0 - math.exp(-1.0 / (p.camera_rate_hz * p.head_tau_s)) if p.head_tau_s > 0 else 1.0
    head_x = p.head_share * gx + np.where(lv == _LEVEL_2, p.level2_head_toward_picture * p.picture_xy_rad[0], 0.0)
    head_y = p.head_share * gy
    pose_ry = -_lowpass(head_x, alpha) + p.head_noise_sd_rad * rng.standard_normal(n)
    pose_rx = _lowpass(head_y, alpha) + p.head_noise_sd_rad * rng.standard_normal(n)
    pose_rz = roll_rad + p.head_noise_sd_rad * rng.standard_normal(n)

    # What the estimator reports.
    ax = gx + bias_xy_rad[0] + _ar1(n, p.noise_ar_sd_rad, p.noise_ar_rho, rng)
    ay = gy + bias_xy_rad[1] + _ar1(n, p.noise_ar_sd_rad, p.noise_ar_rho, rng)
    ax += p.noise_white_sd_rad * rng.standard_normal(n)
    ay += p.noise_white_sd_rad * rng.standard_normal(n)
    conf = np.clip(p.confidence_mean + p.confidence_sd * rng.standard_normal(n), 0.0, 0.98)

    blinks = [(s, s + rng.uniform(*p.blink_s)) for s in _events(p.blink_per_min, duration_s, rng)]
    m = _mask(t, blinks)
    ay[m] += p.blink_drop_y_rad
    conf[m] -= 0.15
    low = [(s, s + rng.uniform(*p.low_conf_s)) for s in _events(p.low_conf_per_min, duration_s, rng)]
    m = _mask(t, low)
    conf[m] = rng.uniform(*p.low_conf_range, int(m.sum()))
    ax[m] += 2.0 * p.noise_white_sd_rad * rng.standard_normal(int(m.sum()))
    ay[m] += 2.0 * p.noise_white_sd_rad * rng.standard_normal(int(m.sum()))
    drops = [
        (s, s + p.dropout_median_s * math.exp(p.dropout_log_sd * rng.standard_normal()))
        for s in _events(p.dropout_per_min, duration_s, rng)
    ]
    lost = _mask(t, drops + far_drops)
    face = ~lost
    conf[lost] = rng.uniform(0.0, 0.3, int(lost.sum()))
    zero = np.zeros(n)
    cols = [np.where(face, np.clip(c, -math.pi, math.pi), zero) for c in (ax, ay, pose_rx, pose_ry, pose_rz)]
    return GazeTrack(
        t_s=_rounded(t, 6),
        gaze_angle_x=_rounded(cols[0], 5),
        gaze_angle_y=_rounded(cols[1], 5),
        pose_rx=_rounded(cols[2], 5),
        pose_ry=_rounded(cols[3], 5),
        pose_rz=_rounded(cols[4], 5),
        confidence=_rounded(np.clip(conf, 0.0, 1.0), 3),
        face=face,
        target=target,
    )


def _rounded(x: FloatArray, decimals: int) -> FloatArray:
    """Rounded values: short, exact decimal forms in the written CSV files."""
    return np.round(x, decimals).astype(np.float64)
