"""Perception for one session: video frames → gaze samples, audio → utterances.

Both are stateful per stream (face tracking; the VAD and recogniser stream), so each
session gets its own :class:`FrameStage` and :class:`AudioStage`, built lazily on the
first frame / chunk. Their methods are blocking and CPU-heavy: a live session runs them
in the server's bounded perception and ASR pools, one at a time per session, in input
order; ``helpcue score`` and MCAP replay run the same stages on recorded inputs.

Decoding and model errors are :class:`~helpcue.errors.InputError` naming the proto field
(``video_frame.data``, ``audio_chunk.sample_rate_hz``, ...); a missing model or package
is a :class:`~helpcue.errors.BackendError` (UNIMPLEMENTED in-band). A frame stage with a
watch (:mod:`helpcue.observer`) shows it each decoded frame and what vision saw on it.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from helpcue.audio.asr import DEFAULT_ASR_BACKEND, AsrOptions, model_dir_problem
from helpcue.errors import BackendError, HelpcueError, InputError, ParameterError
from helpcue.inputs import GazeSample, Utterance
from helpcue.observer import SessionWatch
from helpcue.vocabulary import NO_VOCABULARY, Vocabulary

__all__ = ["ASR_SLICE_S", "AudioStage", "FrameGazeEvent", "FrameInput", "FrameStage", "PerceptionOptions",
           "audio_slices", "warm_up_perception"]

logger = logging.getLogger(__name__)

_ENCODINGS = {1: "jpeg", 2: "png", 3: "bgr", 4: "gray"}


@dataclass(frozen=True, kw_only=True, slots=True)
class PerceptionOptions:
    """Perception settings: the vision models' folder (None: the default models folder's
    ``perception/``), the speech recogniser's backend and its model folder (see
    :class:`~helpcue.audio.asr.AsrOptions`). ``helpcue serve`` (``ServerConfig.perception``)
    and ``helpcue score`` (``ScoreOptions.perception``) each carry one."""

    vision_models_dir: Path | None = None
    #: One of :class:`~helpcue.audio.asr.AsrBackend`.
    asr_backend: str = DEFAULT_ASR_BACKEND
    #: The recogniser's model folder; None: the backend's own (faster_whisper: the pinned
    #: tiny.en; vosk needs one).
    asr_model_dir: str | None = None
    #: Recognitions the shared recogniser runs at once (:attr:`~helpcue.audio.asr.AsrOptions.workers`;
    #: the server: its ASR threads, those kept for real-time sessions included).
    asr_workers: int = 1

    def __post_init__(self) -> None:
        """The recogniser's own checks (fields ``asr.backend``, ``asr.model_dir``), and the
        backend's model folder rule (:func:`~helpcue.audio.asr.model_dir_problem`)."""
        AsrOptions(backend=self.asr_backend, model_dir=self.asr_model_dir, workers=self.asr_workers)
        if (problem := model_dir_problem(self.asr_backend, self.asr_model_dir)) is not None:
            raise ParameterError(problem, field="asr.model_dir")


@dataclass(frozen=True, slots=True)
class FrameGazeEvent:
    """What vision saw on one frame (angles in radians, OpenFace 2.0 conventions)."""

    capture_time_s: float
    face_found: bool
    gaze_angle_x_rad: float
    gaze_angle_y_rad: float
    pose_rx_rad: float
    pose_ry_rad: float
    pose_rz_rad: float
    confidence: float


@dataclass(frozen=True, slots=True)
class FrameInput:
    capture_time_s: float
    encoding: int
    data: bytes
    width_px: int
    height_px: int


_SIGNATURES = {"jpeg": ("JPEG", b"\xff\xd8\xff"), "png": ("PNG", b"\x89PNG")}


def _check_signature(kind: str, data: bytes) -> None:
    """Bytes of the other encoded format mean the encoding is wrong (anything else that is
    not the format named is the decoder's ``video_frame.data`` error)."""
    said, head = _SIGNATURES[kind]
    if not data.startswith(head):
        looks = next((name for name, sig in _SIGNATURES.values() if data.startswith(sig)), None)
        if looks is not None:
            raise InputError(f"encoding is {said} but the data are {looks} (they start with the {looks} signature)",
                             field="video_frame.encoding")


def _rename(exc: HelpcueError, prefix: str, names: dict[str, str]) -> InputError:
    field = names.get(exc.field, exc.field)
    return InputError(exc.detail, field=field if field.startswith(prefix) else f"{prefix}.{field}")


