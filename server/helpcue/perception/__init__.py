"""Perception: camera frames → gaze samples, microphone audio → utterances.

The layer between the engine (:mod:`helpcue.engine` and the modules it is made of, which
take gaze samples and utterances) and the two ways of driving it: the gRPC server
(:mod:`helpcue.server`) and the batch scorer (:mod:`helpcue.scoring`), which both run
these stages, so a recording scored offline is perceived exactly as the server would.

- :mod:`~helpcue.perception.stages`: one session's :class:`FrameStage` (decode → face
  → gaze) and :class:`AudioStage` (PCM → VAD → speech recognition), their
  :class:`PerceptionOptions`, and :func:`warm_up_perception`;
- :mod:`~helpcue.perception.video`: video files as timed frames, and a camera's vision
  settings.

The models themselves live in :mod:`helpcue.vision` and :mod:`helpcue.audio`.
"""

from __future__ import annotations

from helpcue.perception.stages import (
    ASR_SLICE_S,
    AudioStage,
    FrameGazeEvent,
    FrameInput,
    FrameStage,
    PerceptionOptions,
    audio_slices,
    warm_up_perception,
)

__all__ = ["ASR_SLICE_S", "AudioStage", "FrameGazeEvent", "FrameInput", "FrameStage", "PerceptionOptions",
           "audio_slices", "warm_up_perception"]
