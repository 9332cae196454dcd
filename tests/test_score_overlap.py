"""Vision overlapped (``ScoreOptions.vision_threads = 2``, the default) scores a video +
audio recording at every frame exactly as frame after frame on one thread: every output
file byte for byte (``summary.json`` but for its wall-clock timings). And the one rule
that feeds back, a non-finite gaze resetting tracking, is kept: the frames tracked ahead
of such a frame are tracked again."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpcue.engine import NeedEngine
from helpcue.perception.video import video_frames, vision_config
from helpcue.scoring import ScoreOptions, parse_input, score_input
from helpcue.scoring.outputs import write_recording
from helpcue.scoring.vision_runs import run_overlapped_vision, run_vision
from helpcue.vision.config import VisionConfig
from helpcue.vision.pipeline import FaceGazePipeline, TrackedFace
from server_testing import DATA, VIDEO

#: What differs between any two runs: wall-clock figures.
CLOCK_FIELDS = ("timings_s", "speed_x_real_time")
SPEECH = DATA / "speech" / "arctic_a0024.wav"
VFR_VIDEO = DATA / "vision" / "pyfeat_vfr_320x180.mp4"


def _unclocked(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: _unclocked(v) for k, v in doc.items() if k not in CLOCK_FIELDS}
    if isinstance(doc, list):
        return [_unclocked(v) for v in doc]
    return doc


@pytest.mark.parametrize("recording", [f"{VIDEO}+{SPEECH}", f"{VFR_VIDEO}+{SPEECH}"], ids=["video", "vfr"])
def test_overlapped_vision_writes_the_files_of_serial_vision(engine: NeedEngine, tmp_path: Path,
                                                             recording: str) -> None:
    spec = parse_input(recording)
    written = {}
    for threads in (1, 2):
        res = score_input(spec, engine, ScoreOptions(max_video_fps=0.0, vision_threads=threads))
        assert res.counts["frames_with_face"] > 0 and res.utterances
        folder = tmp_path / f"threads-{threads}"
        write_recording(res, folder, plot=True)
        written[threads] = folder
    names = sorted(p.name for p in written[1].iterdir())
    assert names == sorted(p.name for p in written[2].iterdir())
    assert {"timeline.csv", "timeline.jsonl", "utterances.csv", "timeline.png", "summary.json"} <= set(names)
    for name in names:
        a, b = (written[k] / name for k in (1, 2))
        if name == "summary.json":
            assert _unclocked(json.loads(a.read_text())) == _unclocked(json.loads(b.read_text()))
        else:
            assert a.read_bytes() == b.read_bytes(), name


class _GazeLostEvery(FaceGazePipeline):
    """The real pipeline whose gaze is not finite on the frames of every ``every``-th
    tenth of a second, so that :meth:`settle` resets it there, as it would for a
    degenerate iris fit."""

    def __init__(self, config: VisionConfig, every: int) -> None:
        super().__init__(config)
        self.every = every
        self.faces = 0
        self.lost = 0

    def eye_gaze(self, face: TrackedFace) -> tuple[np.ndarray, np.ndarray, float, float]:
        iris_px, g, ax, ay = super().eye_gaze(face)
        self.faces += 1
        if int(face.t_s * 10) % self.every == 0:
            self.lost += 1
            return iris_px, g, math.nan, ay
        return iris_px, g, ax, ay


@pytest.mark.parametrize("landmark_model", ["mesh+iris", "attention"])
def test_frames_tracked_ahead_of_a_reset_are_tracked_again(landmark_model: Any) -> None:
    config = vision_config((None, None, None, None), None)
    config = VisionConfig(models_dir=config.models_dir, camera=config.camera, landmark_model=landmark_model)
    frames = list(video_frames(VIDEO, 8.0))
    serial = _GazeLostEvery(config, 7)
    want, bad = run_vision(frames, lambda f, t: serial.process(f, t).to_sample(), {})
    assert serial.lost > 3 and not bad
    overlapped = _GazeLostEvery(config, 7)
    timings: dict[str, float] = {}
    got, bad = run_overlapped_vision(frames, overlapped, lambda _f, fg: fg.to_sample(), timings, ahead=5)
    assert got == want and not bad
    # the gaze half ran ahead, and ran again for the frames a reset sent back
    assert overlapped.faces > serial.faces
    assert timings["vision"] > 0.0 and timings["decode"] > 0.0
