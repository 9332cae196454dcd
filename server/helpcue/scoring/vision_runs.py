"""Vision over a recording's frames for the batch scorer: decoded ahead, and overlapped.

:func:`run_vision` runs one ``process(frame, t)`` per frame on the scoring thread while a
decode thread reads the next frames (OpenCV releases the GIL while it decodes).

:func:`run_overlapped_vision` also splits the face → gaze pipeline itself in two
(:meth:`~helpcue.vision.pipeline.FaceGazePipeline.track`, the stateful half: tracker,
mesh, head pose, eye crops; and :meth:`~helpcue.vision.pipeline.FaceGazePipeline.eye_gaze`,
the pure half: the iris model and the gaze angles) and runs the second half on a thread
of its own, a few frames behind the first. Both halves spend most of their time in
onnxruntime, which releases the GIL, so two cores serve one recording's frames.

The samples are those of ``pipeline.process`` frame after frame, bit for bit: the halves
are ``process``'s own code in its own order, with the same inputs, on sessions with the
same fixed threads (:mod:`helpcue.threads`). The one rule that feeds back — a gaze that is
not finite resets tracking (:meth:`~helpcue.vision.pipeline.FaceGazePipeline.settle`) — is
kept by tracking the frames after such a frame again, from the reset state, before any of
their samples is taken.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from helpcue.errors import InputError
from helpcue.inputs import GazeSample

__all__ = ["DEFAULT_VISION_AHEAD", "run_overlapped_vision", "run_vision"]

#: Frames the stateful half of vision runs ahead of the pure half
#: (:func:`run_overlapped_vision`); each holds its decoded frame until it is settled.
DEFAULT_VISION_AHEAD = 4


class _DecodeAhead:
    """``frames`` read on a thread of their own, up to ``max_queue`` ahead; iterate, then
    :meth:`close`. Adds the seconds spent reading to ``decode_s``."""

    def __init__(self, frames: Iterable[tuple[float, Any]], max_queue: int) -> None:
        self._q: queue.Queue[tuple[float, Any] | BaseException | None] = queue.Queue(max_queue)
        self._stop = threading.Event()
        self.decode_s = 0.0
        self._thread = threading.Thread(target=self._produce, args=(iter(frames),), name="helpcue-score-decode",
                                        daemon=True)
        self._thread.start()

    def _produce(self, it: Iterator[tuple[float, Any]]) -> None:
        try:
            while not self._stop.is_set():
                t0 = time.perf_counter()
                item = next(it, None)
                self.decode_s += time.perf_counter() - t0
                self._q.put(item)
                if item is None:
                    return
        except BaseException as exc:  # handed to the consumer, raised there
            self._q.put(exc)

    def __iter__(self) -> Iterator[tuple[float, Any]]:
        while True:
            item = self._q.get()
            if item is None:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    def close(self) -> None:
        self._stop.set()
        while self._thread.is_alive():  # unblock a producer waiting on a full queue
            try:
                self._q.get_nowait()
            except queue.Empty:
                self._thread.join(0.01)


def run_vision(
    frames: Iterable[tuple[float, Any]],
    process: Callable[[Any, float], GazeSample],
    timings: dict[str, float],
    *,
    tick: Callable[[int], None] | None = None,
    max_queue: int = 32,
) -> tuple[list[GazeSample | None], list[tuple[int, str]]]:
    """``process(frame, t)`` over ``frames`` decoded on a separate thread.

    Returns one sample per frame (``None`` where the stage rejected the frame) and
    ``(frame index, error)`` of the rejected frames.
    Adds ``decode`` and ``vision`` seconds to ``timings``.
    """
    source = _DecodeAhead(frames, max_queue)
    samples: list[GazeSample | None] = []
    rejected: list[tuple[int, str]] = []
    vision_s = 0.0
    try:
        for index, (t, frame) in enumerate(source):
            t0 = time.perf_counter()
            try:
                samples.append(process(frame, t))
            except InputError as exc:
                samples.append(None)
                rejected.append((index, str(exc)))
            vision_s += time.perf_counter() - t0
            if tick is not None:
                tick(1)
    finally:
        source.close()
    timings["decode"] = timings.get("decode", 0.0) + source.decode_s
    timings["vision"] = timings.get("vision", 0.0) + vision_s
    return samples, rejected


@dataclass(slots=True)
class _Tracked:
    """A frame the stateful half has seen: its result (a finished ``FrameGaze``, a
    ``TrackedFace`` whose gaze job ``seq`` is on the other thread, or the error)."""

    index: int
    t_s: float
    frame: Any
    result: Any = None
    seq: int = -1
    error: str | None = None


def run_overlapped_vision(
    frames: Iterable[tuple[float, Any]],
    pipeline: Any,
    see: Callable[[Any, Any], GazeSample],
    timings: dict[str, float],
    *,
    tick: Callable[[int], None] | None = None,
    ahead: int = DEFAULT_VISION_AHEAD,
    max_queue: int = 32,
) -> tuple[list[GazeSample | None], list[tuple[int, str]]]:
    """What :func:`run_vision` gives with ``process = see(frame, pipeline.process(frame, t))``,
    with the pipeline's pure half on a second thread (module docstring).

    ``pipeline``: a :class:`~helpcue.vision.pipeline.FaceGazePipeline`; ``see(frame,
    frame_gaze)`` turns each frame's result into its sample, in frame order (and may show
    it to a watch). ``ahead``: frames tracked before the oldest is settled. Adds
    ``decode`` and ``vision`` seconds (both halves' threads) to ``timings``.
    """
    from helpcue.vision.iris import INPUT_PX
    from helpcue.vision.pipeline import TrackedFace

    jobs: queue.Queue[tuple[int, TrackedFace] | None] = queue.Queue()
    done: queue.Queue[tuple[int, Any]] = queue.Queue()
    gaze_s = 0.0

    def gaze_half() -> None:
        nonlocal gaze_s
        while (job := jobs.get()) is not None:
            seq, face = job
            t0 = time.perf_counter()
            try:
                result: Any = pipeline.eye_gaze(face)
            except BaseException as exc:  # handed to the scoring thread, raised there
                result = exc
            gaze_s += time.perf_counter() - t0
            done.put((seq, result))

    worker = threading.Thread(target=gaze_half, name="helpcue-score-gaze", daemon=True)
    worker.start()
    source = _DecodeAhead(frames, max_queue)
    decoded = enumerate(source)
    pending: deque[_Tracked] = deque()  # tracked, in frame order, not yet settled
    again: deque[_Tracked] = deque()  # frames to track again after a reset
    samples: list[GazeSample | None] = []
    rejected: list[tuple[int, str]] = []
    track_s = 0.0
    seq = 0
    crops = pipeline.iris is not None
    try:
        while True:
            while len(pending) < ahead:
                if again:
                    item = again.popleft()
                else:
                    nxt = next(decoded, None)
                    if nxt is None:
                        break
                    item = _Tracked(nxt[0], nxt[1][0], nxt[1][1])
                t0 = time.perf_counter()
                try:
                    buf = np.empty((2, INPUT_PX, INPUT_PX, 3), np.uint8) if crops else None
                    item.result = pipeline.track(item.frame, item.t_s, eye_crops=buf)
                except InputError as exc:
                    item.error = str(exc)
                if isinstance(item.result, TrackedFace):
                    item.seq = seq
                    jobs.put((seq, item.result))
                    seq += 1
                track_s += time.perf_counter() - t0
                pending.append(item)
            if not pending:
                break
            item = pending.popleft()
            if item.seq >= 0:
                while True:  # gaze jobs of frames a reset sent back are skipped
                    got, gaze = done.get()
                    if got == item.seq:
                        break
                if isinstance(gaze, InputError):
                    item.error = str(gaze)
                elif isinstance(gaze, BaseException):
                    raise gaze
                else:
                    t0 = time.perf_counter()
                    item.result = pipeline.settle(item.result, gaze)
                    track_s += time.perf_counter() - t0
                    if not item.result.face:  # settle reset the state: the frames after it again
                        for later in reversed(pending):
                            later.result, later.seq, later.error = None, -1, None
                            again.appendleft(later)
                        pending.clear()
            if item.error is not None:
                samples.append(None)
                rejected.append((item.index, item.error))
            else:
                samples.append(see(item.frame, item.result))
            if tick is not None:
                tick(1)
    finally:
        jobs.put(None)
        source.close()
        worker.join()
    timings["decode"] = timings.get("decode", 0.0) + source.decode_s
    timings["vision"] = timings.get("vision", 0.0) + track_s + gaze_s
    return samples, rejected
