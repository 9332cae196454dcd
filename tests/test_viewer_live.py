"""``helpcue serve --viewer``: a real session (the sample video, JPEG frames, with espeak-ng
speech as its audio) streamed to a live server with the viewer on, its Rerun recording read
back through Rerun's own API; ``helpcue view`` on the MCAP recording of that session and on
a scored folder shows the same entities and values."""

from __future__ import annotations

import itertools
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from helpcue.cli import main
from helpcue.engine import NeedEngine
from helpcue.fusion import LEVEL_NAMES, MODALITIES
from helpcue.scoring import ScoreOptions, parse_input, score_input
from helpcue.viewer import layout
from helpcue.viewer.live import ViewerOptions
from helpcue.viewer.rerun_app import free_port
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.sources import merge, video_audio, video_frames
from media_testing import speech_media
from server_testing import RunningServer, estimates_of, run_session, same
from viewer_testing import RrdContents, read_rrd

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("espeak-ng") is None or shutil.which("ffmpeg") is None,
                       reason="needs espeak-ng and ffmpeg (scripts/setup installs them)"),
]

SPEECH = [(2.0, "where does this piece go"), (9.0, "can you help me with this please")]
FPS = 8.0
SESSION = "viewer-live-1"
CENTER = (0.05, 0.3)  # the session's Center calibration (rad)
MAX_FPS = 4.0
ROBOT = (5.0, 6.5)  # the robot speaks (s)


@dataclass
class LiveRun:
    outputs: list[pb.ServerMessage]
    rrd: RrdContents
    mcap: Path
    clip: Path


@pytest.fixture(scope="module")
def live(default_bundle_dir: object, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveRun]:
    d = tmp_path_factory.mktemp("viewer")
    media = speech_media(d, SPEECH)
    inputs = list(merge(video_frames(media["clip"], fps=FPS), video_audio(media["clip"]), [m.robot_speech(*ROBOT)]))
    config = m.session_config(session_id=SESSION, outputs=["estimate", "transcript"], backpressure=True,
                              center_offset_x_rad=CENTER[0], center_offset_y_rad=CENTER[1], record=True)
    viewer = ViewerOptions(grpc_port=free_port(), web_port=free_port(), rrd_dir=d / "rrd", max_fps=MAX_FPS)
    with RunningServer(viewer=viewer, record_dir=d / "mcap") as server:
        with server.client() as c:
            out = run_session(c, config, inputs)
        server.wait_inactive()
    # the server has stopped: the viewer's logger closed every recording
    (rrd,) = (d / "rrd").glob("*.rrd")
    (mcap,) = (d / "mcap").glob("*.mcap")
    yield LiveRun(out, read_rrd(rrd), mcap, media["clip"])


def direction_name(code: int) -> str:
    """The engine's name of a ``GazeDirection`` value (``GAZE_DIRECTION_DOWN_RIGHT`` → ``DownRight``)."""
    name = pb.GazeDirection.Name(code).removeprefix("GAZE_DIRECTION_")
    return "None" if name == "NO_FACE" else "".join(w.capitalize() for w in name.split("_"))


def check_estimates(rec: RrdContents, estimates: list[pb.NeedEstimate], threshold: float) -> None:
    """The recording's need, components, attribution and levels rows are the estimates, value for value."""
    times = [round(e.time_s, 9) for e in estimates]
    need = rec.temporal(layout.NEED, "Scalars:scalars")
    assert [round(t, 9) for t, _v in need] == times
    for (_t, v), e in zip(need, estimates, strict=True):
        assert v == [e.p_need, threshold, 1.0 if e.needs_help else 0.0]
    comps = [v for _t, v in rec.temporal(layout.COMPONENTS, "Scalars:scalars")]
    assert comps == [[e.mutual_gaze, e.confirmatory_gaze, e.language] for e in estimates]
    attr = [v for _t, v in rec.temporal(layout.ATTRIBUTION, "Scalars:scalars")]
    assert attr == [[getattr(e.attribution, k) for k in MODALITIES] for e in estimates]
    levels = [v for _t, v in rec.temporal(layout.LEVELS, "Scalars:scalars")]
    assert levels == [[getattr(e.levels, "flow" if n == "flow" else f"level_{n}") for n in LEVEL_NAMES]
                      for e in estimates if e.HasField("levels")]


