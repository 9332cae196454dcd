"""The server's default across bundle names: any loaded version of any bundle becomes what
sessions that name no bundle get, is canaried against it by session bucket, promoted and
rolled back; one canary at a time reaches those sessions; the state file keeps it all;
unloading a version takes it out of the histories."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from helpcue.errors import ParameterError
from helpcue.server.config import ServerConfig
from helpcue.server.models.registry import ModelRegistry, canary_bucket
from helpcue_client import ModelAdminClient
from models_testing import BUNDLE, copy_version, session_ids, started, two_bundle_repository
from server_testing import RunningServer, status_of


@pytest.fixture(scope="module")
def repo() -> Path:
    return two_bundle_repository()


def _config(repo: Path, state: Path | None = None) -> ServerConfig:
    return ServerConfig(port=0, metrics_port=0, models_dir=repo, bundles=("default:1",), warm_up_perception=False,
                        state_file=state)


@pytest.fixture()
def server(repo: Path) -> Iterator[RunningServer]:
    with RunningServer(_config(repo)) as srv:
        yield srv


def _server(admin: ModelAdminClient) -> tuple[str, int, str, int, float, list[tuple[str, int]]]:
    sd = admin.server_default()
    return (sd.bundle_name, sd.bundle_version, sd.canary.bundle_name, sd.canary.bundle_version, sd.canary_percent,
            [(h.bundle_name, h.bundle_version) for h in sd.history])


def test_a_canary_across_bundles_follows_the_bucket_rule(server: RunningServer) -> None:
    with ModelAdminClient(server.target) as admin:
        admin.load(BUNDLE, 1)
        # lab 1 is lab's own default: without server_default the refusal says what to do.
        code, details = status_of(lambda: admin.set_canary(BUNDLE, 1, 30.0))
        assert code == grpc.StatusCode.FAILED_PRECONDITION
        assert "is the default of 'lab' already; to canary it against the server's default ('default' version 1)" \
            in details and "set server_default" in details
        admin.set_canary(BUNDLE, 1, 30.0, server_default=True)
        assert _server(admin) == ("default", 1, BUNDLE, 1, 30.0, [])
        ids = [f"s{i}" for i in range(24)]
        got = {i: started(server.target, i) for i in ids}
        assert got == {i: (BUNDLE, 1) if canary_bucket(i) < 3000 else ("default", 1) for i in ids}
        assert {v for v in got.values()} == {(BUNDLE, 1), ("default", 1)}  # both sides seen
        versions = {(v.bundle_name, v.bundle_version): v for v in admin.list()}
        lab, default = versions[(BUNDLE, 1)], versions[("default", 1)]
        assert (lab.server_canary_percent, lab.server_default, default.server_default) == (30.0, False, True)
        assert lab.sessions_canary == sum(1 for v in got.values() if v == (BUNDLE, 1))
        # A session that names a bundle is not in the server canary.
        inside = next(i for i in ids if canary_bucket(i) < 3000)
        assert started(server.target, inside, bundle="default") == ("default", 1)
        # 0 % ends it.
        admin.set_canary(BUNDLE, 0, 0.0, server_default=True)
        assert started(server.target, inside) == ("default", 1) and _server(admin)[2:5] == ("", 0, 0.0)


def test_one_canary_at_a_time_reaches_the_sessions_that_name_no_bundle(server: RunningServer, repo: Path,
                                                                       tmp_path: Path) -> None:
    second = copy_version(repo / "default" / "1", tmp_path, 2)  # default 2: the same files, another version
    with ModelAdminClient(server.target) as admin:
        admin.load(BUNDLE, 1)
        admin.load(path=str(second))
        code, details = status_of(lambda: admin.set_canary("default", 1, 10.0, server_default=True))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "is the server's default already" in details
        admin.set_canary(BUNDLE, 1, 10.0, server_default=True)
        # The server's default bundle cannot get a canary of its own meanwhile ...
        code, details = status_of(lambda: admin.set_canary("default", 2, 5.0))
        assert code == grpc.StatusCode.FAILED_PRECONDITION
        assert "a server-wide canary ('lab' version 1, 10 %) reaches the sessions of the server's default bundle " \
               "'default': end it first" in details
        # ... nor the other way round.
        admin.set_canary(BUNDLE, 0, 0.0, server_default=True)
        admin.set_canary("default", 2, 5.0)
        code, details = status_of(lambda: admin.set_canary(BUNDLE, 1, 10.0, server_default=True))
        assert code == grpc.StatusCode.FAILED_PRECONDITION
        assert "the server's default bundle 'default' has a canary of its own (version 2, 5 %)" in details
        admin.set_canary("default", 0, 0.0)
        # Unloading the candidate ends the server canary.
        admin.set_canary(BUNDLE, 1, 10.0, server_default=True)
        admin.unload(BUNDLE, 1)
        assert _server(admin) == ("default", 1, "", 0, 0.0, [])


def test_promote_and_roll_back_across_bundles(server: RunningServer) -> None:
    inside, outside = session_ids(50.0)
    with ModelAdminClient(server.target) as admin:
        admin.load(BUNDLE, 1)
        code, details = status_of(lambda: admin.rollback(server_default=True))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "no earlier default" in details
        admin.set_canary(BUNDLE, 1, 50.0, server_default=True)
        resp = admin.set_default(BUNDLE, 1, server_default=True)  # promotion ends the server canary
        assert (resp.previous_server_default.bundle_name, resp.previous_server_default.bundle_version) == ("default", 1)
        assert _server(admin) == (BUNDLE, 1, "", 0, 0.0, [("default", 1)])
        assert started(server.target, inside) == started(server.target, outside) == (BUNDLE, 1)
        # The bundle's own rollback has nothing to undo, and says where the server's was.
        code, details = status_of(lambda: admin.rollback())
        assert code == grpc.StatusCode.FAILED_PRECONDITION
        assert "the server's default was 'default' version 1 before" in details
        back = admin.rollback(server_default=True)
        assert (back.from_bundle_name, back.from_version, back.to_bundle_name, back.to_version) == (
            BUNDLE, 1, "default", 1)
        assert _server(admin) == ("default", 1, "", 0, 0.0, [])
        assert started(server.target, outside) == ("default", 1)


def test_the_state_file_keeps_the_server_default_and_its_canary(repo: Path, tmp_path: Path) -> None:
    state = tmp_path / "serving.json"
    with RunningServer(_config(repo, state)) as srv, ModelAdminClient(srv.target) as admin:
        admin.load(BUNDLE, 1)
        admin.set_default(BUNDLE, 1, server_default=True)
        admin.set_canary("default", 1, 20.0, server_default=True)  # the old default, as a canary now
        before = _server(admin)
    doc = json.loads(state.read_text())
    assert doc["format"] == 2
    assert doc["server"] == {"default_bundle": BUNDLE, "history": [{"bundle": "default", "version": 1}],
                             "canary": {"bundle": "default", "version": 1, "percent": 20.0}}
    with RunningServer(_config(repo, state)) as srv, ModelAdminClient(srv.target) as admin:
        assert _server(admin) == before == (BUNDLE, 1, "default", 1, 20.0, [("default", 1)])
        inside, outside = session_ids(20.0)
        assert (started(srv.target, inside), started(srv.target, outside)) == (("default", 1), (BUNDLE, 1))
        # Unloading a version takes it out of the history too (a restart could not restore it).
        admin.set_canary("default", 0, 0.0, server_default=True)
        admin.unload("default", 1)
        assert _server(admin) == (BUNDLE, 1, "", 0, 0.0, [])
    assert json.loads(state.read_text())["server"]["history"] == []


def test_a_format_1_state_file_still_starts(repo: Path, tmp_path: Path) -> None:
    state = tmp_path / "serving.json"
    lab = str((repo / BUNDLE / "1").resolve())
    state.write_text(json.dumps({"format": 1, "bundles": {BUNDLE: {"loaded": [{"version": 1, "path": lab}],
                                                                   "default": 1, "history": []}}}))
    reg = ModelRegistry.from_config(_config(repo, state))
    try:
        assert reg.server.current() == ("default", 1) and (BUNDLE, 1) in reg.engines
        assert json.loads(state.read_text())["server"]["default_bundle"] == "default"  # rewritten as format 2
    finally:
        reg.close()


@pytest.mark.parametrize(("server_part", "message"), [
    ({"default_bundle": "nope"}, "server.default_bundle: expected one of the bundles ['default', 'lab'], got 'nope'"),
    ({"default_bundle": BUNDLE, "history": [{"bundle": "default", "version": 7}]},
     "server.history[0]: 'default' version 7 is not among the loaded"),
    ({"default_bundle": BUNDLE, "canary": {"bundle": BUNDLE, "version": 1, "percent": 5}},
     "server.canary: 'lab' version 1 is the server's default already"),
    ({"default_bundle": BUNDLE, "canary": {"bundle": "default", "version": 1, "percent": 0}},
     "server.canary: expected {'bundle': NAME, 'version': N, 'percent': (0, 100]}"),
])
def test_a_bad_server_part_stops_the_start(repo: Path, tmp_path: Path, server_part: dict[str, object],
                                           message: str) -> None:
    def entry(name: str) -> dict[str, object]:
        return {"loaded": [{"version": 1, "path": str((repo / name / "1").resolve())}], "default": 1, "history": []}

    state = tmp_path / "serving.json"
    state.write_text(json.dumps({"format": 2, "bundles": {"default": entry("default"), BUNDLE: entry(BUNDLE)},
                                 "server": server_part}))
    with pytest.raises(ParameterError, match="remove the file") as info:
        ModelRegistry.from_config(_config(repo, state))
    assert message in str(info.value)


def test_the_metrics_say_what_sessions_naming_no_bundle_get(server: RunningServer) -> None:
    import urllib.request

    assert server.server is not None
    with ModelAdminClient(server.target) as admin:
        admin.load(BUNDLE, 1)
        admin.set_canary(BUNDLE, 1, 12.5, server_default=True)
        with urllib.request.urlopen(f"http://127.0.0.1:{server.server.metrics_port}/metrics", timeout=10) as r:
            text = r.read().decode()
        assert 'helpcue_server_default{name="default",version="1"} 1.0' in text
        assert 'helpcue_server_canary_percent{name="lab",version="1"} 12.5' in text
        admin.set_default(BUNDLE, 1, server_default=True)
        with urllib.request.urlopen(f"http://127.0.0.1:{server.server.metrics_port}/metrics", timeout=10) as r:
            text = r.read().decode()
        assert 'helpcue_server_default{name="lab",version="1"} 1.0' in text
        assert 'helpcue_server_default{name="default"' not in text and "helpcue_server_canary_percent{" not in text
