"""``helpcue serve --viewer``: live sessions streamed to a Rerun viewer, off the server's hot path.

:class:`LiveViewer` is the server's :class:`~helpcue.observer.SessionObserver`. It watches
every session, or those named in :attr:`ViewerOptions.sessions`. The server process never
imports Rerun: a watch only thins the data out (frames to ``max_fps``, gaze to
``max_gaze_hz`` per second of originating time) and puts it on a bounded queue; one writer
thread sends the queue, pickled in batches, to the *logger process*
(:mod:`helpcue.viewer.logger_process`, a child process), which turns it into Rerun data
(:class:`~helpcue.viewer.session_log.SessionLog`) and sends it to the *viewer server*
(``rerun --serve-web``, :class:`~helpcue.viewer.rerun_app.RerunServer`, the logger's own
child, so that both end when the server's pipe closes, even if the server was killed)
and, with ``rrd_dir``, into one ``.rrd`` file per session.

Limits: at most :data:`MAX_QUEUED` items wait for the writer thread, of which at most
:data:`MAX_QUEUED_FRAMES` frames; what does not fit is dropped and counted
(:attr:`LiveViewer.dropped`, logged once per :data:`DROP_LOG_EVERY`), so a slow viewer costs
sessions nothing but what the viewer shows. The viewer server keeps at most
``server_memory_limit_mb`` of data for viewers that connect late (oldest dropped first).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import os
import pickle
import queue
import shutil
import struct
import subprocess
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from helpcue.errors import ParameterError
from helpcue.inputs import GazeSample, NeedEstimate, RobotSpeech, Utterance
from helpcue.observer import SessionInfo
from helpcue.viewer.gate import listen
from helpcue.viewer.rerun_app import free_port, require_rerun

if TYPE_CHECKING:
    from helpcue.vision.pipeline import FrameGaze

__all__ = ["DROP_LOG_EVERY", "MAX_QUEUED", "MAX_QUEUED_FRAMES", "UNSHARE", "LiveViewer", "ViewerOptions",
           "isolation_problem", "write_message"]

logger = logging.getLogger(__name__)

#: Items (one watch call each) that may wait for the writer thread.
MAX_QUEUED = 20_000
#: Frames among them.
MAX_QUEUED_FRAMES = 16
#: A warning is logged at the first drop and then once per this many.
DROP_LOG_EVERY = 1000
#: Most items sent to the logger process in one message.
_BATCH = 512

#: One queued item: (session id, SessionLog method name, its arguments); ("", "open", (info,)) opens.
Item = tuple[str, str, tuple[Any, ...]]


def write_message(out: IO[bytes], items: Sequence[Item]) -> None:
    """One message of the writer → logger pipe: a 4-byte big-endian length, then the pickle."""
    data = pickle.dumps(list(items), protocol=5)
    out.write(struct.pack(">I", len(data)))
    out.write(data)
    out.flush()


@dataclass(frozen=True, kw_only=True)
class ViewerOptions:
    """Where the viewer is served and what it shows: the ``viewer`` section of
    :class:`~helpcue.server.config.ServerConfig` (flags, environment and TOML keys
    ``viewer_<field>``, ``viewer_memory_limit_mb`` for :attr:`server_memory_limit_mb`).
    Checked on construction; an error names ``viewer.<field>``."""

    host: str = "127.0.0.1"
    #: The viewer server's gRPC port (SDKs and native viewers); 0: a free one.
    grpc_port: int = 9876
    #: The web viewer's HTTP port; 0: a free one.
    web_port: int = 9090
    #: Session ids to show; empty: every session.
    sessions: tuple[str, ...] = ()
    max_fps: float = 5.0
    max_gaze_hz: float = 10.0
    server_memory_limit_mb: int = 512
    #: Also write each session to ``<rrd_dir>/<session_id>.rrd`` (None: no files).
    rrd_dir: Path | None = None
    #: Run the viewer server out of reach, behind the gate that lets in the server's own
    #: user only (:mod:`helpcue.viewer.gate`); False (``--insecure`` without user
    #: namespaces): the viewer server listens on ``host`` itself, for anyone.
    isolate: bool = True
    #: Let every connection through the gate (``host`` off loopback, ``--insecure``: the
    #: far end's user is not known).
    any_user: bool = False

    def __post_init__(self) -> None:
        for name, lo, hi in (("grpc_port", 0, 65535), ("web_port", 0, 65535),
                             ("server_memory_limit_mb", 16, 1_000_000)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ParameterError(f"expected an integer in [{lo}, {hi}], got {v!r}", field=f"viewer.{name}")
        for name, flo, fhi in (("max_fps", 0.1, 120.0), ("max_gaze_hz", 0.1, 1000.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not flo <= v <= fhi:
                raise ParameterError(f"expected a number in [{flo}, {fhi}], got {v!r}", field=f"viewer.{name}")
        if self.grpc_port and self.grpc_port == self.web_port:
            raise ParameterError("the viewer's gRPC and web ports must differ", field="viewer.web_port")


#: How the logger process is put in a user and network namespace of its own (util-linux).
UNSHARE = ("unshare", "--user", "--map-root-user", "--net", "--")


def isolation_problem() -> str | None:
    """Why the logger process cannot be isolated here (None: it can): no ``unshare``
    program, or no unprivileged user namespaces."""
    exe = shutil.which("unshare")
    if exe is None:
        return "no unshare program (util-linux)"
    try:
        done = subprocess.run([*UNSHARE, "true"], capture_output=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError) as exc:
        return str(exc)
    if done.returncode != 0:
        return done.stderr.decode("utf-8", "replace").strip() or f"unshare exited with {done.returncode}"
    return None


def _first_line(proc: subprocess.Popen[bytes], timeout_s: float) -> str:
    """The first line ``proc`` writes to its standard output ('' if none within ``timeout_s``)."""
    out: list[bytes] = []
    reader = threading.Thread(target=lambda: out.append(proc.stdout.readline() if proc.stdout else b""),
                              daemon=True)
    reader.start()
    reader.join(timeout_s)
    return out[0].decode("utf-8", "replace").strip() if out else ""


class _Watch:
    """One watched live session: thins frames and gaze out, queues the rest (module docstring)."""

    __slots__ = ("_next_frame_s", "_next_gaze_s", "_sid", "_viewer")

    def __init__(self, viewer: LiveViewer, session_id: str) -> None:
        self._viewer = viewer
        self._sid = session_id
        self._next_frame_s = -math.inf
        self._next_gaze_s = -math.inf

    def gaze(self, sample: GazeSample) -> None:
        if sample.t_s >= self._next_gaze_s:
            self._next_gaze_s = sample.t_s + 1.0 / self._viewer.options.max_gaze_hz
            self._viewer.put((self._sid, "gaze", (sample,)))

    def frame(self, image_bgr: np.ndarray, jpeg: bytes | None, gaze: FrameGaze) -> None:
        if gaze.t_s >= self._next_frame_s:
            self._next_frame_s = gaze.t_s + 1.0 / self._viewer.options.max_fps
            self._viewer.put((self._sid, "frame", (None if jpeg is not None else image_bgr, jpeg, gaze)), frame=True)

    def estimates(self, estimates: Sequence[NeedEstimate]) -> None:
        self._viewer.put((self._sid, "estimates", (list(estimates),)))

    def center(self, t_s: float, offset_x_rad: float, offset_y_rad: float) -> None:
        self._viewer.put((self._sid, "center", (t_s, offset_x_rad, offset_y_rad)))

    def utterance(self, utterance: Utterance, p_help: float, source: str) -> None:
        self._viewer.put((self._sid, "utterance", (utterance, p_help, source)))

    def robot_speech(self, speech: RobotSpeech) -> None:
        self._viewer.put((self._sid, "robot_speech", (speech,)))

    def close(self) -> None:
        self._viewer.put((self._sid, "close", ()))


class LiveViewer:
    """The server's observer (see module docstring). :meth:`start` and :meth:`stop` block."""

    def __init__(self, options: ViewerOptions) -> None:
        require_rerun()
        self.options = options
        #: The viewer's addresses once started.
        self.web_url: str | None = None
        self.grpc_url: str | None = None
        self._logger: subprocess.Popen[bytes] | None = None
        self._queue: queue.Queue[Item | None] = queue.Queue(MAX_QUEUED)
        self._lock = threading.Lock()
        self._frames_queued = 0
        self._thread: threading.Thread | None = None
        self._watched = frozenset(options.sessions)
        self.dropped = 0
        self.sent = 0

    # ------------------------------------------------------------ life cycle
    def start(self, timeout_s: float = 60.0) -> None:
        """Start the logger process (which starts the viewer server; isolated, behind the
        gate: :mod:`helpcue.viewer.gate`) and the writer thread; OSError when the viewer
        cannot listen, or cannot be isolated."""
        o = self.options
        common = ["--memory-limit-mb", str(o.server_memory_limit_mb), "--max-fps", repr(o.max_fps),
                  "--max-gaze-hz", repr(o.max_gaze_hz)]
        if o.rrd_dir is not None:
            common += ["--rrd-dir", str(o.rrd_dir)]
        module = [sys.executable, "-m", "helpcue.viewer.logger_process", "--host", o.host]
        if o.isolate:
            problem = isolation_problem()
            if problem is not None:
                raise OSError(errno.EPERM, f"the viewer cannot be isolated ({problem}): its gRPC port would take "
                                           "writes from any local user; allow user namespaces, or say --insecure")
            socks = []
            for what, port in (("gRPC", o.grpc_port), ("web", o.web_port)):
                try:
                    socks.append(listen(o.host, port))
                except OSError as exc:
                    for s in socks:
                        s.close()
                    why = "address in use" if exc.errno == errno.EADDRINUSE else str(exc.strerror or exc)
                    raise OSError(exc.errno, f"cannot start the viewer on {o.host} (gRPC {o.grpc_port}, web "
                                             f"{o.web_port}): {what} port {port}: {why}") from None
            ports = [s.getsockname()[1] for s in socks]
            cmd = [*UNSHARE, *module, "--grpc-port", str(ports[0]), "--web-port", str(ports[1]),
                   "--grpc-fd", str(socks[0].fileno()), "--web-fd", str(socks[1].fileno()),
                   "--server-pid", str(os.getpid()), *(["--any-user"] if o.any_user else []), *common]
            try:
                proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        pass_fds=[s.fileno() for s in socks])
            finally:
                for s in socks:  # the logger holds them now
                    s.close()
        else:
            cmd = [*module, "--grpc-port", str(o.grpc_port or free_port(o.host)),
                   "--web-port", str(o.web_port or free_port(o.host)), *common]
            proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._logger = proc
        said = _first_line(proc, timeout_s)
        if not said.startswith("ready "):
            self.stop()
            raise OSError(errno.EIO, said.removeprefix("error ") or f"the viewer did not start within {timeout_s:g} s")
        _ready, self.grpc_url, self.web_url = said.split()
        self._thread = threading.Thread(target=self._write, name="helpcue-viewer-writer", daemon=True)
        self._thread.start()
        logger.info("viewer started", extra={"web_url": self.web_url, "grpc_url": self.grpc_url,
                                             "sessions": list(o.sessions) or "all"})

    def stop(self, timeout_s: float = 10.0) -> None:
        """Send what is queued, close every session's recording, end both processes."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout_s)
            self._thread = None
        if self._logger is not None:
            if self._logger.stdin is not None and not self._logger.stdin.closed:
                with contextlib.suppress(OSError):
                    self._logger.stdin.close()
            try:
                self._logger.wait(timeout_s)
            except subprocess.TimeoutExpired:
                logger.warning("viewer logger did not finish within %g s; killed", timeout_s)
                self._logger.kill()
                self._logger.wait()
            if self._logger.stdout is not None:
                self._logger.stdout.close()
            self._logger = None

    # ------------------------------------------------------------ observer
    def watch(self, info: SessionInfo) -> _Watch | None:
        if self._watched and info.session_id not in self._watched:
            return None
        self.put(("", "open", (info,)))
        return _Watch(self, info.session_id)

    def put(self, item: Item, *, frame: bool = False) -> None:
        """Queue one item without waiting; drop it when the queue (or its frame share) is full."""
        if frame:
            with self._lock:
                if self._frames_queued >= MAX_QUEUED_FRAMES:
                    self._drop()
                    return
                self._frames_queued += 1
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._lock:
                if frame:
                    self._frames_queued -= 1
                self._drop()

    def _drop(self) -> None:
        """Count one dropped item (the caller holds the lock)."""
        self.dropped += 1
        if self.dropped % DROP_LOG_EVERY == 1:
            logger.warning("viewer falls behind: %d item(s) dropped so far (sessions are not affected)", self.dropped)

    # ------------------------------------------------------------ writer thread
    def _write(self) -> None:
        proc = self._logger
        assert proc is not None and proc.stdin is not None
        out = proc.stdin
        q = self._queue
        done = False
        while not done:
            first = q.get()
            batch: list[Item] = []
            frames = 0
            item = first
            while True:
                if item is None:
                    done = True
                    break
                batch.append(item)
                frames += item[1] == "frame"
                if len(batch) >= _BATCH:
                    break
                try:
                    item = q.get_nowait()
                except queue.Empty:
                    break
            try:
                if batch:
                    write_message(out, batch)
                    self.sent += len(batch)
            except (OSError, ValueError):  # the logger process is gone: keep draining, show nothing
                with self._lock:
                    if self.dropped == 0:
                        logger.error("viewer logger exited (status %s); the viewer shows no more", proc.poll())
                    self.dropped += len(batch)
            finally:
                if frames:
                    with self._lock:
                        self._frames_queued -= frames
