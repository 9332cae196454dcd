"""Parameters of the session simulator, with where each number comes from.

Every number is either taken from the paper (Wilson, Aung, Boucher, "Enabling a Social
Robot to Process Social Cues to Detect when to Help a User", Evaluation section) or is
our own assumption; ``docs/simulator.md`` lists which is which. Units are in the names
(``_s`` seconds, ``_rad`` radians, ``_hz`` per second, ``_per_min`` per minute).

Level-indexed tuples follow :data:`helpcue.recordings.labels.LEVELS` = (flow, 0, 1, 2, 3).
Target-indexed tuples follow :data:`TARGETS` = (robot, task, picture, pouch, elsewhere).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from helpcue.errors import ParameterError

from helpcue_export.scenarios import SIMULATED_SCENARIOS

__all__ = ["N_LEVELS", "N_TARGETS", "SPEAKING_SCENARIOS", "TARGETS", "SimulatorParams"]

#: What the simulated user can look at. "task" is the Lego structure on the table.
TARGETS: tuple[str, ...] = ("robot", "task", "picture", "pouch", "elsewhere")
N_TARGETS = len(TARGETS)
N_LEVELS = 5
#: The scenarios of participants who speak, in the order of ``SimulatorParams.scenario_share``
#: (``helpcue_export.scenarios``; the silent ones are ``never_speaks``).
SPEAKING_SCENARIOS: tuple[str, ...] = tuple(s for s in SIMULATED_SCENARIOS if s != "never_speaks")

_Row = tuple[float, float, float, float, float]


@dataclass(frozen=True, kw_only=True)
class SimulatorParams:
    """Every parameter of the generative session model (defaults: the paper's study)."""

    # --- session length: paper "7 minutes with a standard deviation of 4.2 minutes",
    # 146.2 min over 21 participants. Lognormal with that mean and sd (our choice of family).
    duration_mean_s: float = 7.0 * 60.0
    duration_sd_s: float = 4.2 * 60.0
    duration_min_s: float = 60.0
    #: Share of participants who never speak (paper: 4 of 21); assigned by stratification.
    never_speaker_share: float = 4.0 / 21.0

    # --- need-level process: semi-Markov over (flow, 0, 1, 2, 3). Embedded jump chain rows
    # (no self-jumps) and lognormal sojourn times. Our assumption, tuned so that cohorts of
    # 21 give about the paper's 74.3 of 146.2 min outside Flow and its average help of 0.32
    # (Flow counted -1, the paper's validity analysis); measured: docs/simulator.md, sec. 6.
    level_jumps: tuple[_Row, _Row, _Row, _Row, _Row] = (
        (0.00, 0.65, 0.35, 0.00, 0.00),  # flow -> mostly 0, "the transition from Flow to level 1"
        (0.25, 0.00, 0.75, 0.00, 0.00),  # 0
        (0.30, 0.00, 0.00, 0.55, 0.15),  # 1
        (0.30, 0.00, 0.20, 0.00, 0.50),  # 2
        (0.45, 0.00, 0.15, 0.40, 0.00),  # 3: after the robot's help
    )
    level_median_s: _Row = (37.0, 3.0, 7.0, 22.0, 12.0)
    level_log_sd: _Row = (0.6, 0.5, 0.5, 0.6, 0.5)
    #: A level-3 span is long enough to ask and be answered (s).
    level3_min_s: float = 6.0
    #: Every participant who speaks asks the robot at least once (paper: 17 of 21 spoke to
    #: it; the pouch hid a piece "to increase the chances that the participant would speak
    #: to the robot"): without a level-3 span, the end of the longest level-2 (else 1, else
    #: any) span becomes one.
    speakers_ask_at_least_once: bool = True
    #: Probability that a session starts in each level.
    level_start: _Row = (0.7, 0.0, 0.3, 0.0, 0.0)
    #: Participant "struggle" z (normal, sd, stratified): flow sojourns scale by exp(-0.6 z), need
    #: sojourns by exp(0.25 z), jumps back to flow by exp(-0.5 z). Correlated with the
    #: participant's log duration (those who struggle take longer; our assumption).
    struggle_sd: float = 0.5
    struggle_duration_corr: float = 0.5
    struggle_flow_coef: float = 0.6
    struggle_need_coef: float = 0.25
    struggle_exit_coef: float = 0.5

    # --- gaze geometry, OpenFace angles (rad; camera on the robot; x > 0 image right =
    # user's left; y > 0 down). From the paper's Fig. 3 layout; exact values ours.
    robot_xy_rad: tuple[float, float] = (0.0, 0.0)
    task_xy_rad: tuple[float, float] = (0.0, 0.45)
    picture_xy_rad: tuple[float, float] = (-0.40, 0.30)  # on the user's right
    pouch_xy_rad: tuple[float, float] = (0.40, 0.30)  # on the user's left
    #: "Elsewhere" fixation points: up and far to the sides (all beyond +-0.35 rad).
    elsewhere_xy_rad: tuple[tuple[float, float], ...] = (
        (0.0, -0.45),
        (0.55, -0.40),
        (-0.55, -0.40),
        (0.75, -0.05),
        (-0.75, -0.05),
    )
    #: Spread of fixation points within each target (x, y sd), rad.
    target_spread_rad: tuple[tuple[float, float], ...] = (
        (0.04, 0.03),
        (0.10, 0.05),
        (0.05, 0.05),
        (0.04, 0.04),
        (0.08, 0.08),
    )

    # --- gaze behaviour per level: next-fixation target probabilities (rows: levels) and
    # median fixation durations (s, rows: levels, columns: targets). The paper's label
    # definitions give the shape (level 1: around the table, picture<->structure; level 2:
    # structure<->image; level 3: seeks the robot); the numbers are ours.
    fixation_target_p: tuple[_Row, _Row, _Row, _Row, _Row] = (
        (0.03, 0.80, 0.10, 0.02, 0.05),
        (0.04, 0.70, 0.08, 0.03, 0.15),
        (0.07, 0.45, 0.30, 0.08, 0.10),
        (0.03, 0.45, 0.45, 0.04, 0.03),
        (0.40, 0.35, 0.15, 0.05, 0.05),
    )
    fixation_median_s: tuple[_Row, _Row, _Row, _Row, _Row] = (
        (0.8, 4.0, 1.2, 0.8, 1.0),
        (0.8, 3.5, 1.2, 0.8, 1.8),
        (0.9, 1.8, 1.4, 1.0, 1.2),
        (0.8, 1.6, 1.8, 1.0, 1.0),
        (1.8, 1.3, 1.2, 0.8, 0.8),
    )
    fixation_log_sd: float = 0.5
    fixation_min_s: float = 0.15
    #: Weight of re-fixating the current target (1 = no alternation preference).
    refixation_weight: _Row = (0.2, 0.5, 0.2, 0.2, 0.2)
    #: Participant glance-rate effect: all fixation durations scale by exp(N(0, sd)).
    glance_rate_log_sd: float = 0.3
    #: Level 2: "orient their body towards the images": head yaw offset toward the
    #: picture, as a share of the picture's x angle.
    level2_head_toward_picture: float = 0.3

    # --- estimator: per-participant bias (a Center calibration removes it), AR(1) noise
    # plus white noise per axis, all rad. "A few degrees" (our reading of landmark gaze).
    bias_sd_rad: float = 0.05
    noise_ar_sd_rad: float = 0.035
    noise_ar_rho: float = 0.9
    noise_white_sd_rad: float = 0.02
    camera_rate_hz: float = 30.0
    #: Head follows gaze by this share (pose_Rx = k*y, pose_Ry = -k*x), smoothed over tau.
    head_share: float = 0.5
    head_tau_s: float = 0.3
    head_noise_sd_rad: float = 0.02
    confidence_mean: float = 0.95
    confidence_sd: float = 0.02
    blink_per_min: float = 17.0
    blink_s: tuple[float, float] = (0.1, 0.25)
    blink_drop_y_rad: float = 0.15
    dropout_per_min: float = 0.8
    dropout_median_s: float = 0.5
    dropout_log_sd: float = 0.8
    #: Extra chance that a fixation "elsewhere" loses the face (far head turns).
    elsewhere_dropout_p: float = 0.25
    low_conf_per_min: float = 0.5
    low_conf_s: tuple[float, float] = (1.0, 3.0)
    low_conf_range: tuple[float, float] = (0.45, 0.75)

    # --- speech. Self-talk rates per level (utterances per minute, times talkativeness)
    # and kind mix (columns: help_request, clarification, uncertainty, acknowledgement,
    # statement). Ours, shaped by the paper's definitions (level 3 = verbal request).
    talk_rate_per_min: _Row = (0.8, 0.5, 1.5, 2.0, 0.0)
    talk_kind_p: tuple[_Row, _Row, _Row, _Row, _Row] = (
        (0.00, 0.00, 0.10, 0.30, 0.60),
        (0.00, 0.00, 0.30, 0.00, 0.70),
        (0.00, 0.10, 0.55, 0.00, 0.35),
        (0.00, 0.15, 0.60, 0.00, 0.25),
        (0.00, 0.00, 0.60, 0.10, 0.30),
    )
    talkativeness_log_sd: float = 0.5
    speaking_rate_words_per_s: float = 2.6
    speaking_rate_sd: float = 0.3
    speech_onset_s: float = 0.2
    #: Level 3 exchange: the user looks at the robot for this long before asking...
    request_lead_gaze_s: tuple[float, float] = (0.3, 1.2)
    #: ...asks with a help_request (else a clarification) ...
    request_help_p: float = 0.65
    #: ... the Wizard-of-Oz robot answers after a latency, for a lognormal duration ...
    robot_latency_s: tuple[float, float] = (1.0, 3.0)
    robot_reply_median_s: float = 3.0
    robot_reply_log_sd: float = 0.4
    #: ... and the user acknowledges with this probability.
    acknowledge_p: float = 0.6
    #: Unprompted robot encouragement ("everything looks good so far"), outside level 3.
    encouragement_per_min: float = 0.5
    encouragement_median_s: float = 2.0
    #: Chance that the user looks at the robot while it speaks (what makes mutual gaze ambiguous).
    look_at_speaking_robot_p: float = 0.75

    # --- conversation scenarios (helpcue_export.scenarios, docs/simulator.md §3b): all ours.
    #: Shares of the speaking participants in each scenario, in the order of
    #: SPEAKING_SCENARIOS (sparse, dense, calm_runs, retracted, silence_after_request,
    #: calm_only); assigned by largest remainder, so a cohort holds them exactly.
    #: (never_speaks is the paper's never_speaker_share.) All sparse = the paper's lab alone.
    scenario_share: tuple[float, float, float, float, float, float] = (1 / 6, 1 / 6, 1 / 6, 1 / 6, 1 / 6, 1 / 6)
    #: Dense talk and calm runs: the pause from one utterance's end to the next's start (s).
    dense_pause_s: tuple[float, float] = (2.0, 5.0)
    #: Calm runs: remarks per run (inclusive) and the quiet between runs (s).
    calm_run_len: tuple[int, int] = (3, 8)
    calm_run_quiet_s: tuple[float, float] = (6.0, 20.0)
    #: Retracted requests: "never mind" (before the robot answers) with this probability,
    #: this long after the request (s); else a thank-you this long after the robot's reply.
    retract_p: float = 0.5
    retract_after_s: tuple[float, float] = (0.6, 1.5)
    thanks_after_reply_s: tuple[float, float] = (0.2, 0.8)
    #: Silence after a request: after the reply, nothing for the rest of the need and this long (s).
    silence_after_request_s: tuple[float, float] = (35.0, 80.0)
    #: Calm-only talk: the pause between remarks is this minimum plus an exponential of this mean (s).
    calm_only_pause_min_s: float = 2.0
    calm_only_pause_mean_s: float = 6.0
    #: Kinds of the conversation scenarios' talk: (acknowledgement, statement) in calm time,
    #: (clarification, uncertainty) in need time.
    conversation_calm_kind_p: tuple[float, float] = (0.3, 0.7)
    conversation_help_kind_p: tuple[float, float] = (0.35, 0.65)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                continue
            _check_numbers(f.name, value)
        rows = {name: getattr(self, name) for name in ("level_jumps", "fixation_target_p", "talk_kind_p")}
        rows |= {name: (getattr(self, name),) for name in ("scenario_share", "conversation_calm_kind_p",
                                                            "conversation_help_kind_p")}
        for name, table in rows.items():
            for i, row in enumerate(table):
                if abs(sum(row) - 1.0) > 1e-6:
                    raise ParameterError(f"row {i} sums to {sum(row)}, expected 1", field=f"simulator.{name}")
        for i in range(N_LEVELS):
            if self.level_jumps[i][i] != 0.0:
                raise ParameterError("the jump chain has no self-jumps", field=f"simulator.level_jumps[{i}]")
        if abs(sum(self.level_start) - 1.0) > 1e-6:
            raise ParameterError("expected probabilities summing to 1", field="simulator.level_start")
        if len(self.target_spread_rad) != N_TARGETS or not self.elsewhere_xy_rad:
            raise ParameterError("expected one spread per target and >= 1 elsewhere point", field="simulator")
        if self.camera_rate_hz <= 0 or self.duration_mean_s <= 0 or self.duration_sd_s <= 0:
            raise ParameterError("expected positive rates and durations", field="simulator.camera_rate_hz")
        if not 0.0 <= self.retract_p <= 1.0:
            raise ParameterError("expected a probability", field="simulator.retract_p")
        for name in ("dense_pause_s", "calm_run_len", "calm_run_quiet_s", "retract_after_s", "thanks_after_reply_s",
                     "silence_after_request_s"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ParameterError(f"expected (low, high), got {(lo, hi)!r}", field=f"simulator.{name}")
        if not 0.0 <= self.never_speaker_share <= 1.0 or not -1.0 < self.struggle_duration_corr < 1.0:
            raise ParameterError("expected a share in [0, 1] and a correlation in (-1, 1)", field="simulator")

    def target_xy_rad(self) -> tuple[tuple[float, float], ...]:
        """Centres of the four located targets (robot, task, picture, pouch)."""
        return (self.robot_xy_rad, self.task_xy_rad, self.picture_xy_rad, self.pouch_xy_rad)


def _check_numbers(name: str, value: object) -> None:
    """Every leaf of a parameter must be a finite, non-negative number except angles."""
    if isinstance(value, tuple):
        for v in value:
            _check_numbers(name, v)
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"expected a number, got {value!r}", field=f"simulator.{name}")
    if value != value or value in (float("inf"), float("-inf")):
        raise ParameterError(f"expected a finite number, got {value!r}", field=f"simulator.{name}")
    if value < 0 and not name.endswith("_xy_rad"):
        raise ParameterError(f"expected a non-negative number, got {value!r}", field=f"simulator.{name}")