class FrameStage:
    """Decode one frame and run the face → gaze pipeline on it."""

    _FIELDS: ClassVar[dict[str, str]] = {
        "frame.data": "video_frame.data",
        "frame.width": "video_frame.width_px",
        "frame.height": "video_frame.height_px",
        "frame.pixel_format": "video_frame.encoding",
        "frame.t_s": "video_frame.capture_time_s",
        "frame": "video_frame.data",
    }

    def __init__(self, options: PerceptionOptions, camera: tuple[float | None, ...], *,
                 watch: SessionWatch | None = None) -> None:
        self._options = options
        self._camera = camera
        self._pipeline: Any = None
        self._watch = watch

    def _load(self) -> Any:
        try:
            from helpcue.vision.config import CameraIntrinsics, VisionConfig
            from helpcue.vision.pipeline import FaceGazePipeline
        except ImportError as exc:  # pragma: no cover - vision is part of the package
            raise BackendError(f"the vision stage is not installed: {exc}", field="video_frame") from None
        fx, fy, cx, cy = self._camera
        kwargs: dict[str, Any] = {"camera": CameraIntrinsics(fx_px=fx, fy_px=fy, cx_px=cx, cy_px=cy)}
        if self._options.vision_models_dir is not None:
            kwargs["models_dir"] = self._options.vision_models_dir
        try:
            return FaceGazePipeline(VisionConfig(**kwargs))
        except HelpcueError as exc:
            raise BackendError(f"the vision models cannot be loaded: {exc}", field="video_frame") from None

    def process(self, frame: FrameInput) -> tuple[GazeSample, FrameGazeEvent]:
        from helpcue.vision.decode import decode_image_bytes, decode_raw_frame

        if self._pipeline is None:
            self._pipeline = self._load()
        kind = _ENCODINGS.get(frame.encoding)
        try:
            if kind is None:
                raise InputError(
                    f"expected JPEG, PNG, RAW_BGR8 or RAW_GRAY8, got encoding {frame.encoding}",
                    field="video_frame.encoding",
                )
            if kind in ("jpeg", "png"):
                _check_signature(kind, frame.data)
                image = decode_image_bytes(frame.data, field="video_frame.data")
                h, w = image.shape[:2]
                for name, want, got in (("width_px", frame.width_px, w), ("height_px", frame.height_px, h)):
                    if want not in (0, got):
                        raise InputError(f"frame decodes to {got}, message says {want}", field=f"video_frame.{name}")
            else:
                if kind == "bgr":
                    image = decode_raw_frame(frame.data, frame.width_px, frame.height_px, "bgr")
                else:
                    image = decode_raw_frame(frame.data, frame.width_px, frame.height_px, "gray")
        except InputError as exc:
            raise _rename(exc, "video_frame", self._FIELDS) from None
        try:
            self._pipeline.config.camera.check_frame(image.shape[1], image.shape[0])
        except InputError as exc:
            raise InputError(exc.detail, field=f"config.{exc.field}") from None
        try:
            fg = self._pipeline.process(image, frame.capture_time_s)
        except InputError as exc:
            raise _rename(exc, "video_frame", self._FIELDS) from None
        if self._watch is not None:
            self._watch.frame(image, frame.data if kind == "jpeg" else None, fg)
        sample = fg.to_sample()
        event = FrameGazeEvent(
            fg.t_s, fg.face, fg.gaze_angle_x, fg.gaze_angle_y, fg.pose_rx, fg.pose_ry, fg.pose_rz, fg.confidence
        )
        return sample, event


#: Audio the server gives the speech detector at a time (s): a longer chunk is fed in
#: slices of this length, each its own turn on the VAD threads (the utterances are the
#: same as for the whole chunk: the recogniser's stream does not depend on how it is cut).
ASR_SLICE_S = 1.0


def audio_slices(capture_time_s: float, sample_rate_hz: int, channels: int, pcm16: bytes,
                 slice_s: float = ASR_SLICE_S) -> list[tuple[float, int, int, bytes]]:
    """An audio chunk as :meth:`AudioStage.feed` arguments of at most ``slice_s`` each, in
    whole frames, each with the time of its first frame. A chunk :meth:`AudioStage.feed`
    will refuse (a bad format) is one slice, refused as a whole."""
    frame = 2 * channels
    rate = sample_rate_hz
    step = max(1, int(rate * slice_s)) * frame
    if channels not in (1, 2) or rate <= 0 or len(pcm16) <= step or len(pcm16) % frame:
        return [(capture_time_s, sample_rate_hz, channels, pcm16)]
    return [(capture_time_s + i / frame / rate, rate, channels, pcm16[i:i + step]) for i in range(0, len(pcm16), step)]


