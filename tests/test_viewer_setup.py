"""The viewer is optional and bounded: without rerun-sdk the server and the scorer run and a
viewer asked for is one clear message; its settings are checked; only the sessions named
are shown; its queue drops rather than grows; watching a recording does not change its
estimates."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpcue.engine import NeedEngine
from helpcue.errors import ParameterError
from helpcue.inputs import Utterance
from helpcue.observer import SessionInfo
from helpcue.ops import FinishOp, GazeBlockOp, UtteranceOp
from helpcue.scoring import parse_input, score_input
from helpcue.scoring.offline import split_gaze_blocks
from helpcue.server.config import ServerConfig
from helpcue.viewer import layout
from helpcue.viewer.live import MAX_QUEUED_FRAMES, LiveViewer, ViewerOptions
from helpcue.viewer.offline import RrdObserver
from helpcue.viewer.rerun_app import INSTALL_HINT, free_port
from helpcue.vision.pipeline import FrameGaze
from helpcue_client import messages as m
from server_testing import OPENFACE_V1, REPO, RunningServer, estimates_of, run_session
from viewer_testing import read_rrd

#: Runs the command line with the rerun package made unimportable (as if the extra were not installed).
WITHOUT_RERUN = ("import sys; sys.modules['rerun'] = None; sys.modules['rerun_cli'] = None\n"
                 "from helpcue.cli import main\nsys.exit(main(sys.argv[1:]))\n")


def without_rerun(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", WITHOUT_RERUN, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=300, check=False)


@pytest.mark.parametrize("args", [
    ["serve", "--viewer", "--port", "0", "--metrics-port", "off", "--no-warm-up-perception"],
    ["view", "session.mcap"],
    ["score", str(OPENFACE_V1), "--out", "unused", "--rrd"],
])
def test_a_missing_viewer_is_one_clear_message(args: list[str], default_bundle_dir: object) -> None:
    done = without_rerun(*args)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and INSTALL_HINT in lines[0] and "Traceback" not in done.stderr, done.stderr


def test_the_scorer_runs_without_the_viewer(tmp_path: Path, default_bundle_dir: object) -> None:
    done = without_rerun("score", str(OPENFACE_V1), "--out", str(tmp_path), "--no-plot", "--no-progress")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / OPENFACE_V1.stem / "timeline.csv").is_file()


def test_the_server_runs_without_the_viewer(default_bundle_dir: object) -> None:
    code = ("import sys, asyncio; sys.modules['rerun'] = None\n"
            "from helpcue.server.app import create_server\nfrom helpcue.server.config import ServerConfig\n"
            "async def main():\n"
            "    config = ServerConfig(port=0, metrics_port=None, warm_up_perception=False)\n"
            "    server, port = await create_server(config)\n"
            "    await server.start(); await server.stop(0)\n    print(port > 0)\n"
            "asyncio.run(main())\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300,
                          check=False)
    assert done.returncode == 0 and done.stdout.strip() == "True", done.stderr


def test_a_viewer_port_in_use_is_one_clear_message(default_bundle_dir: object) -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run([sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "off",
                               "--no-warm-up-perception", "--viewer", "--viewer-web-port", str(port),
                               "--viewer-grpc-port", str(free_port())],
                              cwd=REPO, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 2, done.stderr
    assert "helpcue serve: error: cannot start the viewer on 127.0.0.1 (gRPC" in done.stderr
    assert f"web port {port}: address in use" in done.stderr and "Traceback" not in done.stderr


def test_the_viewer_processes_end_with_a_killed_server(tmp_path: Path, default_bundle_dir: object) -> None:
    import signal
    import socket
    import time

    web = free_port()
    ports = tmp_path / "ports"
    proc = subprocess.Popen([sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "off",
                             "--no-warm-up-perception", "--port-file", str(ports), "--viewer", "--viewer-web-port",
                             str(web), "--viewer-grpc-port", str(free_port())], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not ports.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert ports.exists(), "the server did not start"
        socket.create_connection(("127.0.0.1", web), timeout=5).close()  # the web viewer listens
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", web), timeout=1).close()
        except OSError:
            return  # the logger saw its pipe close and stopped the viewer server
        time.sleep(0.2)
    raise AssertionError(f"the viewer still listens on {web} after the server was killed")


def test_score_view_serves_the_web_viewer_until_interrupted(tmp_path: Path, default_bundle_dir: object) -> None:
    import signal
    import urllib.request

    proc = subprocess.Popen([sys.executable, "-m", "helpcue.cli", "score", str(OPENFACE_V1), "--out", str(tmp_path),
                             "--no-plot", "--no-progress", "--view"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = ""
        for line in proc.stdout:
            if line.startswith("viewer: "):
                break
        assert line.startswith("viewer: http://127.0.0.1:"), line
        url = line.split()[1]
        with urllib.request.urlopen(url, timeout=30) as page:
            assert page.status == 200 and b"<html" in page.read(4096).lower()
    finally:
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert (tmp_path / OPENFACE_V1.stem / f"{OPENFACE_V1.stem}.rrd").is_file()


def test_viewer_settings_are_checked() -> None:
    with pytest.raises(ParameterError) as exc:
        ServerConfig(viewer=ViewerOptions(host="0.0.0.0"))
    assert exc.value.field == "viewer.host"
    ServerConfig(viewer=ViewerOptions(host="0.0.0.0"), insecure=True)  # said explicitly
    with pytest.raises(ParameterError) as exc:
        ServerConfig.from_sources(overrides={"viewer": "true", "viewer_host": "0.0.0.0"})
    assert exc.value.field == "viewer_host"  # a source's error names the option as it spelled it
    with pytest.raises(ParameterError) as exc:
        ViewerOptions(grpc_port=9000, web_port=9000)
    assert exc.value.field == "viewer.web_port"
    for name, bad in (("viewer_max_fps", "0"), ("viewer_memory_limit_mb", "1"), ("viewer_web_port", "70000")):
        with pytest.raises(ParameterError) as exc:
            ServerConfig.from_sources(overrides={name: bad})
        assert exc.value.field == name
    cfg = ServerConfig.from_sources(env={"HELPCUE_VIEWER": "1", "HELPCUE_VIEWER_SESSIONS": "robot-1, robot-2"})
    assert cfg.viewer is not None and cfg.viewer.sessions == ("robot-1", "robot-2")
    assert ServerConfig.from_sources(env={"HELPCUE_VIEWER_SESSIONS": "robot-1"}).viewer is None  # not switched on


def test_only_the_named_sessions_are_shown(tmp_path: Path, default_bundle_dir: object) -> None:
    gaze = [m.gaze_sample(i / 30, 0.1 * np.sin(i / 10), 0.3) for i in range(90)]  # 3 s at 30 Hz
    viewer = ViewerOptions(grpc_port=free_port(), web_port=free_port(), rrd_dir=tmp_path, sessions=("watched",))
    with RunningServer(viewer=viewer) as server, server.client() as c:
        shown = run_session(c, m.session_config(session_id="watched"), gaze)
        run_session(c, m.session_config(session_id="other"), gaze)
    assert [p.name for p in tmp_path.iterdir()] == ["watched.rrd"]
    rec = read_rrd(tmp_path / "watched.rrd")
    need = rec.temporal(layout.NEED, "Scalars:scalars")
    assert [v[0] for _t, v in need] == [e.p_need for e in estimates_of(shown)]
    assert len(rec.temporal(layout.GAZE_ANGLES, "Scalars:scalars")) >= 25  # 3 s of 30 Hz gaze at most 10 Hz


def test_the_viewer_queue_drops_frames_rather_than_grow(engine: NeedEngine) -> None:
    viewer = LiveViewer(ViewerOptions(max_fps=120.0))  # not started: nothing drains it; 10 ms apart, all pass
    watch = viewer.watch(SessionInfo.of("s", engine))
    assert watch is not None
    image = np.zeros((4, 4, 3), np.uint8)
    for i in range(MAX_QUEUED_FRAMES + 5):
        watch.frame(image, None, FrameGaze(t_s=i * 0.01, face=False, confidence=0.0))
    assert viewer.dropped == 5


def test_split_gaze_blocks_keeps_every_sample_in_order() -> None:
    t = np.arange(0.0, 3.0, 1 / 30)
    cols = (t, t * 0, t * 0, t * 0 + 1, t > -1)
    utt = UtteranceOp(Utterance(0.0, 0.5, "hello"))
    out = split_gaze_blocks([utt, GazeBlockOp(*cols), FinishOp()], 1.0)
    blocks = [op for op in out if isinstance(op, GazeBlockOp)]
    assert [type(op) for op in out] == [UtteranceOp, GazeBlockOp, GazeBlockOp, GazeBlockOp, FinishOp]
    assert np.array_equal(np.concatenate([b.t_s for b in blocks]), t)
    assert [float(b.t_s[0]) for b in blocks] == [0.0, pytest.approx(1.0), pytest.approx(2.0)]


def test_watching_a_scored_recording_does_not_change_it(engine: NeedEngine, tmp_path: Path) -> None:
    spec = parse_input(str(OPENFACE_V1))
    plain = score_input(spec, engine)
    watched = score_input(spec, engine, observer=RrdObserver(tmp_path))
    assert watched.estimates == plain.estimates
    rec = read_rrd(tmp_path / f"{spec.name}.rrd")
    assert [v[0] for _t, v in rec.temporal(layout.NEED, "Scalars:scalars")] == [e.p_need for e in plain.estimates]
