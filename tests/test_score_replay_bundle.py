"""Replaying an MCAP recording uses the bundle version the session ran on: a session
recorded on a real server with ``lab`` version 2 (not the server's default, version 1)
replays with version 2 from the models folder and says so; a ``--bundle`` naming another
version, or a recorded version missing from the models folder, fails the recording
clearly unless ``--allow-other-bundle``."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from helpcue.engine import NeedEngine
from helpcue.errors import InputError
from helpcue.scoring import ScoreOptions, parse_input, score_input
from helpcue_client import ModelAdminClient
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from models_testing import BUNDLE, gaze, repository_config, small_repository, two_bundle_repository
from server_testing import REPO, RunningServer, estimates_of, same


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[pb.NeedEstimate]]:
    """A session recorded with lab version 2 while the server's default is version 1."""
    repo = small_repository()
    folder = tmp_path_factory.mktemp("recordings")
    config = replace(repository_config(repo), record_dir=folder, metrics_port=None)
    with RunningServer(config) as srv, srv.client() as client, ModelAdminClient(srv.target) as admin:
        admin.load(BUNDLE, 2)
        cfg = m.session_config(session_id="live1", bundle_name=BUNDLE, bundle_version=2, lateness_budget_s=0.0)
        cfg.config.record = True
        out = list(client.session(cfg, [gaze(i / 30) for i in range(150)]))
        assert srv.server is not None and srv.server.models.defaults[BUNDLE] == 1
    assert {(e.bundle_name, e.bundle_version) for e in estimates_of(out)} == {(BUNDLE, 2)}
    return folder / "live1.mcap", estimates_of(out)


def score(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "helpcue.cli", "score", *args, "--no-plot"], capture_output=True,
                          text=True, cwd=REPO, timeout=300)


def test_the_recorded_version_replays_and_says_so(recording: tuple[Path, list[pb.NeedEstimate]],
                                                  tmp_path: Path) -> None:
    path, _sent = recording
    run = score(str(path), "--models-dir", str(small_repository()), "--bundle", f"{BUNDLE}:1",
                "--out", str(tmp_path / "refused"))
    # Named on purpose, another version: the recording fails with what to do.
    assert run.returncode == 1
    assert (f"helpcue score: live1: error: {path}: recorded with bundle lab v2, but lab v1 was asked for: the "
            "replay would not reproduce the session's estimates; leave out --bundle/--from-server to replay with "
            "the recorded version, or add --allow-other-bundle to replay with lab v1") in run.stderr, run.stderr
    # Not named: the recorded version, from the models folder (though v3 is the highest).
    run = score(str(path), "--models-dir", str(small_repository()), "--bundle", BUNDLE, "--out",
                str(tmp_path / "by-name"))
    assert run.returncode == 1 and "recorded with bundle lab v2, but lab v3 was asked for" in run.stderr
    models = tmp_path / "models"  # a default bundle, and the recorded version of lab
    shutil.copytree(two_bundle_repository() / "default" / "1", models / "default" / "1")
    shutil.copytree(small_repository() / BUNDLE / "2", models / BUNDLE / "2")
    run = score(str(path), "--models-dir", str(models), "--out", str(tmp_path / "o"))
    assert run.returncode == 0, run.stderr
    assert "live1: lab v2 (recorded in the session)," in run.stdout and "replay identical: True" in run.stdout
    summary = json.loads((tmp_path / "o" / "live1" / "summary.json").read_text())
    assert (summary["bundle"], summary["bundle_version"], summary["bundle_source"]) == (
        BUNDLE, 2, "recorded in the session")
    assert summary["replay"]["identical"] and not any("estimates will differ" in w for w in summary["warnings"])


def test_another_version_only_when_asked(recording: tuple[Path, list[pb.NeedEstimate]], tmp_path: Path) -> None:
    path, _sent = recording
    run = score(str(path), "--models-dir", str(small_repository()), "--bundle", f"{BUNDLE}:1",
                "--allow-other-bundle", "--out", str(tmp_path / "o"))
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "o" / "live1" / "summary.json").read_text())
    assert (summary["bundle"], summary["bundle_version"]) == (BUNDLE, 1)
    assert "recorded with bundle lab v2, replayed with lab v1: estimates will differ" in summary["warnings"]
    assert summary["replay"]["identical"] is False


def test_a_recorded_version_missing_from_the_models_folder_is_an_error(recording: tuple[Path, list[pb.NeedEstimate]],
                                                                       tmp_path: Path) -> None:
    path, _sent = recording
    models = tmp_path / "models"
    shutil.copytree(small_repository() / BUNDLE / "1", models / BUNDLE / "1")
    engine = NeedEngine.load(models / BUNDLE / "1")
    with pytest.raises(InputError, match=r"recorded with bundle lab v2, which is not in the models folder .*models: "
                                         r"copy that version there \(or give --models-dir\), or add "
                                         r"--allow-other-bundle to replay with lab v1"):
        score_input(parse_input(str(path)), engine, ScoreOptions(models_dir=models))
    result = score_input(parse_input(str(path)), engine, ScoreOptions(models_dir=models, allow_other_bundle=True))
    assert (result.bundle, result.bundle_version) == (BUNDLE, 1)
    # Given the recorded version, the API replays to the very estimates the server sent.
    exact = score_input(parse_input(str(path)), NeedEngine.load(small_repository() / BUNDLE / "2"),
                        ScoreOptions(bundle_given=True))
    same(recording[1], exact.estimates)
    assert exact.bundle_source == "recorded in the session"