def test_the_live_recording_holds_what_the_server_sent(live: LiveRun, engine: NeedEngine) -> None:
    rec = live.rrd
    assert (rec.application_id, rec.recording_id) == (layout.APPLICATION_ID, SESSION)
    assert rec.timelines == {layout.TIMELINE}  # originating time only: no wall-clock log_time
    # Every entity, but the levels only for a bundle whose fusion gives them.
    assert set(layout.ENTITIES) - ({layout.LEVELS} if engine.fusion.target == "binary" else set()) <= rec.entities
    estimates = estimates_of(live.outputs)
    assert len(estimates) >= 15
    check_estimates(rec, estimates, engine.params.fusion.threshold)
    # the decision and gaze direction as states, changing where the estimates change
    decisions = [v for _t, v in rec.temporal(layout.DECISION, "StateChange:state")]
    assert decisions[0] == ["needs help" if estimates[0].needs_help else "fine"]
    directions = rec.temporal(layout.DIRECTION, "StateChange:state")
    changes = [estimates[0]] + [b for a, b in itertools.pairwise(estimates)
                                if a.gaze_direction != b.gaze_direction]
    assert [(round(t, 9), v) for t, v in directions] == [(round(e.time_s, 9), [direction_name(e.gaze_direction)])
                                                          for e in changes]
    # transcripts as text events at their end times
    transcripts = [o.transcript for o in live.outputs if o.HasField("transcript")]
    assert len(transcripts) == len(SPEECH)
    said = rec.temporal(layout.USER_SPEECH, "TextLog:text")
    assert [round(t, 9) for t, _v in said] == [round(tr.end_s, 9) for tr in transcripts]
    for (_t, text), tr in zip(said, transcripts, strict=True):
        assert tr.text in text[0] and f"{tr.p_help:.2f}" in text[0]
    assert rec.temporal(layout.ROBOT_SPEECH, "TextLog:text") == [(ROBOT[0], ["robot speaks 5.00–6.50 s"])]
    # the calibrated Center: the robot (0, 0) plus the session's offsets
    assert [v for _t, v in rec.temporal(layout.GAZE_CENTER, "Scalars:scalars")] == [list(CENTER)]


def test_frames_are_logged_decimated_with_mesh_and_gaze(live: LiveRun) -> None:
    rec = live.rrd
    frames_sent = sum(1 for o in merge(video_frames(live.clip, fps=FPS)))
    images = rec.temporal(layout.IMAGE, "EncodedImage:blob")
    duration = frames_sent / FPS
    assert 0.8 * duration * MAX_FPS <= len(images) <= duration * MAX_FPS + 1
    gaps = [b - a for (a, _x), (b, _y) in itertools.pairwise(images)]
    assert min(gaps) >= 1.0 / MAX_FPS - 1e-6
    mesh = rec.temporal(layout.MESH, "Points2D:positions")
    assert len(mesh) >= 0.9 * len(images) and all(len(points) == 468 for _t, points in mesh)
    arrows = rec.temporal(layout.GAZE_ARROW, "Arrows2D:vectors")
    assert [t for t, _v in arrows] == [t for t, _v in mesh]
    gaze = rec.temporal(layout.GAZE_ANGLES, "Scalars:scalars")
    assert len(gaze) >= 0.9 * duration * 8  # every frame's gaze (8 fps sent, at most 10 Hz kept)


def test_the_viewer_does_not_change_the_estimates(live: LiveRun, engine: NeedEngine) -> None:
    """The session's inputs replayed by the engine with no viewer give what the server sent with it."""
    replay = score_input(parse_input(str(live.mcap)), engine)
    assert replay.replay is not None and replay.replay["identical"]
    same(estimates_of(live.outputs), replay.estimates)


def test_helpcue_view_of_the_mcap_shows_the_same_entities_and_values(live: LiveRun, engine: NeedEngine,
                                                                     tmp_path: Path) -> None:
    assert main(["view", str(live.mcap), "--rrd-dir", str(tmp_path), "--no-open", "--max-fps", str(MAX_FPS)]) == 0
    (path,) = tmp_path.glob("*.rrd")
    rec = read_rrd(path)
    assert rec.recording_id == live.mcap.stem == SESSION
    assert rec.entities == live.rrd.entities
    check_estimates(rec, estimates_of(live.outputs), engine.params.fusion.threshold)
    for entity, column in ((layout.USER_SPEECH, "TextLog:text"), (layout.GAZE_CENTER, "Scalars:scalars"),
                           (layout.DIRECTION, "StateChange:state"), (layout.MESH, "Points2D:positions")):
        assert rec.temporal(entity, column) == live.rrd.temporal(entity, column), entity


def test_score_rrd_and_view_of_the_scored_folder(live: LiveRun, engine: NeedEngine, tmp_path: Path) -> None:
    out = tmp_path / "scored"
    assert main(["score", str(live.clip), "--out", str(out), "--max-fps", str(FPS), "--rrd", "--no-plot",
                 "--no-progress"]) == 0
    name = live.clip.stem
    scored = read_rrd(out / name / f"{name}.rrd")
    offline = score_input(parse_input(str(live.clip)), engine, ScoreOptions(max_video_fps=FPS))
    need = [v for _t, v in scored.temporal(layout.NEED, "Scalars:scalars")]
    assert need == [[e.p_need, engine.params.fusion.threshold, float(e.needs_help)] for e in offline.estimates]
    assert main(["view", str(out / name), "--rrd-dir", str(tmp_path / "view"), "--no-open"]) == 0
    (path,) = (tmp_path / "view").glob("*.rrd")
    folder = read_rrd(path)
    # timeline + utterances + the video's frames; a scored folder has no Center calibration
    assert folder.entities == scored.entities - {layout.GAZE_CENTER, layout.GAZE_MAP_CENTER}
    assert folder.temporal(layout.NEED, "Scalars:scalars") == scored.temporal(layout.NEED, "Scalars:scalars")
    assert folder.temporal(layout.USER_SPEECH, "TextLog:text") == scored.temporal(layout.USER_SPEECH, "TextLog:text")
