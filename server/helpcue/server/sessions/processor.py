"""A live session's *processor*: its inputs in arrival order, perception in the bounded
pools, engine ops to the batcher.

One :class:`SessionProcessor` per server holds the pools' threads, shared between
sessions by used time (:class:`~helpcue.server.sessions.fair_pool.FairPool`: vision, speech
finding, speech recognition, text scoring); :meth:`SessionProcessor.run` is each
session's task. A frame goes through the session's
:class:`~helpcue.perception.FrameStage`, audio through its
:class:`~helpcue.perception.AudioStage` in 1 s slices (found, then recognised), an
utterance is scored by the text model of the version it will meet; each becomes an op
(:mod:`helpcue.ops`) in the order of the inputs. An input refused here becomes a
:class:`~helpcue.ops.RejectedOp` in its place.
"""

from __future__ import annotations

import asyncio
import time
from concurrent.futures import ThreadPoolExecutor

from helpcue.errors import HelpcueError, LimitError, OrderError
from helpcue.inputs import Utterance
from helpcue.ops import AudioMarkOp, FinishOp, GazeOp, Origin, RejectedOp, UtteranceOp, UtteranceSource
from helpcue.perception import AudioStage, FrameStage, PerceptionOptions, audio_slices
from helpcue.server.config import ServerConfig
from helpcue.server.observability.metrics import Metrics
from helpcue.server.sessions.fair_pool import FairPool
from helpcue.server.sessions.live import LiveSession
from helpcue.server.sessions.queues import Item

__all__ = ["SessionProcessor"]


