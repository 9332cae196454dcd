"""A record dir that cannot be written, against a real server on port 0.

A session that asks to be recorded into a folder that is a file, read-only or full is
refused with UNIMPLEMENTED on ``config.record`` (it used to end UNKNOWN and stay active
for good, so that with ``max_sessions`` 1 every later session was refused), and leaves
no file. A disk that fills during a session stops the recording with a
``RECORDING_STOPPED`` warning; the session goes on to its end. Nothing is logged at ERROR
(there used to be a writer-thread traceback) and no file that cannot be read back stays.

A read-only folder and a full disk are small tmpfs mounts; mounting needs root with
CAP_SYS_ADMIN (as in the project's containers), and those tests say so when it is not there.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import grpc
import pytest
from helpcue.recordings.mcap import read_session_recording
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import VIDEO, RunningServer, estimates_of, run_session, status_of

C = grpc.StatusCode
GAZE = [m.gaze_sample(i / 30, 0.02, 0.45 if (i // 60) % 2 == 0 else 0.0) for i in range(120)]


@contextlib.contextmanager
def tmpfs(where: Path, *options: str) -> Iterator[Path]:
    """A tmpfs mounted at ``where`` (``size=2m``, ``ro``, ...), unmounted at the end."""
    where.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(options), "tmpfs", str(where)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root with CAP_SYS_ADMIN): {done.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False, capture_output=True)


@pytest.fixture()
def errors(caplog: pytest.LogCaptureFixture) -> Iterator[pytest.LogCaptureFixture]:
    with caplog.at_level(logging.WARNING):
        yield caplog
    bad = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert not bad, [r.getMessage() for r in bad]


def recorded(session_id: str) -> pb.ClientMessage:
    return pb.ClientMessage(config=pb.SessionConfig(session_id=session_id, record=True, lateness_budget_s=0.0,
                                                    queue_policy=pb.QUEUE_POLICY_BACKPRESSURE))


def refused_then_served(record_dir: Path, why: str) -> None:
    """With room for one session: the recorded one is refused, naming ``why``, and the next
    session (not recorded) is served, so the refused one was not left open."""
    with RunningServer(record_dir=record_dir, max_sessions=1, metrics_port=None, warm_up_perception=False) as s, \
            s.client() as c:
        code, details = status_of(lambda: run_session(c, recorded("rec"), GAZE[:30]))
        assert code == C.UNIMPLEMENTED, details
        assert details.startswith(f"config.record: this server cannot record now: record_dir {record_dir}: {why}")
        assert s.active() == 0
        assert len(estimates_of(run_session(c, m.session_config(lateness_budget_s=0.0), GAZE))) == 4


def test_a_record_dir_that_is_a_file(tmp_path: Path, errors: pytest.LogCaptureFixture,
                                     default_bundle_dir: object) -> None:
    target = tmp_path / "recordings"
    target.write_text("not a folder")
    refused_then_served(target, "not a folder")


def test_a_read_only_record_dir(tmp_path: Path, errors: pytest.LogCaptureFixture, default_bundle_dir: object) -> None:
    if os.geteuid() == 0:  # root writes through permission bits: a read-only mount
        with tmpfs(tmp_path / "ro", "ro", "size=1m") as folder:
            refused_then_served(folder, "Read-only file system")
    else:
        folder = tmp_path / "ro"
        folder.mkdir()
        folder.chmod(0o555)
        refused_then_served(folder, "Permission denied")
    assert not list(folder.iterdir())


def fill(folder: Path, leave_bytes: int) -> None:
    """Fill the file system of ``folder`` so that about ``leave_bytes`` stay free."""
    st = os.statvfs(folder)
    free = st.f_bavail * st.f_frsize
    with (folder / "filler").open("wb") as f:
        f.write(b"\0" * max(0, free - leave_bytes))


def test_a_full_disk_refuses_the_recording_and_leaves_no_file(tmp_path: Path, errors: pytest.LogCaptureFixture,
                                                              default_bundle_dir: object) -> None:
    with tmpfs(tmp_path / "full", "size=2m") as folder:
        fill(folder, 0)
        refused_then_served(folder, "No space left on device")
        assert [p.name for p in folder.iterdir()] == ["filler"]  # no 0-byte recording


def test_a_disk_that_fills_during_a_session_stops_its_recording(tmp_path: Path, errors: pytest.LogCaptureFixture,
                                                                default_bundle_dir: object) -> None:
    cap = cv2.VideoCapture(str(VIDEO))
    frames = []
    for i in range(30):
        ok, frame = cap.read()
        assert ok
        frames.append(m.video_frame(i / 15, cv2.imencode(".jpg", frame)[1].tobytes()))
    with tmpfs(tmp_path / "small", "size=2m") as folder:
        fill(folder, 40_000)  # room for the file's header, not for its first chunk of frames
        with RunningServer(record_dir=folder, metrics_port=None) as s, s.client() as c:
            out = run_session(c, recorded("filling"), frames)
            assert s.active() == 0
        warnings = [o.warning for o in out if o.HasField("warning")]
        assert [w.kind for w in warnings] == [pb.WARNING_KIND_RECORDING_STOPPED]
        assert "No space left on device" in warnings[0].message
        assert "the session goes on unrecorded" in warnings[0].message
        assert out[-1].ended.reason == pb.END_REASON_CLIENT_END
        assert len(estimates_of(out)) == 2
        for path in folder.glob("*.mcap"):  # what is left reads back
            assert read_session_recording(path).session_id == "filling"
    assert any("recording" in r.getMessage() and "stopped" in r.getMessage() for r in errors.records)


def test_a_resume_whose_recording_cannot_start_stays_resumable(tmp_path: Path, errors: pytest.LogCaptureFixture,
                                                               default_bundle_dir: object) -> None:
    """A resume by token that asks to be recorded where the server cannot record is refused,
    and the session is still there for a resume with the same token."""
    target = tmp_path / "recordings"
    target.write_text("not a folder")
    with RunningServer(record_dir=target, metrics_port=None, warm_up_perception=False) as s, s.client() as c:
        requests: queue.Queue[pb.ClientMessage | None] = queue.Queue()
        for msg in (m.session_config(session_id="kept", lateness_budget_s=0.0), *GAZE[:30]):
            requests.put(msg)
        call = c.stub.Session(iter(requests.get, None), timeout=60)  # stays open: a cut, not an end
        token = next(call).started.resume_token
        call.cancel()  # the session is kept for a resume
        requests.put(None)
        deadline = time.monotonic() + 10
        while s.active() and time.monotonic() < deadline:
            time.sleep(0.01)
        again = m.session_config(session_id="kept", lateness_budget_s=0.0, resume_token=token, record=True)
        code, details = status_of(lambda: run_session(c, again, GAZE[30:]))
        assert code == C.UNIMPLEMENTED and "this server cannot record now" in details, details
        out = run_session(c, m.session_config(session_id="kept", lateness_budget_s=0.0, resume_token=token), GAZE[30:])
        assert out[0].started.resumed and estimates_of(out)
