"""No leaks on the paths that end badly, against a real server on port 0.

The garbage collector is settled as in a serving process (``app.settle_gc``: start-up
objects frozen, young collections rare), where objects kept alive only by a reference
cycle live until a full collection, i.e. for a long time. Cancelled video sessions used
to leave their vision models (~7 MB of onnxruntime sessions each) in the cycle of the
cancelled task's traceback; failed model loads left the whole bundle (~100 MB) in the
cycle of the load's traceback. Now no such object outlives its session or load, and the
resident memory is flat over repeated cycles (``benchmarks/attacks.py`` measures the
same over 200 sessions and 50 loads in a separate server process).
"""

from __future__ import annotations

import gc
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import grpc
import pytest
from helpcue.server.app import settle_gc
from helpcue.text import TextClassifier
from helpcue.vision.pipeline import FaceGazePipeline
from helpcue_client import ModelAdminClient
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from models_testing import copy_version, read_manifest_json, write_manifest
from server_testing import VIDEO, RunningServer

pytestmark = pytest.mark.slow


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def alive(kind: type) -> int:
    """Objects of ``kind`` alive now (no collection is run first)."""
    return sum(1 for o in gc.get_objects() if isinstance(o, kind))


@pytest.fixture()
def serving_gc() -> Iterator[None]:
    threshold = gc.get_threshold()
    settle_gc()
    try:
        yield
    finally:
        gc.unfreeze()
        gc.set_threshold(*threshold)


def jpeg_frames(n: int) -> list[bytes]:
    cap = cv2.VideoCapture(str(VIDEO))
    out = []
    for _ in range(n):
        ok, frame = cap.read()
        assert ok
        out.append(cv2.imencode(".jpg", frame)[1].tobytes())
    return out


def test_cancelled_video_sessions_leave_nothing_behind(serving_gc: None, default_bundle_dir: object) -> None:
    frames = jpeg_frames(30)
    with RunningServer(metrics_port=None) as server, server.client() as c:
        def cancelled_session(i: int) -> None:
            """Frames at 30 fps, cancelled after 0.5 s with frames in the pipeline."""
            def inputs() -> Iterator[pb.ClientMessage]:
                t0 = time.monotonic()
                for k, jpg in enumerate(frames):
                    time.sleep(max(0.0, t0 + k / 30 - time.monotonic()))
                    yield m.video_frame(k / 30, jpg)
                time.sleep(5.0)

            stream = c.session(m.session_config(session_id=f"video-{i}", outputs=["estimate", "frame_gaze"]),
                               inputs(), send_end=False)
            t0 = time.monotonic()
            for _out in stream:
                if time.monotonic() - t0 > 0.5:
                    break
            stream.close()

        for i in range(10):  # models loaded, allocator warm
            cancelled_session(i)
        server.wait_inactive()
        start = rss_mb()
        for i in range(10, 100):
            cancelled_session(i)
        assert server.wait_inactive() == 0
        time.sleep(0.5)
        grown = rss_mb() - start
        pipelines = alive(FaceGazePipeline)
    assert pipelines == 0, f"{pipelines} vision pipelines outlived their sessions"
    assert grown < 50, f"resident memory grew by {grown:.0f} MB over 90 cancelled video sessions"


def test_failed_loads_free_their_models(serving_gc: None, tmp_path: Path, default_bundle_dir: Path) -> None:
    bad = copy_version(default_bundle_dir, tmp_path, 2)
    manifest = read_manifest_json(bad)
    p = manifest["golden"]["text_p_help"][0]
    manifest["golden"]["text_p_help"][0] = 0.0 if p > 0.5 else 1.0  # fails after every model has loaded
    write_manifest(bad, manifest)
    with RunningServer(metrics_port=None, warm_up_perception=False) as server, \
            ModelAdminClient(server.target) as admin:
        def failed_load() -> None:
            try:
                admin.load(path=str(bad))
            except grpc.RpcError as exc:
                assert isinstance(exc, grpc.Call) and exc.code() == grpc.StatusCode.FAILED_PRECONDITION
                assert (exc.details() or "").startswith("golden.text_p_help:")
            else:
                raise AssertionError("the load passed")

        failed_load()
        start = rss_mb()
        for _ in range(15):
            failed_load()
        grown = rss_mb() - start
        texts = alive(TextClassifier)
    assert texts == 1, f"{texts - 1} text models of failed loads are still alive"
    assert grown < 50, f"resident memory grew by {grown:.0f} MB over 15 failed loads"
