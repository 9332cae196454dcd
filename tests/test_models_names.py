"""Bundle names are checked before they touch the filesystem: every ModelAdmin call, the
session config, scoring and the ``helpcue models`` command refuse a name that is not
1-64 characters of ``[A-Za-z0-9._-]`` (first a letter or digit, no ``..``) with
INVALID_ARGUMENT naming the field, and an unexpected error in an admin call ends it with
INTERNAL and is counted in ``helpcue_errors_total``."""

from __future__ import annotations

import subprocess
import sys
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path

import grpc
import pytest
from helpcue.bundle import check_bundle_name, resolve_bundle
from helpcue.errors import InputError
from helpcue_client import ModelAdminClient
from helpcue_client import messages as m
from models_testing import BUNDLE, copy_version, read_manifest_json, repository_config, small_repository, write_manifest
from server_testing import REPO, RunningServer, status_of


@pytest.fixture(scope="module")
def repo() -> Path:
    return small_repository()


@pytest.fixture(scope="module")
def server(repo: Path) -> Iterator[RunningServer]:
    with RunningServer(repository_config(repo)) as srv:
        yield srv


def bad_names(repo: Path) -> list[str]:
    return ["a" * 300, "../default", f"../{repo.name}/{BUNDLE}", f"{BUNDLE}/..", ".", "..", str(repo / BUNDLE),
            "/etc", f"{BUNDLE}\0", "a/b", ".hidden", "a..b", "-lab", "lab name", "läb", "a" * 65]


def errors_total(srv: RunningServer, code: str) -> float:
    assert srv.server is not None and srv.server.metrics_port
    with urllib.request.urlopen(f"http://127.0.0.1:{srv.server.metrics_port}/metrics", timeout=10) as resp:
        text = resp.read().decode()
    for line in text.splitlines():
        if line.startswith(f'helpcue_errors_total{{code="{code}"}}'):
            return float(line.split()[-1])
    return 0.0


def test_the_name_rule() -> None:
    for good in ("default", "lab", "lab-2", "a", "A.b_c-9", "x" * 64):
        assert check_bundle_name(good) == good
    for bad in [*bad_names(Path("/tmp/models")), ""]:
        with pytest.raises(InputError, match=r"^bundle_name: expected a bundle name"):
            check_bundle_name(bad)
    with pytest.raises(InputError, match=r"^bundle: "):  # resolve_bundle checks before it joins a path
        resolve_bundle("../default", 1, models_dir=Path("/tmp/models"), field="bundle")


def test_every_admin_call_refuses_a_bad_name(server: RunningServer, repo: Path) -> None:
    before = errors_total(server, "INVALID_ARGUMENT")
    calls: list[tuple[str, Callable[[ModelAdminClient, str], object]]] = [
        ("source.bundle_name", lambda a, n: a.load(n, 1)),
        ("source.bundle_name", lambda a, n: a.load(n)),
        ("source.bundle_name", lambda a, n: a.validate(n, 1)),
        ("source.bundle_name", lambda a, n: a.load(n, 1, path=str(repo / BUNDLE / "1"))),
        ("bundle_name", lambda a, n: a.set_default(n, 1)),
        ("bundle_name", lambda a, n: a.unload(n, 1)),
        ("bundle_name", lambda a, n: a.rollback(n)),
        ("bundle_name", lambda a, n: a.set_canary(n, 1, 10.0)),
        ("bundle_name", lambda a, n: a.list(n)),
    ]
    count = 0
    with ModelAdminClient(server.target) as admin:
        for name in bad_names(repo):
            for field, call in calls:
                code, details = status_of(lambda c=call, n=name: c(admin, n))
                assert code == grpc.StatusCode.INVALID_ARGUMENT, (name, field, code, details)
                assert details.startswith(f"{field}: expected a bundle name"), (name, details)
                count += 1
        assert [(v.bundle_name, v.bundle_version) for v in admin.list()] == [(BUNDLE, 1)]
    assert errors_total(server, "INVALID_ARGUMENT") - before == count


def test_sessions_and_scoring_refuse_a_bad_name(server: RunningServer, repo: Path) -> None:
    with server.client() as client:
        for name in bad_names(repo):
            code, details = status_of(lambda n=name: list(client.session(
                m.session_config(bundle_name=n), [m.gaze_sample(0.5, 0.0, 0.0)])))
            assert code == grpc.StatusCode.INVALID_ARGUMENT and details.startswith("config.bundle_name: expected")
            code, details = status_of(lambda n=name: client.score_utterance("help", bundle_name=n))
            assert code == grpc.StatusCode.INVALID_ARGUMENT and "bundle_name: expected a bundle name" in details


def test_a_bad_folder_path_is_invalid_argument(server: RunningServer) -> None:
    with ModelAdminClient(server.target) as admin:
        for path in ("/tmp/" + "a" * 300, "/tmp/lab\0"):
            code, details = status_of(lambda p=path: admin.load(path=p))
            assert code == grpc.StatusCode.INVALID_ARGUMENT and details.startswith("source.path: cannot use")


def test_a_manifest_value_of_the_wrong_shape_is_refused_and_counted(server: RunningServer, tmp_path: Path) -> None:
    # A manifest whose fusion classes are a number, not a list: the fusion loader used to
    # fail with a TypeError, outside helpcue's error tree (INTERNAL); the manifest's shape
    # is checked first now (tests/test_models_manifest_bounds.py has the other bounds).
    folder = copy_version(small_repository() / BUNDLE / "2", tmp_path, 5)
    manifest = read_manifest_json(folder)
    manifest["components"]["fusion"]["classes"] = 3
    write_manifest(folder, manifest)
    before = errors_total(server, "FAILED_PRECONDITION")
    with ModelAdminClient(server.target) as admin:
        code, details = status_of(lambda: admin.load(path=str(folder)))
        assert code == grpc.StatusCode.FAILED_PRECONDITION
        assert details.startswith("manifest.components.fusion.classes: expected a list of 1 to 16 integer class labels")
        assert [v.bundle_version for v in admin.list()] == [1]
    assert errors_total(server, "FAILED_PRECONDITION") == before + 1


def test_cli_refuses_a_bad_name(server: RunningServer, repo: Path) -> None:
    for args in (["load", "a" * 300], ["load", "../default", "1"], ["validate", "--local", str(repo / BUNDLE), "1"],
                 ["set-default", ".", "1"], ["canary", "lab/..", "1", "5"]):
        run = subprocess.run([sys.executable, "-m", "helpcue.cli", "models", *args, "--target", server.target],
                             capture_output=True, text=True, cwd=REPO, timeout=60)
        assert run.returncode == 2, (args, run.stderr)
        assert "helpcue models: error: bundle: expected a bundle name" in run.stderr, run.stderr
        assert "Traceback" not in run.stderr
