"""Engine parameters: what a model bundle fixes about every stage but the learned weights.

Each stage has a frozen, keyword-only dataclass with units in its field names. A bundle's
manifest carries them under ``"engine"``; :meth:`EngineParams.from_dict` reads that
section strictly: an unknown name, a wrong type or a value out of range is a
:class:`~helpcue.errors.ParameterError` naming the dotted path of the parameter.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar, get_args, get_origin

from helpcue.errors import ParameterError

__all__ = [
    "CONVERSATION_LANGUAGE_FEATURES",
    "DIRECTIONS",
    "FUSION_LAYOUTS",
    "TASK_DIRECTIONS_DEFAULT",
    "CalibrationParams",
    "EngineParams",
    "FusionParams",
    "GazeAnalyzerParams",
    "GazeModelParams",
    "LanguageParams",
]

#: The paper's nine qualitative gaze directions, named from the user's point of view.
DIRECTIONS: tuple[str, ...] = (
    "Up",
    "UpRight",
    "Right",
    "DownRight",
    "Down",
    "DownLeft",
    "Left",
    "UpLeft",
    "Center",
)
#: Directions that mean "looking at the task" in the paper's layout (task on the table).
TASK_DIRECTIONS_DEFAULT: tuple[str, ...] = ("DownRight", "Down", "DownLeft")


@dataclass(frozen=True, kw_only=True)
class GazeAnalyzerParams:
    """Gaze Analyzer: gaze angles → one of nine directions.

    Center is an ellipse around where the robot is (``robot_*_rad``, plus the session's
    calibration offset); outside it the direction is the 45° sector of the offset from
    that centre. ``center_hysteresis`` widens the ellipse by this fraction to *leave*
    Center and shrinks it to *enter*; ``sector_hysteresis_deg`` likewise for sectors. A
    new direction must be seen for ``min_dwell_s`` before it replaces the current one
    (its segment then starts when it was first seen). A face lost for less than
    ``dropout_hold_s`` keeps the current direction; longer, the direction is ``None``.
    ``center_adapt_rate`` > 0 lets the Center calibration follow the user's own bias
    while they look at the robot (an exponential average per sample, bounded by
    ``max_center_offset_rad``).
    """

    robot_x_rad: float = 0.0
    robot_y_rad: float = 0.0
    center_radius_x_rad: float = 0.16
    center_radius_y_rad: float = 0.13
    center_hysteresis: float = 0.1
    sector_hysteresis_deg: float = 5.0
    min_dwell_s: float = 0.1
    min_confidence: float = 0.5
    dropout_hold_s: float = 0.5
    task_directions: tuple[str, ...] = TASK_DIRECTIONS_DEFAULT
    center_adapt_rate: float = 0.0
    max_center_offset_rad: float = 0.12

    def __post_init__(self) -> None:
        _positive(self, "center_radius_x_rad", "center_radius_y_rad")
        _in_range(self, "center_hysteresis", 0.0, 0.9)
        _in_range(self, "sector_hysteresis_deg", 0.0, 20.0)
        _in_range(self, "min_dwell_s", 0.0, 5.0)
        _in_range(self, "min_confidence", 0.0, 1.0)
        _in_range(self, "dropout_hold_s", 0.0, 60.0)
        _in_range(self, "center_adapt_rate", 0.0, 1.0)
        _in_range(self, "max_center_offset_rad", 0.0, 1.0)
        _in_range(self, "robot_x_rad", -math.pi, math.pi)
        _in_range(self, "robot_y_rad", -math.pi, math.pi)
        for d in self.task_directions:
            if d not in DIRECTIONS:
                raise ParameterError(f"unknown direction {d!r}; expected one of {DIRECTIONS}", field="task_directions")


@dataclass(frozen=True, kw_only=True)
class CalibrationParams:
    """Automatic calibration of Center (:mod:`helpcue.calibration`).

    ``mode = "auto"`` (the default) finds the robot's place in each session's gaze angles:
    the upper fixation cluster of at least ``min_cluster_s`` and ``min_cluster_share`` of
    the face time inside the robot region (``region_x_rad`` either side of ``robot_x_rad``,
    ``region_up_rad`` above and ``region_down_rad`` below ``robot_y_rad``), on a grid of
    ``bin_rad`` cells, clusters ``cluster_radius_rad`` wide, re-estimated every
    ``update_period_s`` and moved only by more than ``move_threshold_rad``. A sample counts
    for at most ``max_sample_s``. ``mode = "fixed"``: Center is the robot position plus the
    session's explicit offset, as before calibration existed.
    """

    mode: Literal["auto", "fixed"] = "auto"
    region_x_rad: float = 0.30
    region_up_rad: float = 0.25
    region_down_rad: float = 0.60
    bin_rad: float = 0.04
    cluster_radius_rad: float = 0.10
    min_cluster_s: float = 2.0
    min_cluster_share: float = 0.15
    update_period_s: float = 1.0
    move_threshold_rad: float = 0.04
    max_sample_s: float = 0.1

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "fixed"):
            raise ParameterError(f"expected 'auto' or 'fixed', got {self.mode!r}", field="mode")
        _in_range(self, "region_x_rad", 0.02, 1.0)
        _in_range(self, "region_up_rad", 0.0, 1.0)
        _in_range(self, "region_down_rad", 0.0, 1.5)
        _in_range(self, "bin_rad", 0.005, 0.2)
        _in_range(self, "cluster_radius_rad", 0.01, 0.5)
        _in_range(self, "min_cluster_s", 0.0, 600.0)
        _in_range(self, "min_cluster_share", 0.0, 1.0)
        _in_range(self, "update_period_s", 0.05, 600.0)
        _in_range(self, "move_threshold_rad", 0.0, 1.0)
        _in_range(self, "max_sample_s", 0.001, 10.0)
        if (2 * self.region_x_rad / self.bin_rad) * ((self.region_up_rad + self.region_down_rad) / self.bin_rad) \
                > 40_000:
            raise ParameterError("the robot region has more than 40 000 cells: use a larger bin_rad", field="bin_rad")


@dataclass(frozen=True, kw_only=True)
class GazeModelParams:
    """Mutual-gaze and confirmatory-gaze models, exactly as the paper states them.

    Each outputs ``min(1, d / saturation_s)`` with ``d`` the duration of the current gaze
    target while its pattern holds, else 0. A look is *brief* when shorter than
    ``brief_s`` (paper: 2.5 s). With ``suppress_mutual_during_robot_speech`` the mutual
    model outputs 0 while the robot speaks and ``robot_speech_tail_s`` after (the paper's
    models ignore robot speech; off by default).
    """

    saturation_s: float = 2.5
    brief_s: float = 2.5
    suppress_mutual_during_robot_speech: bool = False
    robot_speech_tail_s: float = 1.0

    def __post_init__(self) -> None:
        _positive(self, "saturation_s", "brief_s")
        _in_range(self, "robot_speech_tail_s", 0.0, 60.0)


@dataclass(frozen=True, kw_only=True)
class LanguageParams:
    """Interpolation of the sparse language output to the fusion rate.

    After an utterance ends, its P(help) is held and decays to ``neutral`` over
    ``horizon_s``: ``hold`` keeps it unchanged then drops to neutral, ``linear`` ramps
    down to neutral, ``exponential`` decays as ``exp(-4 dt / horizon_s)``. Before any
    utterance the output is ``neutral`` (see ``helpcue.interpolation``). The utterance
    in force is the latest one; with ``skip_fillers``, an utterance of hesitation sounds
    only ("um", "hmm": ``helpcue.interpolation.FILLER_WORDS``) does not replace it.
    """

    interpolation: Literal["hold", "linear", "exponential"] = "linear"
    horizon_s: float = 8.0
    neutral: float = 0.0
    skip_fillers: bool = False

    def __post_init__(self) -> None:
        if self.interpolation not in ("hold", "linear", "exponential"):
            raise ParameterError(
                f"expected 'hold', 'linear' or 'exponential', got {self.interpolation!r}", field="interpolation"
            )
        _positive(self, "horizon_s")
        _in_range(self, "neutral", 0.0, 1.0)


#: The fusion input layouts (:class:`FusionParams`, ``helpcue.fusion.FeatureLayout``).
FUSION_LAYOUTS: tuple[str, ...] = ("window", "conversation")
#: Language features of the ``conversation`` layout, after the gaze window.
CONVERSATION_LANGUAGE_FEATURES: tuple[str, ...] = ("language", "language_p", "language_recency")


@dataclass(frozen=True, kw_only=True)
class FusionParams:
    """Sliding window and fusion at ``rate_hz``; ``threshold`` on P(needs help) gives the
    decision. ``layout`` says what the fusion model reads (``helpcue.fusion``):

    * ``window`` (the paper's): the last ``window_len`` samples of (mutual,
      confirmatory, language), oldest first — ``3 * window_len`` features; a request's
      language values stay in the window for ``window_len`` ticks after the user has
      moved on;
    * ``conversation``: the last ``window_len`` samples of (mutual, confirmatory), then
      the language evidence *now* (:data:`CONVERSATION_LANGUAGE_FEATURES`): the
      interpolated language value, the P(help) of the utterance in force and how recent
      it is — ``2 * window_len + 3`` features; what the user said last decides, as soon
      as it is heard.
    """

    rate_hz: float = 10.0
    window_len: int = 20
    threshold: float = 0.5
    layout: Literal["window", "conversation"] = "window"

    def __post_init__(self) -> None:
        _in_range(self, "rate_hz", 0.1, 100.0)
        if not 1 <= self.window_len <= 1000:
            raise ParameterError(f"expected 1..1000, got {self.window_len}", field="window_len")
        _in_range(self, "threshold", 0.0, 1.0)
        if self.layout not in FUSION_LAYOUTS:
            raise ParameterError(f"expected one of {FUSION_LAYOUTS}, got {self.layout!r}", field="layout")

    @property
    def n_features(self) -> int:
        if self.layout == "conversation":
            return 2 * self.window_len + len(CONVERSATION_LANGUAGE_FEATURES)
        return 3 * self.window_len


@dataclass(frozen=True, kw_only=True)
class EngineParams:
    """Every engine parameter a bundle fixes, one section per stage."""

    gaze_analyzer: GazeAnalyzerParams = field(default_factory=GazeAnalyzerParams)
    calibration: CalibrationParams = field(default_factory=CalibrationParams)
    gaze_models: GazeModelParams = field(default_factory=GazeModelParams)
    language: LanguageParams = field(default_factory=LanguageParams)
    fusion: FusionParams = field(default_factory=FusionParams)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, path: str = "engine") -> EngineParams:
        """Read the manifest's ``engine`` section strictly (see module docstring)."""
        return _from_dict(cls, data, path)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form; ``from_dict(to_dict())`` gives an equal object."""
        return _to_jsonable(dataclasses.asdict(self))  # type: ignore[no-any-return]


T = TypeVar("T")


def _from_dict(cls: type[T], data: Any, path: str) -> T:
    if not isinstance(data, Mapping):
        raise ParameterError(f"expected an object, got {type(data).__name__}", field=path)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ParameterError(f"unknown parameter; expected one of {sorted(fields)}", field=f"{path}.{unknown[0]}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        kwargs[name] = _coerce(hints[name], value, f"{path}.{name}")
    try:
        return cls(**kwargs)
    except ParameterError as exc:
        raise ParameterError(exc.detail, field=f"{path}.{exc.field}" if exc.field else path) from None


def _coerce(tp: Any, value: Any, path: str) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _from_dict(tp, value, path)  # type: ignore[arg-type]
    if origin is Literal:
        if value not in get_args(tp):
            raise ParameterError(f"expected one of {get_args(tp)}, got {value!r}", field=path)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ParameterError(f"expected true or false, got {value!r}", field=path)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"expected an integer, got {value!r}", field=path)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ParameterError(f"expected a finite number, got {value!r}", field=path)
        return float(value)
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ParameterError(f"expected a list of strings, got {value!r}", field=path)
        return tuple(value)
    if origin in (typing.Union, types.UnionType):  # pragma: no cover - no optional params yet
        return value
    raise ParameterError(f"unsupported parameter type {tp!r}", field=path)  # pragma: no cover


def _to_jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_jsonable(v) for v in obj]
    return obj


def _positive(obj: object, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ParameterError(f"expected a positive number, got {v!r}", field=name)


def _in_range(obj: object, name: str, lo: float, hi: float) -> None:
    v = getattr(obj, name)
    if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
        raise ParameterError(f"expected a number in [{lo}, {hi}], got {v!r}", field=name)