class SessionProcessor:
    """Runs each live session's inputs (module docstring)."""

    def __init__(self, config: ServerConfig, *, perception: PerceptionOptions, metrics: Metrics,
                 perception_pool: ThreadPoolExecutor, vad_pool: ThreadPoolExecutor, asr_pool: ThreadPoolExecutor,
                 text_pool: ThreadPoolExecutor) -> None:
        self.perception = perception
        self.metrics = metrics
        self.max_pending_utterances = config.max_pending_utterances
        #: The pools' threads shared by used time between sessions (and ScoreUtterance clients).
        self.vision = FairPool(perception_pool, config.perception_threads)
        self.vad = FairPool(vad_pool, config.vad_threads, reserved=config.realtime_threads)
        self.asr = FairPool(asr_pool, config.asr_threads, reserved=config.realtime_threads)
        self.text = FairPool(text_pool, config.text_threads, reserved=config.realtime_threads)

    async def run(self, live: LiveSession) -> None:
        """Run the session's inputs in order: perception in the pools, ops to the batcher."""
        frames: FrameStage | None = None
        audio: AudioStage | None = None
        try:
            while True:
                item = await live.queue.get()
                if item is None:
                    return
                live.busy = True
                try:
                    if item.kind == "video_frame":
                        t = item.payload.capture_time_s
                        if live.newest_gaze_s is not None and t < live.newest_gaze_s:
                            # The engine would refuse its gaze sample: say so without decoding.
                            raise OrderError(f"video frames and gaze samples must be in time order: {t} < "
                                             f"previous {live.newest_gaze_s}", field="video_frame.capture_time_s")
                        if frames is None:
                            frames = FrameStage(self.perception, live.options.camera, watch=live.watch)
                        t0 = time.monotonic()
                        sample, fg = await self.vision.run(live.pool_key, frames.process, item.payload,
                                                           job_class=live.input_class)
                        self.metrics.child("stage_seconds", "frame").observe(time.monotonic() - t0)
                        if "frame_gaze" in live.options.outputs:
                            live.emit(fg)
                        await live.add_op(GazeOp(sample, "video_frame", _origin(item)))
                    elif item.kind == "audio_chunk":
                        if audio is None:
                            audio = AudioStage(self.perception, live.options.vocabulary, defer_recognition=True)
                        chunk = skip_heard_audio(live, item.payload)
                        if chunk is None:  # resent after a resume, all of it heard before the break
                            continue
                        t0 = time.monotonic()
                        utts = []
                        for piece in audio_slices(*chunk):  # each its own turn, in its class now
                            cls = live.speech_class(time.monotonic())
                            utts += await self.vad.run(live.pool_key, audio.feed, *piece, job_class=cls)
                            if audio.pending:  # speech found: recognise it (the costly part)
                                utts += await self.asr.run(live.pool_key, audio.recognize, job_class=cls)
                        audio.end_chunk(*chunk)
                        self.metrics.child("stage_seconds", "audio").observe(time.monotonic() - t0)
                        for u in utts:
                            await self._add_utterance(live, "asr", u, item)
                        if audio.audio_end_s is not None:  # set by end_chunk
                            await live.add_op(AudioMarkOp(audio.audio_end_s, _origin(item), audio.settled_s))
                    elif item.kind == "utterance":
                        # Late ones count too: every utterance not yet consumed by a tick.
                        limit = self.max_pending_utterances
                        if live.utterances_waiting() + live.core.pending_utterances >= limit:
                            raise LimitError(f"max_pending_utterances: already {limit} utterances ahead of the gaze "
                                             "stream or waiting for the engine; send the gaze samples up to them "
                                             "first", field="utterance.end_s")
                        await self._add_utterance(live, "client", item.payload, item)
                    elif item.kind == "end":
                        if audio is not None:
                            cls = live.speech_class(time.monotonic())
                            last = await self.vad.run(live.pool_key, audio.finish, job_class=cls)
                            if audio.pending:
                                last += await self.asr.run(live.pool_key, audio.recognize, job_class=cls)
                            for u in last:
                                await self._add_utterance(live, "asr", u, item, "audio_chunk")
                        await live.add_op(FinishOp(_origin(item, "end")))
                        return
                    elif item.kind == "gaze_samples":
                        for op in item.payload:  # one message's samples, together
                            await live.add_op(op)
                    else:
                        await live.add_op(item.payload)  # gaze, robot speech and migrations come as their ops
                except HelpcueError as exc:  # counted in helpcue_inputs_rejected_total when sent
                    # Through the engine ops, so that it comes out in the order of the inputs.
                    await live.add_op(RejectedOp(exc, _origin(item)))
                finally:
                    live.busy = False
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            live.fail(exc)
        finally:
            # A cancel's traceback keeps this frame: let go of the vision models (several
            # MB of onnxruntime sessions) and the recogniser stream now.
            frames = audio = item = None

    async def _add_utterance(self, live: LiveSession, source: UtteranceSource, utt: Utterance, item: Item,
                             input_kind: str = "") -> None:
        """Score ``utt`` on the text threads (by the text model of the version the op
        stream will be on), then queue it for the engine."""
        engine = live.scoring_engine
        p = await self.text.run(live.pool_key, engine.score_texts, [utt.text],
                                job_class=live.text_class(source, time.monotonic()))
        await live.add_op(UtteranceOp(utt, source, float(p[0]), engine, _origin(item, input_kind)))


AudioChunk = tuple[float, int, int, bytes]


def skip_heard_audio(live: LiveSession, chunk: AudioChunk) -> AudioChunk | None:
    """A resumed session's audio from :attr:`LiveSession.audio_skip_until_s` on (its speech
    before that was heard before the break): the chunk cut there, None when all of it
    lies before; every later chunk as it is."""
    skip = live.audio_skip_until_s
    if skip is None:
        return chunk
    t, rate, channels, pcm = chunk
    frame = 2 * channels
    cut = max(0, round((skip - t) * rate)) * frame
    if cut >= len(pcm):
        return None
    live.audio_skip_until_s = None
    return (t + cut // frame / rate, rate, channels, pcm[cut:]) if cut else chunk


def _origin(item: Item, input_kind: str = "") -> Origin:
    """The origin of the ops made from ``item`` (``input_kind``: the ClientMessage field, if
    not the item's kind)."""
    return Origin(item.arrival_s, item.index, input_kind or item.kind)
