"""Snapshots from clients are untrusted: sealed by the server, checked field by field.

Against a real server on port 0 whose snapshot key the test knows (a snapshot_keys_file),
so that crafted payloads can be sealed as a holder of the deployment's key would: the
seal refuses hand-made and altered snapshots, the field checks refuse the ones that once
wedged the engine thread (a time of 1e300, ``k_next`` of -1e15), and after every refusal
the server still serves another session.
"""

from __future__ import annotations

import itertools
import json
import secrets
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from helpcue.engine import NeedEngine
from helpcue.snapshots import SnapshotBinding, SnapshotKeys, seal, unseal
from helpcue_client import messages as m
from server_testing import RunningServer, estimates_of, offline_estimates, run_session, same

KEY_HEX = "11" * 32
OLD_KEY_HEX = "22" * 32


@pytest.fixture(scope="module")
def keys_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("keys") / "snapshot.keys"
    path.write_text(f"# rotated in 2026\nnew {KEY_HEX}\nold {OLD_KEY_HEX}\n")
    path.chmod(0o600)
    return path


@pytest.fixture(scope="module")
def server(default_bundle_dir: object, keys_file: Path) -> Iterator[RunningServer]:
    with RunningServer(port=0, metrics_port=None, snapshot_keys_file=keys_file) as s:
        yield s


@pytest.fixture(scope="module")
def keys(keys_file: Path) -> SnapshotKeys:
    return SnapshotKeys.from_file(keys_file)


