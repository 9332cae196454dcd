"""The Node.js example (``clients/node``), built from the protos alone, against a real
server on port 0: the same estimates as the Python client, bit for bit, on the same
recording; an all-rejected stream ends with INVALID_ARGUMENT; reflection ``v1`` and
``v1alpha`` list the services and describe them."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from models_testing import BUNDLE, repository_config, small_repository
from server_testing import REPO, RunningServer

NODE_DIR = REPO / "clients" / "node"
DIRECTIONS = {"GAZE_DIRECTION_NO_FACE": "None", "GAZE_DIRECTION_UP": "Up", "GAZE_DIRECTION_UP_RIGHT": "UpRight",
              "GAZE_DIRECTION_RIGHT": "Right", "GAZE_DIRECTION_DOWN_RIGHT": "DownRight",
              "GAZE_DIRECTION_DOWN": "Down", "GAZE_DIRECTION_DOWN_LEFT": "DownLeft", "GAZE_DIRECTION_LEFT": "Left",
              "GAZE_DIRECTION_UP_LEFT": "UpLeft", "GAZE_DIRECTION_CENTER": "Center"}


@pytest.fixture(scope="module")
def server() -> Iterator[RunningServer]:
    with RunningServer(repository_config(small_repository())) as srv:
        yield srv


def node(*args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("node")
    assert exe is not None, "node is not installed (scripts/setup installs Debian's nodejs)"
    assert (NODE_DIR / "node_modules" / "@grpc" / "grpc-js").is_dir(), "run scripts/setup (npm ci in clients/node)"
    return subprocess.run([exe, *args], capture_output=True, text=True, cwd=NODE_DIR, timeout=120)


def write_recording(tmp_path: Path, y_rad: str | None = None, rows: int = 300) -> tuple[Path, Path]:
    """Ten seconds of OpenFace 2.x gaze (task, robot, task; a tracking loss), and two utterances."""
    gaze = tmp_path / "run.csv"
    with gaze.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["frame", " timestamp", " confidence", " success", " gaze_angle_x", " gaze_angle_y", " pose_Rx",
                    " pose_Ry", " pose_Rz"])
        for i in range(rows):
            y = y_rad or ("0.44" if i < 120 else "0.02" if i < 180 else "0.41")
            w.writerow([i + 1, f"{i / 30:.6f}", "0.97", "0" if 240 <= i < 250 else "1", f"{0.01 + i * 1e-4:.5f}", y,
                        "0.1", "-0.05", "0.02"])
    utterances = tmp_path / "asr.csv"
    utterances.write_text('start_s,end_s,text\n1.5,2.7,where does this piece go\n6.0,6.8,"ok, I have it"\n',
                          encoding="utf-8")
    return gaze, utterances


def node_lines(text: str) -> list[dict[str, Any]]:
    return [json.loads(line) for line in text.splitlines()]


def test_node_gives_the_python_clients_estimates(server: RunningServer, tmp_path: Path) -> None:
    gaze, utterances = write_recording(tmp_path)
    out = tmp_path / "python.jsonl"
    py = subprocess.run([sys.executable, "-m", "helpcue_client.cli", "stream", "--target", server.target,
                         "--openface", str(gaze), "--utterances", str(utterances), "--fast", "--all", "--out",
                         str(out)], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert py.returncode == 0, py.stderr
    js = node("stream.js", "--target", server.target, "--openface", str(gaze), "--utterances", str(utterances))
    assert js.returncode == 0, js.stderr
    python = [json.loads(line) for line in out.read_text().splitlines()]
    nodes = node_lines(js.stdout)
    assert [m["kind"] for m in nodes] == [next(iter(m)) for m in python]  # the same messages, in the same order
    py_est = [m["estimate"] for m in python if "estimate" in m]
    js_est = [m["estimate"] for m in nodes if m["kind"] == "estimate"]
    assert len(js_est) == len(py_est) >= 30
    for p, j in zip(py_est, js_est, strict=True):
        assert j["time_s"] == p["t_s"] and j["p_need"] == p["p_need"] and j["needs_help"] == p["needs_help"]
        assert (j["mutual_gaze"], j["confirmatory_gaze"], j["language"]) == (
            p["mutual_gaze"], p["confirmatory_gaze"], p["language"])
        assert DIRECTIONS[j["gaze_direction"]] == p["gaze_direction"]
        assert j["attribution"] == p["attribution"] and j["last_utterance"] == p["last_utterance"]
        levels = {"flow": "flow", "level_0": "0", "level_1": "1", "level_2": "2", "level_3": "3"}
        assert {levels[k]: v for k, v in (j["levels"] or {}).items()} == p["levels"]  # null: no levels
        assert (j["bundle_name"], j["bundle_version"]) == (p["bundle"], p["bundle_version"]) == (BUNDLE, 1)
    assert {DIRECTIONS[e["gaze_direction"]] for e in js_est} >= {"Down", "Center"}
    assert any(e["language"] > 0 for e in js_est)
    # Zero values are there (defaults: true), counts are numbers (longs: Number).
    assert js_est[0]["time_s"] == 0 and "mutual_gaze" in js_est[0]
    ended = nodes[-1]["ended"]
    assert ended["estimates_sent"] == len(js_est) and isinstance(ended["estimates_sent"], int)
    assert ended["reason"] == "END_REASON_CLIENT_END"
    py_tx = [(m["transcript"]["text"], m["transcript"]["p_help"]) for m in python if "transcript" in m]
    js_tx = [(m["transcript"]["text"], m["transcript"]["p_help"]) for m in nodes if m["kind"] == "transcript"]
    assert js_tx == py_tx and [t for t, _ in js_tx] == ["where does this piece go", "ok, I have it"]


def test_an_all_rejected_stream_ends_with_invalid_argument(server: RunningServer, tmp_path: Path) -> None:
    gaze, _ = write_recording(tmp_path, y_rad="4.0", rows=150)  # beyond pi: every sample rejected
    js = node("stream.js", "--target", server.target, "--openface", str(gaze))
    assert js.returncode == 1, js.stderr
    assert ("helpcue: INVALID_ARGUMENT: gaze_sample.gaze_angle_y_rad: 100 input messages in a row were rejected"
            in js.stderr), js.stderr
    rejected = [m for m in node_lines(js.stdout) if m["kind"] == "input_rejected"]
    assert len(rejected) == 100 and rejected[0]["input_rejected"]["status_code"] == 3
    assert rejected[-1]["input_rejected"]["message_index"] == 100


@pytest.mark.parametrize("version", ["v1", "v1alpha"])
def test_reflection_from_node(server: RunningServer, version: str) -> None:
    js = node("reflect.js", "--target", server.target, "--version", version, "--symbol", "helpcue.v1.ModelAdmin")
    assert js.returncode == 0, js.stderr
    out = json.loads(js.stdout)
    assert set(out["services"]) == {"helpcue.v1.NeedService", "helpcue.v1.ModelAdmin", "grpc.health.v1.Health",
                                    "grpc.reflection.v1.ServerReflection", "grpc.reflection.v1alpha.ServerReflection"}
    assert out["file"] == {"name": "helpcue/v1/model_admin.proto", "package": "helpcue.v1"}
    js = node("reflect.js", "--target", server.target, "--version", version, "--symbol",
              f"grpc.reflection.{version}.ServerReflection")
    assert js.returncode == 0, js.stderr
    assert json.loads(js.stdout)["file"]["package"] == f"grpc.reflection.{version}"


def test_a_list_of_targets_keeps_a_session_id_on_one_server_and_skips_one_that_is_down(tmp_path: Path) -> None:
    """``--target A,B,C``: the same session id goes to the same server each time (rendezvous
    hashing of the id), ids spread, and the id's server down, it goes to the next."""
    gaze, _ = write_recording(tmp_path, rows=60)

    def ended(srv: RunningServer) -> float:
        assert srv.server is not None
        return srv.server.metrics.registry.get_sample_value("helpcue_sessions_total", {"outcome": "client_end"}) or 0

    config = repository_config(small_repository())
    with RunningServer(config) as a, RunningServer(config) as b, RunningServer(config) as c:
        servers = [a, b, c]
        targets = ",".join(s.target for s in servers)
        homes: dict[str, set[int]] = {}
        for n in range(8):
            for _ in range(2):
                before = [ended(s) for s in servers]
                got = node("stream.js", "--target", targets, "--openface", str(gaze), "--bundle", BUNDLE,
                           "--session-id", f"node-{n}")
                assert got.returncode == 0, got.stderr
                after = [ended(s) for s in servers]
                homes.setdefault(f"node-{n}", set()).update(k for k in range(3) if after[k] > before[k])
        assert all(len(h) == 1 for h in homes.values()) and len(set().union(*homes.values())) >= 2
        home = homes["node-0"].pop()
        down = servers[home]
        assert down.server is not None
        down.call(down.server.stop(0.5))  # its server stops: the id goes to the next in its order
        got = node("stream.js", "--target", targets, "--openface", str(gaze), "--bundle", BUNDLE, "--session-id",
                   "node-0")
        assert got.returncode == 0, got.stderr
        assert f"{down.target} does not answer" in got.stderr
        assert node_lines(got.stdout)[-1]["kind"] == "ended"
