"""One session's Rerun recording: the :class:`~helpcue.observer.SessionWatch` calls as Rerun data.

:class:`SessionLog` writes what a session produced into the entity tree of
:mod:`helpcue.viewer.layout`, on the originating-time timeline, to the sinks it is given (a
viewer's gRPC server, an ``.rrd`` file, or both). It runs where Rerun may run: in the
viewer's logger process for live sessions (:mod:`helpcue.viewer.logger_process`), in the
command's own process for ``helpcue view`` and ``helpcue score --view``. It is not
thread-safe: one caller thread per session log.

Frames are kept at most ``max_fps`` per second of originating time, gaze samples at most
``max_gaze_hz`` (sent in columns of :data:`GAZE_BATCH_S` of originating time, which costs a
tenth of one call per sample; the gaze-map point at most :data:`GAZE_MAP_HZ`); estimates,
transcripts and robot speech are all kept.

A *reproducible* log (the ``.rrd`` files of ``helpcue view`` and ``helpcue score --rrd``)
gives the same recording for the same calls: the same application and recording id and
name, and the same chunks holding the same rows and values on the one originating-time
timeline. For that it sends no ``start_time`` property (wall clock), cuts rows into chunks
by size only (never by the SDK's 200 ms flush tick, whose cuts depend on timing), and its
layout has fixed view ids (:func:`helpcue.viewer.layout.blueprint`). What still differs
between two files of it, which rerun-sdk 0.41 gives a caller no way to set:

* the id of every row and chunk, and of the file's store-info messages (Rerun's TUIDs:
  the wall-clock time of logging and a counter);
* the layout's blueprint recording: its recording id (random) and the wall-clock
  ``log_time`` the SDK puts on its rows;
* the order of the chunks in the file and of the keys in their Arrow metadata;
* so the compressed bytes, and the file's length.

A live log keeps the SDK's defaults: the ``start_time`` property and the 200 ms tick (a
viewer sees what was logged within 200 ms).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import timedelta
from typing import TYPE_CHECKING, Any

import numpy as np

from helpcue.fusion import LEVEL_NAMES, MODALITIES
from helpcue.inputs import GazeSample, NeedEstimate, RobotSpeech, Utterance
from helpcue.observer import SessionInfo
from helpcue.viewer import layout

if TYPE_CHECKING:
    from helpcue.vision.pipeline import FrameGaze

__all__ = ["SessionLog", "ellipse_points"]

#: Length of the drawn gaze arrow on the camera image (px per unit gaze vector).
ARROW_PX = 120.0
#: Gaze angles are sent once this much originating time has gathered (s).
GAZE_BATCH_S = 1.0
#: The gaze-map point (the newest gaze) is drawn at most this often (per second of originating time).
GAZE_MAP_HZ = 1.0
_JPEG_QUALITY = 80
#: The flush tick of a reproducible log: longer than any session, so chunks are cut by size only.
_NEVER = timedelta(days=3650)


def ellipse_points(cx: float, cy: float, rx: float, ry: float, n: int = 48) -> np.ndarray:
    """``n + 1`` points of a closed ellipse (for the Center region on the gaze map)."""
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return np.stack([cx + rx * np.cos(a), cy + ry * np.sin(a)], axis=1).astype(np.float32)


def _jpeg(image_bgr: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY])
    if not ok:  # pragma: no cover - cv2 encodes any uint8 image
        raise ValueError("JPEG encoding failed")
    return bytes(buf)


class SessionLog:
    """The recording of one session (see module docstring)."""

    def __init__(self, info: SessionInfo, sinks: Sequence[Any], *, max_fps: float = 5.0,
                 max_gaze_hz: float = 10.0, blueprint: bool = True, reproducible: bool = False) -> None:
        """``blueprint``: send the layout with this recording (16 ms of CPU; a live viewer
        needs it once per application, which the logger process sends, a file each time).
        ``reproducible``: the same calls give the same content (module docstring); for
        files, not for a live viewer."""
        import rerun as rr

        self.info = info
        self.max_fps = max_fps
        self.max_gaze_hz = max_gaze_hz
        self._rr = rr
        batcher = rr.ChunkBatcherConfig(flush_tick=_NEVER) if reproducible else None
        rec = rr.RecordingStream(layout.APPLICATION_ID, recording_id=info.session_id,
                                 send_properties=not reproducible, batcher_config=batcher)
        rec.set_log_time_enabled(False)
        rec.set_sinks(*sinks)
        rec.send_recording_name(f"{info.session_id} ({info.source})")
        if blueprint:
            rec.send_blueprint(layout.blueprint(), make_active=True, make_default=True)
        self.rec = rec
        self._next_frame_s = -math.inf
        self._next_gaze_s = -math.inf
        self._next_map_s = -math.inf
        self._gaze_rows: list[tuple[float, float, float]] = []
        self._direction: str | None = None
        self._decision: bool | None = None
        self._center: tuple[float, float] | None = None
        self._camera_size: tuple[int, int] | None = None
        self.frames_logged = 0
        self._about = f"session **{info.session_id}** · bundle {info.bundle} v{info.bundle_version}"
        for path, (names, colors) in layout.SERIES.items():
            rec.log(path, rr.SeriesLines(names=names, colors=colors), static=True)
        rec.log(layout.GAZE_MAP_POINT, rr.Points2D.from_fields(radii=0.02, colors=[(31, 119, 180)]), static=True)

    # ------------------------------------------------------------ helpers
    def _at(self, t_s: float) -> None:
        self.rec.set_time(layout.TIMELINE, duration=float(t_s))

    def _state(self, path: str, state: str) -> None:
        self.rec.log(path, self._rr.StateChange(state=state))

    # ------------------------------------------------------------ SessionWatch
    def _send_gaze(self) -> None:
        rows, self._gaze_rows = self._gaze_rows, []
        if rows:
            a = np.array(rows)
            self.rec.send_columns(layout.GAZE_ANGLES,
                                  indexes=[self._rr.TimeColumn(layout.TIMELINE, duration=a[:, 0])],
                                  columns=self._rr.Scalars.columns(scalars=a[:, 1:]))

    def gaze(self, sample: GazeSample) -> None:
        t = sample.t_s
        if t < self._next_gaze_s:
            return
        self._next_gaze_s = t + 1.0 / self.max_gaze_hz
        if sample.face:
            self._gaze_rows.append((t, sample.gaze_angle_x, sample.gaze_angle_y))
            if t - self._gaze_rows[0][0] >= GAZE_BATCH_S:
                self._send_gaze()
        if t >= self._next_map_s:
            self._next_map_s = t + 1.0 / GAZE_MAP_HZ
            rr = self._rr
            self._at(t)
            if sample.face:
                self.rec.log(layout.GAZE_MAP_POINT,
                             rr.Points2D.from_fields(positions=[[sample.gaze_angle_x, sample.gaze_angle_y]]))
            else:
                self.rec.log(layout.GAZE_MAP_POINT, rr.Clear(recursive=False))

    def frame(self, image_bgr: np.ndarray | None, jpeg: bytes | None, gaze: FrameGaze) -> None:
        if gaze.t_s < self._next_frame_s:
            return
        self._next_frame_s = gaze.t_s + 1.0 / self.max_fps
        rr = self._rr
        self._at(gaze.t_s)
        if jpeg is None:
            if image_bgr is None:
                return
            jpeg = _jpeg(image_bgr)
        self.rec.log(layout.IMAGE, rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
        self.frames_logged += 1
        if gaze.face and gaze.landmarks_px is not None and gaze.iris_px is not None:
            iris = np.asarray(gaze.iris_px, dtype=np.float32)[:, :2]
            g = np.asarray(gaze.gaze_vector[:2], dtype=np.float32) * ARROW_PX
            self.rec.log(layout.MESH, rr.Points2D(np.asarray(gaze.landmarks_px, dtype=np.float32)[:, :2], radii=1.0,
                                             colors=[(0, 200, 0)]))
            self.rec.log(layout.IRIS, rr.Points2D(iris, radii=3.0, colors=[(255, 0, 0)]))
            self.rec.log(layout.GAZE_ARROW, rr.Arrows2D(origins=iris, vectors=np.stack([g, g]), colors=[(255, 0, 0)],
                                                   radii=2.0))
        else:
            for path in (layout.MESH, layout.IRIS, layout.GAZE_ARROW):
                self.rec.log(path, rr.Clear(recursive=False))

    def estimates(self, estimates: Sequence[NeedEstimate]) -> None:
        rr = self._rr
        rec = self.rec
        threshold = self.info.threshold
        for e in estimates:
            self._at(e.t_s)
            rec.log(layout.NEED, rr.Scalars([e.p_need, threshold, 1.0 if e.needs_help else 0.0]))
            rec.log(layout.COMPONENTS, rr.Scalars([e.mutual_gaze, e.confirmatory_gaze, e.language]))
            rec.log(layout.ATTRIBUTION, rr.Scalars([e.attribution.get(m, 0.0) for m in MODALITIES]))
            if e.levels:
                rec.log(layout.LEVELS, rr.Scalars([e.levels.get(n, 0.0) for n in LEVEL_NAMES]))
            if e.needs_help != self._decision:
                self._decision = e.needs_help
                self._state(layout.DECISION, "needs help" if e.needs_help else "fine")
            if e.gaze_direction != self._direction:
                self._direction = e.gaze_direction
                self._state(layout.DIRECTION, e.gaze_direction)
            said = e.last_utterance.replace("\n", " ")
            rec.log(layout.STATUS, rr.TextDocument(
                f"### {'needs help' if e.needs_help else 'fine'}\n\n{self._about}\n\n"
                f"P(need) **{e.p_need:.2f}** ({'≥' if e.needs_help else '<'} threshold {threshold:.2f}) at "
                f"{e.t_s:.1f} s\n\ngaze **{e.gaze_direction}** · mutual {e.mutual_gaze:.2f} · confirmatory "
                f"{e.confirmatory_gaze:.2f} · language {e.language:.2f}\n\nlast heard: "
                f"{('“' + said + '”') if said else '—'}", media_type="text/markdown"))

    def center(self, t_s: float, offset_x_rad: float, offset_y_rad: float) -> None:
        info = self.info
        c = (info.robot_x_rad + offset_x_rad, info.robot_y_rad + offset_y_rad)
        if c == self._center:
            return
        self._center = c
        rr = self._rr
        self._at(t_s)
        self.rec.log(layout.GAZE_CENTER, rr.Scalars(list(c)))
        self.rec.log(layout.GAZE_MAP_CENTER, rr.LineStrips2D(
            [ellipse_points(c[0], c[1], info.center_radius_x_rad, info.center_radius_y_rad)],
            colors=[(140, 86, 75)], radii=0.004, labels=["Center"]))

    def utterance(self, utterance: Utterance, p_help: float, source: str) -> None:
        self._at(utterance.end_s)
        self.rec.log(layout.USER_SPEECH, self._rr.TextLog(
            f"“{utterance.text}”  P(help) {p_help:.2f}  [{source}, {utterance.start_s:.2f}–{utterance.end_s:.2f} s]",
            level="INFO"))

    def robot_speech(self, speech: RobotSpeech) -> None:
        self._at(speech.start_s)
        self.rec.log(layout.ROBOT_SPEECH, self._rr.TextLog(
            f"robot speaks {speech.start_s:.2f}–{speech.end_s:.2f} s", level="DEBUG"))

    def close(self) -> None:
        """Send what is gathered, flush and close the sinks (an ``.rrd`` file gets its footer)."""
        self._send_gaze()
        self.rec.flush()
        self.rec.disconnect()
