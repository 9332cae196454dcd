"""The serving state survives a restart (``--state-file``): loaded versions, the default,
its history and the canary come back; a bad or stale file stops the start with a
precise error instead of quietly serving another version."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from helpcue.errors import BundleError, ParameterError
from helpcue.server.config import ServerConfig
from helpcue.server.models.registry import ModelRegistry, canary_bucket
from helpcue_client import ModelAdminClient
from helpcue_client.proto import model_admin_pb2 as apb
from models_testing import BUNDLE, Stream, copy_version, small_repository
from server_testing import RunningServer


@pytest.fixture(scope="module")
def repo() -> Path:
    return small_repository()


def _config(repo: Path, state: Path, bundles: tuple[str, ...] = (f"{BUNDLE}:1",)) -> ServerConfig:
    return ServerConfig(port=0, metrics_port=None, models_dir=repo, bundles=bundles, warm_up_perception=False,
                        state_file=state)


def _serving(admin: ModelAdminClient) -> dict[int, tuple[int, float]]:
    return {v.bundle_version: (v.status, v.canary_percent) for v in admin.list(BUNDLE)}


def test_default_history_and_canary_come_back_after_a_restart(repo: Path, tmp_path: Path) -> None:
    state = tmp_path / "serving.json"
    extra = copy_version(repo / BUNDLE / "2", tmp_path / "elsewhere", 5)  # a version loaded by folder path
    with RunningServer(_config(repo, state)) as srv, ModelAdminClient(srv.target) as admin:
        assert json.loads(state.read_text())["bundles"][BUNDLE]["default"] == 1  # written at start
        admin.load(BUNDLE, 2)
        admin.load(BUNDLE, 3)
        admin.load(path=str(extra))
        admin.set_default(BUNDLE, 2)
        admin.set_canary(BUNDLE, 3, 25.0)
        before = _serving(admin)
    doc = json.loads(state.read_text())
    entry = doc["bundles"][BUNDLE]
    assert doc["format"] == 2
    assert doc["server"] == {"default_bundle": BUNDLE, "history": [], "canary": None}
    assert [item["version"] for item in entry["loaded"]] == [1, 2, 3, 5]
    assert entry["loaded"][3]["path"] == str(extra.resolve())
    assert (entry["default"], entry["history"], entry["canary"]) == (2, [1], {"version": 3, "percent": 25.0})
    assert before == {1: (apb.VERSION_STATUS_LOADED, 0.0), 2: (apb.VERSION_STATUS_DEFAULT, 0.0),
                      3: (apb.VERSION_STATUS_CANARY, 25.0), 5: (apb.VERSION_STATUS_LOADED, 0.0)}

    # Restarted with the same flags: the promoted default, not the highest version, serves.
    with RunningServer(_config(repo, state)) as srv, ModelAdminClient(srv.target) as admin, srv.client() as client:
        assert _serving(admin) == before
        stream = Stream(client, session_id="after-restart-control", duration_s=1.0, step_s=0.0).start()
        stream.join()
        assert stream.error is None
        expected = 3 if canary_bucket("after-restart-control") < 2500 else 2
        assert stream.estimates() and {e.bundle_version for e in stream.estimates()} == {expected}
        # The history came back too: a rollback returns to version 1 (and ends the canary).
        back = admin.rollback(BUNDLE)
        assert (back.from_version, back.to_version) == (2, 1)
        admin.unload(BUNDLE, 5)
    entry = json.loads(state.read_text())["bundles"][BUNDLE]
    assert (entry["default"], entry["history"], entry["canary"]) == (1, [], None)
    assert [item["version"] for item in entry["loaded"]] == [1, 2, 3]


def test_without_a_state_file_the_highest_loaded_version_is_the_default(repo: Path) -> None:
    reg = ModelRegistry.from_config(ServerConfig(models_dir=repo, bundles=(f"{BUNDLE}:1", f"{BUNDLE}:2"),
                                                 warm_up_perception=False))
    try:
        assert reg.defaults == {BUNDLE: 2} and reg.state_file is None
    finally:
        reg.close()


@pytest.mark.parametrize(("content", "message"), [
    ("{not json", "cannot read it"),
    (json.dumps({"format": 3, "bundles": {}}), "expected {'format': 2 (or 1)"),
    (json.dumps({"format": 1, "bundles": {BUNDLE: {"loaded": [], "default": 1}}}), "lab.loaded: expected a non-empty"),
    (json.dumps({"format": 1, "bundles": {BUNDLE: {"loaded": [{"version": 1, "path": "x"}], "default": 4}}}),
     "bundles.lab.default: version 4 is not among the loaded [1]"),
    (json.dumps({"format": 1, "bundles": {BUNDLE: {"loaded": [{"version": 1, "path": "x"}], "default": 1,
                                                   "canary": {"version": 1, "percent": 10}}}}),
     "bundles.lab.canary: version 1 is the default already"),
    (json.dumps({"format": 1, "bundles": {BUNDLE: {"loaded": [{"version": 0, "path": "x"}], "default": 1}}}),
     "bundles.lab.loaded[0].version: expected a positive version, got 0"),
])
def test_a_malformed_state_file_stops_the_start(repo: Path, tmp_path: Path, content: str, message: str) -> None:
    state = tmp_path / "serving.json"
    state.write_text(content)
    with pytest.raises(ParameterError, match="remove the file") as info:
        ModelRegistry.from_config(_config(repo, state))
    assert info.value.field == "state_file"
    assert message in str(info.value)
    assert state.read_text() == content  # left as it was, for the operator to look at


def test_a_version_that_no_longer_loads_stops_the_start(repo: Path, tmp_path: Path) -> None:
    state = tmp_path / "serving.json"
    gone = copy_version(repo / BUNDLE / "2", tmp_path / "moved", 6)
    with RunningServer(_config(repo, state)) as srv, ModelAdminClient(srv.target) as admin:
        admin.load(path=str(gone))
        admin.set_default(BUNDLE, 6)
    shutil.rmtree(gone)
    with pytest.raises(BundleError, match=r"cannot restore 'lab' version 6 from .*remove the file") as info:
        ModelRegistry.from_config(_config(repo, state))
    assert info.value.field == "state_file"
