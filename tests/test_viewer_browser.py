"""The web viewer of ``helpcue serve --viewer`` in a real browser: Debian's Chromium, headless,
rendering WebGL in software (SwiftShader), driven by Playwright, opens the viewer while a
live session (the sample video with espeak-ng speech) is attached, and shows the session's
recording: the P(need) line in its colour and the camera frame. The screenshot is saved in
the test's own folder, or as ``docs/viewer.png`` with ``HELPCUE_UPDATE_SCREENSHOT=1`` (how
the docs' picture is made): a test run leaves the checkout as it found it."""

from __future__ import annotations

import os
import shutil
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpcue.viewer.layout import P_NEED_COLOR
from helpcue.viewer.live import ViewerOptions
from helpcue.viewer.rerun_app import free_port
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.sources import merge, video_audio, video_frames
from media_testing import speech_media
from server_testing import REPO, RunningServer

CHROMIUM = Path("/usr/bin/chromium")
#: Headless Chromium with WebGL in software; no network of its own (the machine has none).
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--headless",
                 "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
DOCS_SCREENSHOT = REPO / "docs" / "viewer.png"
SESSION = "robot-7"
#: The wasm viewer takes about 20 s to start in software; it has this long to show the recording.
RENDER_TIMEOUT_S = 180.0
#: One software-rendered frame of the page may take this long on a loaded machine (ms).
SCREENSHOT_TIMEOUT_MS = 90_000

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (scripts/setup installs it)"),
    pytest.mark.skipif(shutil.which("espeak-ng") is None or shutil.which("ffmpeg") is None,
                       reason="needs espeak-ng and ffmpeg (scripts/setup installs them)"),
]


def decoded(png: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None, "the screenshot is not an image"
    return image


def p_need_pixels(png: bytes) -> int:
    """Pixels of the P(need) line's hue in a screenshot: magenta (red and blue well above
    green), which counts the anti-aliased edges of the 1-pixel line too. The legend's
    swatch alone is a few dozen."""
    rgb = decoded(png)[:, :, ::-1].astype(int)
    assert P_NEED_COLOR[1] == 0 and min(P_NEED_COLOR[0], P_NEED_COLOR[2]) > 200  # the hue this tests for
    r, g, b = rgb[:, :, 0], rgb[:, :, 1], rgb[:, :, 2]
    return int(((r - g > 80) & (b - g > 80)).sum())


def colours(png: bytes) -> int:
    """Distinct colours (a photo has thousands, the viewer's own interface a few hundred)."""
    return len(np.unique(decoded(png).reshape(-1, 3) // 4, axis=0))


class AttachedSession:
    """A session that sends its inputs in real time, then stays attached until :meth:`end`."""

    def __init__(self, server: RunningServer, inputs: list[pb.ClientMessage]) -> None:
        self._inputs = inputs
        self._release = threading.Event()
        self.estimates = 0
        self.outputs: list[pb.ServerMessage] = []
        self._client = server.client()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _requests(self) -> Iterator[pb.ClientMessage]:
        yield from m.paced(self._inputs)
        self._release.wait(300)

    def _run(self) -> None:
        config = m.session_config(session_id=SESSION, outputs=["estimate", "transcript"], backpressure=True)
        stream = self._client.session(config, self._requests())  # then End
        for out in stream:
            self.outputs.append(out)
            self.estimates += out.HasField("estimate")

    def end(self) -> None:
        self._release.set()
        self._thread.join(60)
        self._client.close()


def test_the_web_viewer_shows_a_live_session(default_bundle_dir: object, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    media = speech_media(tmp_path, [(2.0, "where does this piece go"), (9.0, "can you help me with this please")])
    inputs = list(merge(video_frames(media["clip"], fps=8.0), video_audio(media["clip"])))
    with RunningServer(viewer=ViewerOptions(grpc_port=free_port(), web_port=free_port()),
                       idle_timeout_s=600) as server:
        assert server.server is not None and server.server.viewer is not None
        url = server.server.viewer.web_url
        assert url is not None and url.startswith("http://127.0.0.1:")
        session = AttachedSession(server, inputs)
        try:
            with tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
                context = pw.chromium.launch_persistent_context(
                    profile, executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True,
                    viewport={"width": 1440, "height": 900})
                page = context.new_page()
                errors: list[str] = []
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                response = page.goto(url, wait_until="load", timeout=60_000)
                assert response is not None and response.status == 200
                png, seen = b"", 0
                deadline = time.monotonic() + RENDER_TIMEOUT_S
                while time.monotonic() < deadline:
                    page.wait_for_timeout(3000)
                    png = page.screenshot(timeout=SCREENSHOT_TIMEOUT_MS)
                    seen = p_need_pixels(png)
                    if seen >= 150 and colours(png) >= 2000 and session.estimates >= 15:
                        page.wait_for_timeout(3000)  # let the last views settle
                        png = page.screenshot(timeout=SCREENSHOT_TIMEOUT_MS)
                        break
                title = page.title()
                context.close()
            attached = server.active()
        finally:
            session.end()
    screenshot = DOCS_SCREENSHOT if os.environ.get("HELPCUE_UPDATE_SCREENSHOT") == "1" else tmp_path / "viewer.png"
    screenshot.write_bytes(png)
    assert not errors, errors
    assert "rerun" in title.lower()
    assert p_need_pixels(png) >= 150, f"no P(need) line drawn ({seen} pixels); see {screenshot}"
    assert colours(png) >= 2000, f"no camera frame drawn; see {screenshot}"
    assert attached == 1  # the session was live all along
    assert any(o.HasField("ended") for o in session.outputs)
