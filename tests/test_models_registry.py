"""The model registry against a live server: loads that must be rejected (each corrupt
bundle with its message, the serving versions untouched), validation, the admin scope,
and the ``helpcue models`` command line."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import grpc
import pytest
from helpcue.commands.models import LIST_LEGEND
from helpcue.server.config import ServerConfig
from helpcue.server.models.validation import load_version
from helpcue.server.transport.admin import MAX_METRICS, flat_metrics
from helpcue_client import ConnectOptions, ModelAdminClient
from helpcue_client import messages as m
from models_testing import (
    BUNDLE,
    Stream,
    copy_version,
    read_manifest_json,
    rehash,
    repository_config,
    small_repository,
    write_manifest,
)
from server_testing import REPO, RunningServer, status_of

ROBOT = "robot-token-0123456789abcdef"
ADMIN = "admin-token-0123456789abcdef"


@pytest.fixture(scope="module")
def repo() -> Path:
    return small_repository()


@pytest.fixture(scope="module")
def server(repo: Path) -> Iterator[RunningServer]:
    with RunningServer(repository_config(repo)) as srv:
        yield srv


def _listing(admin: ModelAdminClient) -> list[tuple[str, int, int, str]]:
    return [(v.bundle_name, v.bundle_version, v.status, v.files_sha256) for v in admin.list()]


def _flip_byte(folder: Path) -> None:
    data = bytearray((folder / "fusion.onnx").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (folder / "fusion.onnx").write_bytes(bytes(data))


def _garbage_onnx(folder: Path) -> None:
    (folder / "fusion.onnx").write_bytes(b"this is not an ONNX graph" * 40)
    rehash(folder, "fusion.onnx")


def _missing_file(folder: Path) -> None:
    (folder / "text.onnx").unlink()


def _fusion_of_other_window(folder: Path) -> None:
    # Version 3's forest takes windows of 12 (36 features); this bundle's window is 20.
    shutil.copy(small_repository() / BUNDLE / "3" / "fusion.onnx", folder / "fusion.onnx")
    rehash(folder, "fusion.onnx")


def _fusion_as_text_model(folder: Path) -> None:
    shutil.copy(folder / "fusion.onnx", folder / "text.onnx")
    rehash(folder, "text.onnx")


def _manifest_edit(edit: Callable[[dict[str, object]], None]) -> Callable[[Path], None]:
    def apply(folder: Path) -> None:
        manifest = read_manifest_json(folder)
        edit(manifest)
        write_manifest(folder, manifest)
    return apply


def _unknown_param(manifest: dict[str, object]) -> None:
    manifest["engine"]["fusion"]["speed_hz"] = 3.0  # type: ignore[index]


def _window_mismatch(manifest: dict[str, object]) -> None:
    manifest["engine"]["fusion"]["window_len"] = 10  # type: ignore[index]


def _golden_off(manifest: dict[str, object]) -> None:
    golden = manifest["golden"]
    golden["fusion_p_need"][0] += 0.05  # type: ignore[index]


def _no_golden(manifest: dict[str, object]) -> None:
    del manifest["golden"]


CORRUPT = {
    "checksum mismatch": (_flip_byte, "manifest.files.fusion.onnx: checksum mismatch for fusion.onnx"),
    "corrupt ONNX": (_garbage_onnx, "cannot load ONNX model fusion.onnx"),
    "missing file": (_missing_file, "manifest.files.text.onnx: missing file"),
    "fusion input of another window": (_fusion_of_other_window,
                                       "fusion model input shape [None, 36] does not match window_len=20"),
    "fusion graph as the text model": (_fusion_as_text_model,
                                       "components.text.files.model: naive_bayes text model has no input 'text'"),
    "window the forest was not trained on": (_manifest_edit(_window_mismatch),
                                             "does not match window_len=10 (the window layout: expected [N, 30])"),
    "unknown parameter": (_manifest_edit(_unknown_param), "engine.fusion.speed_hz: unknown parameter"),
    "golden pair off": (_manifest_edit(_golden_off), "golden.fusion_p_need: the model gives"),
    "no golden pair": (_manifest_edit(_no_golden), "manifest.golden: the manifest has no golden"),
}


@pytest.mark.parametrize("case", list(CORRUPT))
def test_corrupt_bundle_is_rejected_and_serving_versions_stay(
    case: str, server: RunningServer, repo: Path, tmp_path: Path
) -> None:
    corrupt, message = CORRUPT[case]
    folder = copy_version(repo / BUNDLE / "2", tmp_path, 7)
    load_version(folder)  # the copy itself is a valid bundle
    corrupt(folder)
    with ModelAdminClient(server.target) as admin, server.client() as client:
        before = _listing(admin)
        stream = Stream(client, session_id=f"while-{case.replace(' ', '-')}", duration_s=2.0, step_s=0.0).start()
        code, details = status_of(lambda: admin.load(path=str(folder)))
        assert code == grpc.StatusCode.FAILED_PRECONDITION
        assert message in details
        assert _listing(admin) == before
        check = admin.validate(path=str(folder))
        assert not check.valid and message in check.problem
        stream.join()
        assert stream.error is None and stream.kinds()[-1] == "ended"
        assert {e.bundle_version for e in stream.estimates()} == {1}


def test_loads_that_name_what_is_not_there(server: RunningServer, repo: Path, tmp_path: Path) -> None:
    with ModelAdminClient(server.target) as admin:
        code, details = status_of(lambda: admin.load(BUNDLE, 9))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "bundle 'lab' version 9 not found" in details
        # The same version number with other files: versions are immutable.
        other = copy_version(repo / BUNDLE / "2", tmp_path, 1)
        code, details = status_of(lambda: admin.load(path=str(other)))
        assert code == grpc.StatusCode.FAILED_PRECONDITION
        assert "'lab' version 1 is loaded already with other files" in details
        # A folder whose manifest is another version than the one asked for.
        code, details = status_of(lambda: admin.load(BUNDLE, 2, path=str(other)))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "holds version 1, not 2" in details
        assert [v.bundle_version for v in admin.list()] == [1]


def test_load_validates_warms_and_lists(server: RunningServer, repo: Path) -> None:
    with ModelAdminClient(server.target) as admin, server.client() as client:
        resp = admin.validate(BUNDLE, 2)
        assert resp.valid and [c.name for c in resp.checks] == [
            "manifest", "checksums", "digest", "onnx.text", "onnx.fusion", "golden.text", "golden.fusion", "evidence",
            "warm_up"]
        assert [v.bundle_version for v in admin.list()] == [1]  # validate loads nothing
        loaded = admin.load(BUNDLE, 2)
        assert not loaded.already_loaded and loaded.version.warm_time_s > 0
        assert admin.load(BUNDLE, 2).already_loaded
        versions = {v.bundle_version: v for v in admin.list(BUNDLE)}
        assert set(versions) == {1, 2}
        assert versions[1].status == 2 and versions[2].status == 1  # DEFAULT, LOADED
        manifest = read_manifest_json(repo / BUNDLE / "2")
        # The listed metrics are the manifest's, headline and scenarios first, up to the cap.
        assert dict(versions[2].metrics) == pytest.approx(flat_metrics(manifest["metrics"]))
        assert 0 < len(versions[2].metrics) <= MAX_METRICS
        assert versions[2].metrics["headline.fusion_f1"] == pytest.approx(manifest["metrics"]["headline"]["fusion_f1"])
        assert versions[2].text_model_kind == "naive_bayes" and versions[2].window_len == 20
        # Loaded but not the default: new sessions still get 1; asking for 2 gets 2.
        out = list(client.session(m.session_config(bundle_name=BUNDLE), [m.gaze_sample(0.5, 0.0, 0.0)]))
        assert out[0].started.bundle_version == 1
        out = list(client.session(m.session_config(bundle_name=BUNDLE, bundle_version=2),
                                  [m.gaze_sample(0.5, 0.0, 0.0)]))
        assert out[0].started.bundle_version == 2
        assert {v.bundle_version: v.sessions_explicit for v in admin.list()}[2] == 1
        admin.unload(BUNDLE, 2)
        assert [v.bundle_version for v in admin.list()] == [1]


def test_admin_calls_need_the_admin_scope(repo: Path, tmp_path: Path) -> None:
    tokens = tmp_path / "tokens"
    tokens.write_text(f"{ROBOT} robot robot-1\n{ADMIN} admin ops\n")
    tokens.chmod(0o600)
    config = ServerConfig(port=0, metrics_port=None, models_dir=repo, bundles=(f"{BUNDLE}:1",),
                          warm_up_perception=False, tokens_file=tokens)
    with RunningServer(config) as srv:
        for token, code in ((None, grpc.StatusCode.UNAUTHENTICATED), (ROBOT, grpc.StatusCode.PERMISSION_DENIED)):
            with ModelAdminClient(srv.target, ConnectOptions(token=token)) as admin:
                assert status_of(admin.list)[0] == code
                assert status_of(lambda a=admin: a.load(BUNDLE, 2))[0] == code
        with ModelAdminClient(srv.target, ConnectOptions(token=ADMIN)) as admin:
            assert [v.bundle_version for v in admin.list()] == [1]
        # The CLI reads the token from HELPCUE_ADMIN_TOKEN.
        env = {**os.environ, "HELPCUE_ADMIN_TOKEN": ADMIN}
        run = subprocess.run([sys.executable, "-m", "helpcue.cli", "models", "list", "--json", "--target", srv.target],
                             capture_output=True, text=True, env=env, cwd=REPO, timeout=60)
        assert run.returncode == 0, run.stderr
        assert [v["bundle_version"] for v in json.loads(run.stdout)["versions"]] == [1]


def test_cli_against_a_live_server(server: RunningServer, repo: Path, tmp_path: Path) -> None:
    def helpcue(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "helpcue.cli", "models", *args, "--target", server.target],
                              capture_output=True, text=True, cwd=REPO, timeout=120)

    bad = copy_version(repo / BUNDLE / "2", tmp_path, 8)
    _flip_byte(bad)
    run = helpcue("load", "--path", str(bad))
    assert run.returncode == 1 and "FAILED_PRECONDITION" in run.stderr and "checksum mismatch" in run.stderr
    run = helpcue("validate", BUNDLE, "2")
    assert run.returncode == 0 and "valid: lab version 2" in run.stdout
    run = helpcue("load", BUNDLE, "2")
    assert run.returncode == 0 and "ok  golden.fusion" in run.stdout
    run = helpcue("canary", BUNDLE, "2", "20")
    assert run.returncode == 0 and "20 % of new sessions -> version 2" in run.stdout
    run = helpcue("list")
    assert run.returncode == 0
    lines = run.stdout.splitlines()
    assert lines[0].startswith(f"server default: {BUNDLE} version 1 (sessions that name no bundle)"), lines
    assert lines[1].split()[:3] == ["bundle", "ver", "in"] and "for no-bundle" in lines[1]
    rows = {line.split()[1]: line.split() for line in lines[2:4]}
    # Two kinds of default, each named as such: version 1 is lab's default version and,
    # lab being the server's only bundle, also what sessions that name no bundle get.
    assert rows["1"][2] == "bundle-default" and rows["1"][8] == "server-default"
    assert rows["2"][2] == "canary" and rows["2"][5] == "20.00" and rows["2"][8] == "-"
    legend_end = 4 + len(LIST_LEGEND)
    assert lines[4:legend_end] == list(LIST_LEGEND)
    # Then each version's held-out figures per scenario kind, where its manifest has them.
    headings = [line for line in lines[legend_end:] if "held-out figures per scenario kind" in line]
    assert all(h.startswith(f"{BUNDLE} ") for h in headings)
    assert helpcue("set-default", BUNDLE, "2").returncode == 0
    run = helpcue("rollback", BUNDLE)
    assert run.returncode == 0 and "default version 2 -> 1" in run.stdout
    run = helpcue("unload", BUNDLE, "1")
    assert run.returncode == 1 and "is the default" in run.stderr
    assert helpcue("unload", BUNDLE, "2").returncode == 0
    run = subprocess.run([sys.executable, "-m", "helpcue.cli", "models", "validate", "--local", "--path", str(bad)],
                         capture_output=True, text=True, cwd=REPO, timeout=60)
    assert run.returncode == 1 and "invalid: manifest.files.fusion.onnx: checksum mismatch" in run.stdout
