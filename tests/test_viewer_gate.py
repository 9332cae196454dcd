"""The live viewer's Rerun server takes connections from the server's own user only.

``rerun --serve-web``'s gRPC port takes writes from any client and has no tokens; it once
listened on 127.0.0.1 for every local user. Against a real server with ``viewer``: the
viewer server runs in a network namespace of its own (not on the machine's network at all),
and the gate on the viewer's two ports lets this user's connections through (HTTP/2 to the
gRPC port, the web viewer's page) and closes another user's at once (run as ``nobody``:
needs root, as CI has).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpcue.viewer.live import ViewerOptions
from helpcue_client import messages as m
from server_testing import RunningServer, estimates_of, run_session

pytest.importorskip("rerun")

PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
NOBODY = 65534

#: Run by another user: connect, send ``data``, print how many bytes came back before the end.
PROBE = """
import socket, sys
s = socket.create_connection(("127.0.0.1", int(sys.argv[1])), timeout=10)
s.sendall(bytes.fromhex(sys.argv[2]))
got = b""
try:
    while len(got) < 9:
        chunk = s.recv(4096)
        if not chunk:
            break
        got += chunk
except OSError:
    pass
print(len(got))
"""


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer(metrics_port=None, warm_up_perception=False,
                       viewer=ViewerOptions(grpc_port=0, web_port=0)) as s:
        yield s


def ports(server: RunningServer) -> tuple[int, int]:
    assert server.server is not None and server.server.viewer is not None
    viewer = server.server.viewer
    grpc_port = int(viewer.grpc_url.rsplit(":", 1)[1].split("/")[0])
    web_port = int(viewer.web_url.split("://", 1)[1].split("/")[0].rsplit(":", 1)[1])
    return grpc_port, web_port


def first_bytes(port: int, data: bytes) -> bytes:
    """What the viewer answers ``data`` with (its first bytes), as this user."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(data)
        got = b""
        deadline = time.monotonic() + 10
        while len(got) < 9 and time.monotonic() < deadline:
            chunk = s.recv(4096)
            if not chunk:
                break
            got += chunk
    return got


def test_the_servers_user_gets_through(server: RunningServer) -> None:
    grpc_port, web_port = ports(server)
    settings = first_bytes(grpc_port, PREFACE)
    assert len(settings) >= 9 and settings[3] == 0x04  # the viewer server's HTTP/2 SETTINGS frame
    page = first_bytes(web_port, b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
    assert page.startswith(b"HTTP/1.1 200")
    with server.client() as c:  # and a watched session is served as before
        out = run_session(c, m.session_config(lateness_budget_s=0.0), [m.gaze_sample(i / 30, 0.0, 0.3)
                                                                        for i in range(31)])
    assert estimates_of(out)


@pytest.mark.skipif(os.getuid() != 0, reason="needs root to run a probe as another user")
def test_another_user_is_refused_on_both_ports(server: RunningServer) -> None:
    def as_nobody() -> None:
        os.setgid(NOBODY)
        os.setuid(NOBODY)

    python = shutil.which("python3", path="/usr/bin:/usr/local/bin:/bin") or sys.executable  # one nobody may run
    for port, data in zip(ports(server), (PREFACE, b"GET / HTTP/1.1\r\nHost: x\r\n\r\n"), strict=True):
        done = subprocess.run([python, "-c", PROBE, str(port), data.hex()], capture_output=True, text=True,
                              timeout=30, preexec_fn=as_nobody, check=True, cwd="/")
        assert done.stdout.strip() == "0", (port, done.stdout, done.stderr)  # closed before a byte came back


def _netns(pid: int) -> str:
    return os.readlink(f"/proc/{pid}/ns/net")


def test_the_viewer_server_is_not_on_the_machines_network(server: RunningServer) -> None:
    assert server.server is not None and server.server.viewer is not None
    logger_proc = server.server.viewer._logger
    assert logger_proc is not None
    children = Path(f"/proc/{logger_proc.pid}/task/{logger_proc.pid}/children").read_text().split()
    rerun = [int(p) for p in children if b"rerun" in Path(f"/proc/{p}/cmdline").read_bytes()]
    assert rerun, children
    assert _netns(logger_proc.pid) != _netns(os.getpid())
    assert {_netns(p) for p in rerun} == {_netns(logger_proc.pid)}
