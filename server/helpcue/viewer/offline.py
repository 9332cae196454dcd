"""``helpcue view`` and ``helpcue score --view``: recordings in the live viewer's layout.

A recording becomes one ``.rrd`` file (one Rerun recording, id = the recording's name) with
the entity tree of :mod:`helpcue.viewer.layout`:

* an MCAP session recording (:mod:`helpcue.recordings.mcap`) is replayed by the batch scorer
  (:func:`helpcue.scoring.runner.score_input`) with an :class:`RrdObserver`: its frames
  through the server's vision stage (mesh and gaze drawn), its inputs through the engine,
  the estimates it reproduces (which the replay checks equal the recorded ones);
* ``helpcue score --view`` / ``--rrd`` hands the same observer to the scorer for each
  recording it scores;
* a scored recording folder (``helpcue score``'s ``OUT/<name>/``, :func:`log_scored_folder`)
  is read as written: ``timeline.jsonl``, ``utterances.csv``, and the video named in its
  ``summary.json`` when that file is still there (its frames through the vision stage at
  ``max_fps``). A scored folder holds no Center calibration, so none is shown.

:func:`open_recordings` then serves the files with the web viewer on loopback (or opens
the native viewer) until interrupted: Ctrl-C, or SIGTERM, which
:func:`sigterm_as_interrupt` turns into the same ``KeyboardInterrupt`` so that a stopped
command cleans up alike (the ``rerun`` process stopped, temporary files removed).
"""

from __future__ import annotations

import csv
import json
import logging
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path
from types import FrameType
from typing import Any

from helpcue.errors import InputError
from helpcue.inputs import NeedEstimate, Utterance
from helpcue.observer import SessionInfo
from helpcue.params import GazeAnalyzerParams
from helpcue.viewer.logger_process import rrd_path
from helpcue.viewer.rerun_app import RerunServer, require_rerun, rerun_executable
from helpcue.viewer.session_log import SessionLog

__all__ = ["RrdObserver", "is_scored_folder", "log_scored_folder", "open_recordings", "sigterm_as_interrupt"]

logger = logging.getLogger(__name__)

_ESTIMATE_FIELDS = frozenset(NeedEstimate.__dataclass_fields__)


class RrdObserver:
    """Watches each session into an ``.rrd`` file, in this process: ``path_for(name)``, or a
    new ``<name>.rrd`` in ``folder``. :attr:`paths` lists the files written."""

    def __init__(self, folder: Path | None = None, *, path_for: Callable[[str], Path] | None = None,
                 max_fps: float = 5.0, max_gaze_hz: float = 10.0) -> None:
        require_rerun()
        if (folder is None) == (path_for is None):
            raise ValueError("give folder or path_for")
        self.folder = folder
        self.path_for = path_for
        self.max_fps = max_fps
        self.max_gaze_hz = max_gaze_hz
        self.paths: list[Path] = []

    def watch(self, info: SessionInfo) -> SessionLog:
        import rerun as rr

        if self.path_for is not None:
            path = self.path_for(info.session_id)
            path.parent.mkdir(parents=True, exist_ok=True)
        else:
            assert self.folder is not None
            path = rrd_path(self.folder, info.session_id)
        self.paths.append(path)
        return SessionLog(info, [rr.FileSink(str(path))], max_fps=self.max_fps, max_gaze_hz=self.max_gaze_hz,
                          reproducible=True)


def is_scored_folder(path: Path) -> bool:
    return path.is_dir() and (path / "timeline.jsonl").is_file()


def _read_estimates(path: Path) -> list[NeedEstimate]:
    out = []
    with path.open(encoding="utf-8") as f:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                out.append(NeedEstimate(**{k: v for k, v in row.items() if k in _ESTIMATE_FIELDS}))
            except (ValueError, TypeError) as exc:
                raise InputError(f"not an estimate: {exc}", field=f"{path}:{lineno}") from None
    return out


