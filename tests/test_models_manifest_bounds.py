"""Every manifest value is bounded before it is used: loads by path of crafted manifests
are refused with the field named (FAILED_PRECONDITION, as any rejected bundle), and the
registry keeps answering. A version of 2**32 used to be loaded and then break
``ModelAdmin.List`` for good (INTERNAL: it does not fit the uint32 field); a deeply
nested manifest, an integer beyond a double or a list where an object belongs ended
INTERNAL. A structure-aware fuzz of the manifest (the real one, mutated value by value)
checks that validation only ever refuses with helpcue's own errors."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from helpcue.errors import HelpcueError
from helpcue.server.models.validation import load_version
from helpcue_client import ModelAdminClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from models_testing import BUNDLE, copy_version, read_manifest_json, repository_config, small_repository, write_manifest
from server_testing import RunningServer, status_of


@pytest.fixture(scope="module")
def repo() -> Path:
    return small_repository()


@pytest.fixture(scope="module")
def server(repo: Path) -> Iterator[RunningServer]:
    with RunningServer(repository_config(repo)) as srv:
        yield srv


def _nested(depth: int) -> Any:
    node: Any = 1
    for _ in range(depth):
        node = {"x": node}
    return node


def _set(manifest: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    node = manifest
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


@pytest.mark.parametrize(("path", "value", "field", "message"), [
    (("version",), 2**32, "manifest.version", "expected an integer in [1, 2147483647], got 4294967296"),
    (("version",), 2**31, "manifest.version", "expected an integer in [1, 2147483647]"),
    (("metrics", "deep"), _nested(40), "manifest.metrics.deep.x", "nested more than 32 levels deep"),
    (("engine", "gaze_models", "robot_speech_tail_s"), 10**400, "manifest.engine.gaze_models.robot_speech_tail_s",
     "expected an integer within ±2**53"),
    (("components", "fusion", "classes"), 2**32, "manifest.components.fusion.classes",
     "expected a list of 1 to 16 integer class labels"),
    (("components", "fusion"), 7, "manifest.components", "expected 'text' and 'fusion' components"),
    (("golden", "fusion_windows", 0, 0), 1e308, "golden.fusion_windows", "expected numbers in [0, 1]"),
    (("golden", "texts"), ["x"] * 300, "golden.texts", "expected a list of 1 to 256 texts"),
    (("files", "text.onnx"), "not-a-digest", "manifest.files.text.onnx", "a sha256 of 64 hex digits"),
])
def test_crafted_manifests_are_refused_and_list_still_answers(server: RunningServer, repo: Path, tmp_path: Path,
                                                              path: tuple[Any, ...], value: Any, field: str,
                                                              message: str) -> None:
    folder = copy_version(repo / BUNDLE / "1", tmp_path, 7)
    manifest = read_manifest_json(folder)
    _set(manifest, path, value)
    write_manifest(folder, manifest)  # with its digest: the checks below, not the digest, must refuse it
    with ModelAdminClient(server.target) as admin:
        code, details = status_of(lambda: admin.load(path=str(folder)))
        assert code == grpc.StatusCode.FAILED_PRECONDITION, details
        assert details.startswith(field), details
        assert message in details
        assert [v.bundle_version for v in admin.list()] == [1]


def test_a_manifest_nested_beyond_the_parser_is_refused(server: RunningServer, repo: Path, tmp_path: Path) -> None:
    folder = copy_version(repo / BUNDLE / "1", tmp_path, 8)
    text = (folder / "manifest.json").read_text()
    (folder / "manifest.json").write_text(text[:-2] + ', "training": ' + "[" * 100_000 + "]" * 100_000 + "}\n")
    with ModelAdminClient(server.target) as admin:
        code, details = status_of(lambda: admin.load(path=str(folder)))
        assert code == grpc.StatusCode.FAILED_PRECONDITION, details
        assert "manifest is not valid JSON: nested too deeply" in details
        assert [v.bundle_version for v in admin.list()] == [1]


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.sampled_from([10**400, -10**400, 2**32, 2**31]),
              st.floats(allow_nan=False), st.text(max_size=20), st.sampled_from(["text.onnx", "../x", "binary"])),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    if prefix:
        yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            if k not in ("metrics", "training"):  # free-form reports: only bounded, never read
                yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node[:2]):
            yield from _paths(v, (*prefix, i))


@pytest.fixture(scope="module")
def fuzz_folder(repo: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return copy_version(repo / BUNDLE / "1", tmp_path_factory.mktemp("fuzz"), 9)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_manifests_fail_only_with_helpcue_errors(fuzz_folder: Path, data: st.DataObject) -> None:
    manifest = read_manifest_json(fuzz_folder)
    original = json.dumps(manifest)
    path = data.draw(st.sampled_from(list(_paths(manifest))))
    _set(manifest, path, data.draw(json_values))
    (fuzz_folder / "manifest.json").write_text(json.dumps(manifest))
    try:
        load_version(fuzz_folder, warm=False)
    except HelpcueError:
        pass
    finally:
        (fuzz_folder / "manifest.json").write_text(original)
