"""How ``helpcue score`` scores recordings: :class:`ScoreOptions`, checked once, passed down."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from helpcue.errors import ParameterError
from helpcue.openface import FrameTiming
from helpcue.perception import PerceptionOptions
from helpcue.rosbag import BagOptions
from helpcue.vocabulary import Vocabulary

__all__ = ["FOLDER_SPEECH", "ScoreOptions"]

#: What a recording folder with both a transcript and an audio file is scored from.
FOLDER_SPEECH = ("audio", "transcript")


@dataclass(frozen=True, kw_only=True, slots=True)
class ScoreOptions:
    """How recordings are scored.

    - ``max_video_fps``: at most this many frames per second go through vision (the
      client's subsampling rule); 0 = every frame. Video files and bag image topics.
    - ``vision_threads``: threads one recording's vision runs on: 1, the face → gaze
      pipeline frame after frame on the scoring thread; 2 (the default), its pure half
      (iris model, gaze angles) on a second thread a few frames behind the first
      (:func:`helpcue.scoring.vision_runs.run_overlapped_vision`). The samples are the
      same bit for bit; 2 pays when the recording has the cores to itself.
    - ``audio_chunk_s``: audio files are fed in chunks of this length (the client's default).
    - ``lateness_budget_s``: the server's default budget, used for file inputs (an MCAP
      recording uses its session's own).
    - ``perception``: the vision models' folder and the speech recogniser, as
      ``helpcue serve``'s (``ServerConfig.perception``).
    - ``camera_px``: (fx, fy, cx, cy) of video files and bag images, ``None`` entries =
      the default guess.
    - ``frame_timing``: how OpenFace CSVs without timestamps (image sequences) are timed,
      for CSV inputs and recording folders whose ``recording.json`` does not say.
    - ``vocabulary``: task words for the speech recogniser (``--vocabulary FILE``), added
      to each recording's own (a folder's ``vocabulary.txt``), before the bundle's
      (:mod:`helpcue.vocabulary`).
    - ``folder_speech``: ``"audio"`` (default: what the server would hear) or
      ``"transcript"``, for a recording folder that has both.
    - ``bag``: the topics and audio format of ROS bags.
    - ``bundle_source``: how the engine given to :func:`~helpcue.scoring.runner.score_input`
      was chosen, in words (``helpcue score`` says it in each summary).
    - ``bundle_given``: that engine was named on purpose (``--bundle``, ``--from-server``);
      an MCAP recording made with another version then fails unless ``allow_other_bundle``.
      Otherwise an MCAP recording replays with its recorded version from ``models_dir``
      (None: the default models folder); see :func:`helpcue.scoring.replay.replay_engine`.
    """

    max_video_fps: float = 15.0
    vision_threads: int = 2
    audio_chunk_s: float = 0.1
    lateness_budget_s: float = 0.5
    perception: PerceptionOptions = field(default_factory=PerceptionOptions)
    camera_px: tuple[float | None, float | None, float | None, float | None] = (None, None, None, None)
    frame_timing: FrameTiming = field(default_factory=FrameTiming)
    folder_speech: str = "audio"
    vocabulary: Vocabulary = field(default_factory=Vocabulary)
    bag: BagOptions = field(default_factory=BagOptions)
    bundle_source: str = ""
    bundle_given: bool = False
    allow_other_bundle: bool = False
    models_dir: Path | None = None

    def __post_init__(self) -> None:
        for name, lo, hi in (("max_video_fps", 0.0, 1000.0), ("audio_chunk_s", 0.01, 10.0),
                             ("lateness_budget_s", 0.0, 10.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo <= v <= hi):
                raise ParameterError(f"expected a number in [{lo:g}, {hi:g}], got {v!r}", field=f"score.{name}")
        v = self.vision_threads
        if isinstance(v, bool) or v not in (1, 2):
            raise ParameterError(f"expected 1 or 2, got {v!r}", field="score.vision_threads")
        if self.folder_speech not in FOLDER_SPEECH:
            raise ParameterError(f"expected one of {', '.join(FOLDER_SPEECH)}, got {self.folder_speech!r}",
                                 field="score.folder_speech")