def _read_utterances(path: Path) -> list[tuple[Utterance, float, str]]:
    if not path.is_file():
        return []
    out = []
    with path.open(encoding="utf-8", newline="") as f:
        for lineno, row in enumerate(csv.DictReader(f), 2):
            try:
                out.append((Utterance(float(row["start_s"]), float(row["end_s"]), row["text"]), float(row["p_help"]),
                            row.get("source") or "transcript"))
            except (KeyError, ValueError, TypeError) as exc:
                raise InputError(f"expected start_s,end_s,text,p_help,source: {exc}",
                                 field=f"{path}:{lineno}") from None
    return out


def log_scored_folder(folder: Path, observer: RrdObserver, *, vision_models_dir: Path | None = None) -> Path:
    """One scored recording folder into a file (module docstring); returns the file."""
    summary_file = folder / "summary.json"
    try:
        summary: dict[str, Any] = json.loads(summary_file.read_text(encoding="utf-8")) if summary_file.is_file() else {}
    except ValueError as exc:
        raise InputError(f"not JSON: {exc}", field=str(summary_file)) from None
    estimates = _read_estimates(folder / "timeline.jsonl")
    utterances = _read_utterances(folder / "utterances.csv")
    ga = GazeAnalyzerParams()
    rate = 1.0 / (estimates[1].t_s - estimates[0].t_s) if len(estimates) > 1 and estimates[1].t_s > estimates[0].t_s \
        else 1.0
    info = SessionInfo(session_id=str(summary.get("name") or folder.name), bundle=str(summary.get("bundle", "")),
                       bundle_version=int(summary.get("bundle_version") or 0),
                       threshold=float(summary.get("threshold", 0.5)), fusion_rate_hz=rate,
                       robot_x_rad=ga.robot_x_rad, robot_y_rad=ga.robot_y_rad,
                       center_radius_x_rad=ga.center_radius_x_rad, center_radius_y_rad=ga.center_radius_y_rad,
                       source="scored")
    watch = observer.watch(info)
    try:
        video = (summary.get("inputs") or {}).get("video")
        if video and Path(video).is_file():
            from helpcue.perception.video import video_frames, vision_config
            from helpcue.vision.pipeline import FaceGazePipeline

            pipeline = FaceGazePipeline(vision_config((None, None, None, None), vision_models_dir))
            for t, frame in video_frames(Path(video), observer.max_fps):
                fg = pipeline.process(frame, t)
                watch.frame(frame, None, fg)
                watch.gaze(fg.to_sample())
        elif video:
            logger.warning("%s: the video %s is not there; shown without it", folder, video)
        for u, p, source in utterances:
            watch.utterance(u, p, source)
        watch.estimates(estimates)
    finally:
        watch.close()
    return observer.paths[-1]


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises ``KeyboardInterrupt`` as Ctrl-C does, so that what
    cleans up on Ctrl-C (``finally`` blocks, context managers) runs on SIGTERM too; and
    SIGINT raises it even where the process started with SIGINT ignored (a job started in
    the background by a shell without job control inherits that). The previous handlers
    are restored after it. Only the main thread receives signals: in another thread
    nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _interrupt)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)


def open_recordings(files: Sequence[Path], *, host: str = "127.0.0.1", web_port: int = 0, grpc_port: int = 0,
                    native: bool = False, announce: Callable[[str], None]) -> None:
    """Show ``files`` until interrupted (Ctrl-C or SIGTERM; either stops the viewer and
    returns): the web viewer on ``host`` (its address announced), or the native viewer
    (``native``; needs a display)."""
    with sigterm_as_interrupt():
        if native:
            with suppress(KeyboardInterrupt):  # on it, subprocess.run kills the viewer
                subprocess.run([str(rerun_executable()), *[str(f) for f in files]], check=False)
            return
        server = RerunServer.start(host=host, grpc_port=grpc_port, web_port=web_port, files=tuple(files))
        announce(f"viewer: {server.web_url}  (native viewer: rerun --connect {server.grpc_url}); Ctrl-C to stop")
        try:
            while server.process.poll() is None:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            server.stop()
