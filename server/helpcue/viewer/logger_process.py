"""The viewer's logger process: watched sessions' data from the server → Rerun.

Started by :class:`helpcue.viewer.live.LiveViewer` as ``python -m
helpcue.viewer.logger_process --host H --grpc-port G --web-port W [--rrd-dir DIR] ...``, or,
isolated (:mod:`helpcue.viewer.gate`), in a network namespace of its own with the server's
two listening sockets (``--grpc-fd``, ``--web-fd``, ``--server-pid``): it then brings up its
loopback, starts the viewer server on it and lets the server's user's connections through
the gate. It starts the viewer server (:class:`~helpcue.viewer.rerun_app.RerunServer`, its
own child), says ``ready GRPC_URL WEB_URL`` (the addresses viewers use; or ``error
MESSAGE``, then exits 2) on one line of standard output, then reads messages from
standard input (:func:`helpcue.viewer.live.write_message`: a 4-byte length, then a pickled
list of items from its parent, the server) and calls the
:class:`~helpcue.viewer.session_log.SessionLog` method each item names. Each session's
recording goes to the viewer server and, with ``--rrd-dir``, to ``DIR/<session_id>.rrd``
(``.1.rrd``, ... when a resumed session opens it again). At the end of input — the server
stopped, or died — every open recording is closed (its file gets its footer), the viewer
server is stopped and the process exits. A failing item is logged and skipped: one
session's bad data cannot stop the others.
"""

from __future__ import annotations

import argparse
import logging
import os
import pickle
import socket
import struct
import sys
from pathlib import Path
from typing import IO, Any

from helpcue.observer import SessionInfo
from helpcue.viewer.gate import Gate, loopback_up
from helpcue.viewer.rerun_app import RerunServer, grpc_url, web_url
from helpcue.viewer.session_log import SessionLog

__all__ = ["main", "read_messages", "rrd_path"]

logger = logging.getLogger("helpcue.viewer.logger_process")


def rrd_path(folder: Path, session_id: str) -> Path:
    """A new file ``folder/<session_id>.rrd`` (``.1.rrd``, ... if taken; unsafe characters as ``_``)."""
    base = "".join(c if c.isalnum() or c in "._-" else "_" for c in session_id) or "session"
    folder.mkdir(parents=True, exist_ok=True)
    for n in range(10_000):
        path = folder / (f"{base}.rrd" if n == 0 else f"{base}.{n}.rrd")
        try:
            path.open("xb").close()
            return path
        except FileExistsError:
            continue
    raise OSError(f"no free file name for session {session_id!r} in {folder}")


def read_messages(stream: IO[bytes]) -> Any:
    """The lists of items on ``stream``, until it ends."""
    while True:
        head = stream.read(4)
        if len(head) < 4:
            return
        (n,) = struct.unpack(">I", head)
        data = stream.read(n)
        if len(data) < n:
            return
        yield pickle.loads(data)  # the parent server's own data on a private pipe


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m helpcue.viewer.logger_process")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--grpc-port", type=int, required=True)
    parser.add_argument("--web-port", type=int, required=True)
    parser.add_argument("--memory-limit-mb", type=int, default=512)
    parser.add_argument("--rrd-dir", type=Path, default=None)
    parser.add_argument("--max-fps", type=float, default=5.0)
    parser.add_argument("--max-gaze-hz", type=float, default=10.0)
    parser.add_argument("--grpc-fd", type=int, default=None, help="isolated: the server's listening gRPC socket")
    parser.add_argument("--web-fd", type=int, default=None, help="isolated: the server's listening web socket")
    parser.add_argument("--server-pid", type=int, default=None, help="isolated: whose socket table names users")
    parser.add_argument("--any-user", action="store_true", help="isolated: let every connection through")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    import rerun as rr

    gate = None
    try:
        if args.grpc_fd is None:
            server = RerunServer.start(host=args.host, grpc_port=args.grpc_port, web_port=args.web_port,
                                       server_memory_limit_mb=args.memory_limit_mb)
            urls = (server.grpc_url, server.web_url)
        else:
            loopback_up()
            server = RerunServer.start(host="127.0.0.1", server_memory_limit_mb=args.memory_limit_mb)
            listeners = [socket.socket(fileno=args.grpc_fd), socket.socket(fileno=args.web_fd)]
            gate = Gate([(listeners[0], ("127.0.0.1", server.grpc_port)),
                         (listeners[1], ("127.0.0.1", server.web_port))],
                        table_pid=args.server_pid or os.getppid(), check_user=not args.any_user)
            gate.start()
            urls = (grpc_url(args.host, args.grpc_port), web_url(args.host, args.web_port, args.grpc_port))
    except OSError as exc:
        print(f"error {exc.strerror or exc}", flush=True)
        return 2
    print(f"ready {urls[0]} {urls[1]}", flush=True)
    try:
        _log_all(args, rr, server.grpc_url)  # the viewer server's own address (inside, when isolated)
    finally:
        if gate is not None:
            gate.close()
        server.stop()
    return 0


def _log_all(args: argparse.Namespace, rr: Any, grpc_url: str) -> None:
    logs: dict[str, SessionLog] = {}
    # The layout goes with the first session: a viewer keeps it per application id. Files
    # get their own copy each.
    layout_sent = False
    failures = 0
    for items in read_messages(sys.stdin.buffer):
        for sid, method, call_args in items:
            try:
                if method == "open":
                    info: SessionInfo = call_args[0]
                    old = logs.pop(info.session_id, None)
                    if old is not None:
                        old.close()
                    sinks: list[Any] = [rr.GrpcSink(grpc_url)]
                    if args.rrd_dir is not None:
                        sinks.append(rr.FileSink(str(rrd_path(args.rrd_dir, info.session_id))))
                    logs[info.session_id] = SessionLog(info, sinks, max_fps=args.max_fps,
                                                       max_gaze_hz=args.max_gaze_hz,
                                                       blueprint=args.rrd_dir is not None or not layout_sent)
                    layout_sent = True
                    continue
                log = logs.get(sid)
                if log is None:
                    continue
                if method == "close":
                    del logs[sid]
                    log.close()
                    continue
                getattr(log, method)(*call_args)
            except Exception:
                failures += 1
                if failures <= 20:
                    logger.exception("viewer: %s of session %s failed", method, sid)
    for log in logs.values():
        log.close()


if __name__ == "__main__":
    sys.exit(main())