GAZE = [m.gaze_sample(i / 30, 0.02, 0.45 if (i // 70) % 2 == 0 else 0.01) for i in range(240)]


_ids = itertools.count()


def bound(payload: bytes, keys: SnapshotKeys, sid: str | None = None) -> bytes:
    """``payload`` sealed as a holder of the deployment's key would, for this test's
    (anonymous) principal, a session id of its own and a fresh nonce."""
    binding = SnapshotBinding(sid or f"crafted-{next(_ids)}", "anonymous", time.time() + 600, secrets.token_hex(16))
    return seal(payload, keys, binding)


def payload_of(data: bytes, keys: SnapshotKeys) -> bytes:
    return unseal(data, keys)[1]


def real_snapshot(server: RunningServer, name: str) -> bytes:
    """The sealed snapshot of a live session 3 s in (each call its own session id: the
    session stays detached, and its id reserved, after the stream is closed)."""
    sid = f"{name}-{next(_ids)}"
    with server.client() as c:
        stream = c.session(m.session_config(session_id=sid, lateness_budget_s=0.0), iter(GAZE[:92]), send_end=False)
        started = next(stream).started
        for o in stream:
            if o.HasField("estimate") and o.estimate.time_s >= 3.0 - 1e-9:
                break
        data = bytes(c.get_session_state(sid, started.resume_token).snapshot)
        stream.close()
    return data


def resume(server: RunningServer, snapshot: bytes, inputs: list[Any] | None = None) -> tuple[grpc.StatusCode, str]:
    """Resume from ``snapshot``; the status it ends with and its details, within 30 s."""
    t0 = time.monotonic()
    try:
        with server.client() as c:
            run_session(c, m.session_config(resume_snapshot=snapshot, lateness_budget_s=0.0),
                        inputs if inputs is not None else [])
    except grpc.RpcError as exc:
        assert isinstance(exc, grpc.Call)
        code, details = exc.code(), exc.details() or ""
    else:
        code, details = grpc.StatusCode.OK, ""
    assert time.monotonic() - t0 < 30.0
    return code, details


def still_serving(server: RunningServer, engine: NeedEngine) -> None:
    """Another session gets its estimates, equal to the engine's."""
    with server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.0), GAZE[:60])
    same(estimates_of(out), offline_estimates(engine, GAZE[:60]))


def test_a_sealed_snapshot_resumes(server: RunningServer, engine: NeedEngine, keys: SnapshotKeys) -> None:
    data = real_snapshot(server, "good")
    assert data.startswith(b"HCS2")
    assert json.loads(payload_of(data, keys))["format"] == 2
    code, _ = resume(server, data, GAZE[92:])
    assert code == grpc.StatusCode.OK


def test_unsealed_altered_and_foreign_snapshots_are_refused(server: RunningServer, engine: NeedEngine,
                                                            keys: SnapshotKeys) -> None:
    data = real_snapshot(server, "forge")
    payload = json.loads(payload_of(data, keys))
    raw = json.dumps(payload).encode()
    code, details = resume(server, raw)  # the bare JSON, as clients could send before
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "not a sealed snapshot" in details
    assert "config.resume_snapshot" in details
    payload["lang"] = [[3.5, 50, "help"]]  # p_help = 50
    altered = data[: len(data) - len(payload_of(data, keys))] + json.dumps(payload).encode()
    code, details = resume(server, altered)
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "seal does not match" in details
    foreign = bound(raw, SnapshotKeys((("elsewhere", b"\x33" * 32),)))
    code, details = resume(server, foreign)
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "'elsewhere'" in details
    old = bound(raw, SnapshotKeys((("old", bytes.fromhex(OLD_KEY_HEX)),)))  # rotation: the old key still opens
    assert resume(server, old, GAZE[92:])[0] == grpc.StatusCode.OK
    still_serving(server, engine)


def _mutated(payload: dict[str, Any], path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    out: dict[str, Any] = json.loads(json.dumps(payload))
    node = out
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return out


@pytest.mark.parametrize(("path", "value", "field"), [
    (("last_gaze_t",), 1e300, "last_gaze_t"),
    (("last_gaze_t",), 10**400, "last_gaze_t"),  # an integer beyond a double: OverflowError, once UNKNOWN
    (("k_next",), -10**15, "k_next"),
    (("k_next",), 10**15, "k_next"),
    (("lang",), [[1e300, 0.5, "help"]], "lang[0].end_s"),
    (("lang_cur",), [1e300, 0.5, "help"], "lang_cur.end_s"),
    (("last_gaze_t",), 3.0 + 700.0, "last_gaze_t"),  # beyond the server's max_input_gap_s (600 s)
    (("lang",), [[3.5, 50, "help"]], "lang[0].p_help"),
    (("window", 0, 2), 7.0, "window[0].language"),
    (("analyzer", "cur"), "Sideways", "analyzer.cur"),
    (("analyzer", "offset_y"), "0.3", "analyzer.offset_y"),
    (("classifier", "since"), -5.0, "classifier.since"),
    (("start_s",), "zero", "start_s"),
    (("late_utterances",), 1.5, "late_utterances"),
    (("robot",), [[0.0, 1.0]] * 200_000, "robot"),
    (("pending",), [[3.05, 0.0, 0.0, 1.0, True]], "pending[0].t_s"),
    (("pending",), [[3.0, 0.0, 0.0, 1.0, "yes"]], "pending[0].face"),
])
def test_crafted_snapshot_fields_are_refused(server: RunningServer, engine: NeedEngine, keys: SnapshotKeys,
                                             path: tuple[Any, ...], value: Any, field: str) -> None:
    """Each once wedged the engine thread, moved P(need) or cost memory; now INVALID_ARGUMENT
    naming the value, and the next session is served."""
    payload = json.loads(payload_of(real_snapshot(server, "craft"), keys))
    code, details = resume(server, bound(json.dumps(_mutated(payload, path, value)).encode(), keys),
                           [m.gaze_sample(3.1, 0.0, 0.0), m.end()])
    assert code == grpc.StatusCode.INVALID_ARGUMENT, details
    assert f"config.resume_snapshot.{field}" in details
    still_serving(server, engine)


@pytest.mark.parametrize("payload", [
    b'{"format": 1, "start_s": Infinity}',
    b'{"format": 1, "start_s": NaN}',
    b"[" * 100_000 + b"]" * 100_000,
    b'{"format": 1, "start_s": 0.0, "k_next": 0, "last_tick_t": null, "last_gaze_t": null}',
    b"\xff\xfe not utf-8",
])
def test_malformed_payloads_are_invalid_argument(server: RunningServer, keys: SnapshotKeys, payload: bytes) -> None:
    code, details = resume(server, bound(payload, keys))
    assert code == grpc.StatusCode.INVALID_ARGUMENT, details
    assert "config.resume_snapshot" in details


def test_snapshot_size_is_bounded(keys: SnapshotKeys) -> None:
    from helpcue.errors import InputError
    from helpcue.snapshots import MAX_SNAPSHOT_BYTES

    with pytest.raises(InputError, match="at most"):
        unseal(bound(b" " * (MAX_SNAPSHOT_BYTES + 1), keys), keys)


def test_keys_file_errors(tmp_path: Path) -> None:
    from helpcue.errors import ParameterError

    for text, message in [("", "no keys"), ("k1 abcd\n", "at least 32"), ("k1 zz" + "0" * 62 + "\n", "hexadecimal"),
                          (f"bad/id {KEY_HEX}\n", "key id"), (f"k {KEY_HEX}\nk {OLD_KEY_HEX}\n", "twice"),
                          ("just-one-word\n", "KEY_ID HEX_SECRET")]:
        path = tmp_path / "k"
        path.write_text(text)
        with pytest.raises(ParameterError, match=message) as info:
            SnapshotKeys.from_file(path)
        assert info.value.field == "snapshot_keys_file"