class AudioStage:
    """A session's speech recogniser stream: PCM16 chunks in, utterances out, recognised
    with the session's task vocabulary (:mod:`helpcue.vocabulary`: its own words, then
    its bundle's)."""

    #: The recognisers shared by all sessions, one per (backend, model folder), for the
    #: backends whose recogniser says it is ``shareable``
    #: (:class:`~helpcue.audio.asr.Recognizer`). A session of another backend builds its
    #: own, so that what it is told depends on its own audio only.
    _recognizers: ClassVar[dict[tuple[str, str | None, int], Any]] = {}
    _lock = threading.Lock()

    def __init__(self, options: PerceptionOptions, vocabulary: Vocabulary = NO_VOCABULARY, *,
                 defer_recognition: bool = False) -> None:
        """``vocabulary``: the session's task words (passed to the recogniser).
        ``defer_recognition``: :meth:`feed` and :meth:`finish` only find the speech, and
        :meth:`recognize` turns it into utterances (the same ones; see
        :class:`~helpcue.audio.transcriber.StreamingTranscriber`)."""
        self._options = options
        self.vocabulary = vocabulary
        self._defer = defer_recognition
        self._own_recognizer: Any = None
        self._transcriber: Any = None
        self._format: tuple[int, int] | None = None
        self.audio_end_s: float | None = None

    def _recognizer(self) -> Any:
        key = (self._options.asr_backend, self._options.asr_model_dir, self._options.asr_workers)
        if not self._shareable(key[0]):
            if self._own_recognizer is None:
                self._own_recognizer = self._load(key)
            return self._own_recognizer
        with self._lock:
            if key not in self._recognizers:
                self._recognizers[key] = self._load(key)
            return self._recognizers[key]

    @staticmethod
    def _shareable(backend: str) -> bool:
        """Whether ``backend``'s recogniser may serve every session (its ``shareable``)."""
        try:
            from helpcue.audio.recognizers import recognizer_class

            return recognizer_class(backend).shareable
        except ImportError as exc:
            raise BackendError(f"speech recognition is not installed: {exc}", field="audio_chunk") from None

    @staticmethod
    def _load(key: tuple[str, str | None, int]) -> Any:
        try:
            from helpcue.audio.asr import AsrOptions
            from helpcue.audio.recognizers import create_recognizer

            return create_recognizer(AsrOptions(backend=key[0], model_dir=key[1], workers=key[2]))
        except ImportError as exc:
            raise BackendError(f"speech recognition is not installed: {exc}", field="audio_chunk") from None
        except HelpcueError as exc:
            raise BackendError(f"the speech recogniser cannot be loaded: {exc}", field="audio_chunk") from None

    def feed(self, capture_time_s: float, sample_rate_hz: int, channels: int, pcm16: bytes) -> list[Utterance]:
        from helpcue.audio.pcm import check_format
        from helpcue.audio.transcriber import StreamingTranscriber

        names = {
            "sample_rate_hz": "audio_chunk.sample_rate_hz",
            "channels": "audio_chunk.channels",
            "pcm": "audio_chunk.pcm16",
            "audio.start_s": "audio_chunk.capture_time_s",
        }
        try:
            check_format(sample_rate_hz, channels)
            if self._format is None:
                self._transcriber = StreamingTranscriber(
                    self._recognizer(), sample_rate_hz=sample_rate_hz, channels=channels,
                    defer_recognition=self._defer,
                    vocabulary=self.vocabulary.entries,
                )
                self._format = (sample_rate_hz, channels)
            elif self._format != (sample_rate_hz, channels):
                raise InputError(
                    f"the session's audio is {self._format[0]} Hz x {self._format[1]}; chunks cannot change it",
                    field="audio_chunk.sample_rate_hz",
                )
            if len(pcm16) % (2 * channels):
                raise InputError(f"expected whole {channels}-channel 16-bit frames, got {len(pcm16)} bytes",
                                 field="audio_chunk.pcm16")
            out: list[Utterance] = self._transcriber.feed(pcm16, capture_time_s)
        except InputError as exc:
            raise _rename(exc, "audio_chunk", names) from None
        self.end_chunk(capture_time_s, sample_rate_hz, channels, pcm16)
        return out

    def end_chunk(self, capture_time_s: float, sample_rate_hz: int, channels: int, pcm16: bytes) -> None:
        """The chunk has been fed (whole, or in :func:`audio_slices`): audio is processed up
        to its end (the same number either way)."""
        self.audio_end_s = capture_time_s + len(pcm16) / (2 * channels * sample_rate_hz)

    def finish(self) -> list[Utterance]:
        if self._transcriber is None:
            return []
        out: list[Utterance] = self._transcriber.finish()
        return out

    @property
    def settled_s(self) -> float | None:
        """Every utterance of the audio up to this time has been given out (None: no audio
        yet): :attr:`helpcue.audio.transcriber.StreamingTranscriber.settled_s`."""
        if self._transcriber is None:
            return None
        settled: float | None = self._transcriber.settled_s
        return settled

    @property
    def pending(self) -> bool:
        """Speech found and not yet recognised (``defer_recognition``)."""
        return self._transcriber is not None and bool(self._transcriber.pending)

    def recognize(self) -> list[Utterance]:
        """The utterances of the speech found so far (``defer_recognition``), in order."""
        out: list[Utterance] = [] if self._transcriber is None else self._transcriber.recognize()
        return out


def warm_up_perception(options: PerceptionOptions) -> list[str]:
    """Load the speech recogniser and run the vision pipeline on one blank frame, so the
    first session with audio or video does not pay for loading them. Returns what could
    not be loaded (the server then serves without that input kind)."""
    import numpy as np

    problems = []
    try:
        AudioStage(options)._recognizer()
    except BackendError as exc:
        problems.append(str(exc))
    try:
        blank = np.zeros((64, 64, 3), dtype=np.uint8).tobytes()
        FrameStage(options, (None, None, None, None)).process(FrameInput(0.0, 3, blank, 64, 64))
    except BackendError as exc:
        problems.append(str(exc))
    return problems
