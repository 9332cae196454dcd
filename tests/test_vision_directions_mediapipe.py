"""The fixture frames' horizontal gaze against an independent reference: mediapipe's own
runtime (``mediapipe==0.10.21`` FaceMesh with ``refine_landmarks=True``, in the venv
``scripts/setup`` makes at ``.cache/venv-mediapipe``).

The directions in ``tests/data/vision/expected_directions.json`` were read off helpcue's
own overlay, so they cannot show the pipeline is right. Here mediapipe finds the irises
on the same frames (and on their mirror images), and the horizontal offset of each iris
from the middle of its eye's corners, in eye widths, is compared with our
``gaze_angle_x``: on every frame with a sideways gaze both must put the gaze on the same
side (one fixed sign relation, whatever the conventions), a mirrored frame must flip both,
and the frame whose direction is straight up must be the one mediapipe finds least
sideways. Both landmark variants are checked (``test_vision_video.py`` and
``test_vision_attention.py`` hold the goldens of each).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpcue.vision import FaceGazePipeline, VisionConfig
from helpcue_export.mediapipe_models import ensure_perception_models

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data" / "vision"
MP_PYTHON = REPO / ".cache" / "venv-mediapipe" / "bin" / "python"
FIXTURES = json.loads((DATA / "expected_directions.json").read_text())["frames"]

#: Per image: the mean over both eyes of (iris x - middle of the eye's corners) / eye width.
MP_SCRIPT = r"""
import json, sys, cv2, numpy as np, mediapipe as mp
EYES = ((33, 133), (362, 263))
out = []
with mp.solutions.face_mesh.FaceMesh(static_image_mode=True, max_num_faces=1, refine_landmarks=True) as fm:
    for path in sys.argv[1:]:
        img = cv2.imread(path)
        res = fm.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        if not res.multi_face_landmarks:
            out.append(None)
            continue
        p = np.array([[q.x * img.shape[1], q.y * img.shape[0]] for q in res.multi_face_landmarks[0].landmark])
        offsets = []
        for a, b in EYES:
            mid, width = (p[a] + p[b]) / 2, abs(p[a, 0] - p[b, 0])
            iris = min((p[468], p[473]), key=lambda c: np.linalg.norm(c - mid))
            offsets.append((iris[0] - mid[0]) / width)
        out.append(float(np.mean(offsets)))
json.dump(out, sys.stdout)
"""


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[np.ndarray, Path]]:
    """Each fixture frame and its mirror image, as arrays and as files for mediapipe."""
    folder = tmp_path_factory.mktemp("mirrored")
    out = {}
    for f in FIXTURES:
        img = cv2.imread(str(DATA / f["file"]))
        assert img is not None
        mirrored = np.ascontiguousarray(img[:, ::-1])
        cv2.imwrite(str(folder / f["file"]), mirrored)
        out[f["file"]] = (img, DATA / f["file"])
        out["mirrored " + f["file"]] = (mirrored, folder / f["file"])
    return out


@pytest.fixture(scope="module")
def mediapipe_offsets(frames: dict[str, tuple[np.ndarray, Path]]) -> dict[str, float]:
    assert MP_PYTHON.exists(), f"{MP_PYTHON} missing: scripts/setup makes mediapipe's venv"
    env = dict(os.environ, GLOG_minloglevel="3", TF_CPP_MIN_LOG_LEVEL="3")
    done = subprocess.run([str(MP_PYTHON), "-c", MP_SCRIPT, *(str(p) for _, p in frames.values())],
                          capture_output=True, text=True, check=True, env=env, timeout=300)
    values = json.loads(done.stdout)
    assert None not in values, "mediapipe found no face on a fixture frame"
    return dict(zip(frames, values, strict=True))


@pytest.fixture(scope="module", params=["mesh+iris", "attention"])
def our_gaze_x(frames: dict[str, tuple[np.ndarray, Path]], request: pytest.FixtureRequest) -> dict[str, float]:
    """``gaze_angle_x`` of both landmark variants (the default and the attention mesh)."""
    ensure_perception_models()
    pipe = FaceGazePipeline(VisionConfig(landmark_model=request.param))
    out = {}
    for name, (img, _) in frames.items():
        pipe.reset()
        r = pipe.process(img, 0.0)
        assert r.face
        out[name] = r.gaze_angle_x
    return out


SIDEWAYS = [f["file"] for f in FIXTURES if f["direction"] not in ("Up", "Down", "Center")]


def test_the_fixture_set_has_sideways_and_straight_frames() -> None:
    assert len(SIDEWAYS) >= 2
    assert any(f["direction"] == "Up" for f in FIXTURES)


def test_mirroring_flips_the_side_for_mediapipe_and_for_us(mediapipe_offsets: dict[str, float],
                                                           our_gaze_x: dict[str, float]) -> None:
    for name in SIDEWAYS:
        assert np.sign(mediapipe_offsets[name]) == -np.sign(mediapipe_offsets["mirrored " + name]), name
        assert np.sign(our_gaze_x[name]) == -np.sign(our_gaze_x["mirrored " + name]), name


def test_our_horizontal_gaze_is_on_the_side_mediapipe_sees(mediapipe_offsets: dict[str, float],
                                                           our_gaze_x: dict[str, float]) -> None:
    names = [n for s in SIDEWAYS for n in (s, "mirrored " + s)]
    relation = {float(np.sign(our_gaze_x[n]) * np.sign(mediapipe_offsets[n])) for n in names}
    assert len(relation) == 1, {n: (our_gaze_x[n], mediapipe_offsets[n]) for n in names}
    # The expected directions share a side (Right, DownRight): so do mediapipe's irises.
    sides = {str(f["direction"]).endswith("Right") for f in FIXTURES if f["file"] in SIDEWAYS}
    mp_sides = {bool(mediapipe_offsets[n] > 0) for n in SIDEWAYS}
    assert len(mp_sides) == len(sides)


def test_the_frame_looking_up_is_the_least_sideways_for_mediapipe(mediapipe_offsets: dict[str, float]) -> None:
    up = [f["file"] for f in FIXTURES if f["direction"] == "Up"]
    assert max(abs(mediapipe_offsets[n]) for n in up) < min(abs(mediapipe_offsets[n]) for n in SIDEWAYS)
