"""A session's input queue: one ordered queue with a documented policy per input kind.

Inputs are processed in the order they arrived (so the originating-time rule can hold);
the queue only decides what happens when the client sends faster than the session is
processed:

==============  =========================================  ============================
input           QUEUE_POLICY_LIVE (default)                QUEUE_POLICY_BACKPRESSURE
==============  =========================================  ============================
video frame     keep the newest ``max_frames`` queued      wait for room (lossless)
                frames: the oldest queued one is dropped
                and counted (``frames_dropped``)
audio chunk     lossless up to ``max_audio_s`` seconds     wait for room (lossless)
                queued; beyond: LimitError (the session
                ends with RESOURCE_EXHAUSTED)
anything else   wait for room (lossless)                   wait for room
==============  =========================================  ============================

Room, whatever the kind: at most ``max_items`` inputs (an item's ``weight``: a gaze sample
counts one, a ``gaze_samples`` message its samples, any other message one) and
``max_bytes`` bytes (an item's ``size_bytes``, the message's size on the wire) are queued;
one item always fits an empty queue (a message is at most ``max_message_bytes``).

"Wait for room" means the server stops reading the stream, and gRPC flow control slows
the client down. The queue lives on the event loop; it is not thread-safe.
"""

from __future__ import annotations

import asyncio
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

from helpcue.errors import LimitError

__all__ = ["InputQueue", "Item"]


@dataclass(slots=True)
class Item:
    """One input as it waits: ``kind`` is the ClientMessage field name."""

    kind: str
    payload: Any
    arrival_s: float  # time.monotonic() when the message was read
    index: int  # position in the stream (0 = the config)
    audio_s: float = 0.0  # seconds of audio (audio chunks only)
    weight: int = 1  # inputs it holds (a gaze_samples message: its samples)
    size_bytes: int = 0  # the message's size on the wire


class InputQueue:
    """See the module docstring for the policies."""

    def __init__(self, *, lossless: bool, max_items: int, max_frames: int, max_audio_s: float,
                 max_bytes: int = 1 << 62) -> None:
        self.lossless = lossless
        self.max_items = max_items
        self.max_bytes = max_bytes
        self._weight = 0
        self._bytes = 0
        self.max_frames = max_frames
        self.max_audio_s = max_audio_s
        self._items: deque[Item] = deque()
        self._frames = 0
        self._kinds: Counter[str] = Counter()
        self._audio_s = 0.0
        self._cond = asyncio.Condition()
        self._closed = False
        self.frames_dropped = 0

    def __len__(self) -> int:
        return len(self._items)

    def count(self, kind: str) -> int:
        """Items of ``kind`` queued."""
        return self._kinds[kind]

    @property
    def audio_queued_s(self) -> float:
        return self._audio_s

    @property
    def inputs_queued(self) -> int:
        """Inputs queued (gaze samples one each)."""
        return self._weight

    @property
    def bytes_queued(self) -> int:
        return self._bytes

    async def put(self, item: Item, *, wait_for_room: bool = True) -> int:
        """Queue ``item``; returns how many frames were dropped to make room (LIVE only).
        ``wait_for_room=False`` queues it at once, beyond ``max_items`` (the server's own
        items, e.g. an unload's migration, which must not wait on a client)."""
        dropped = 0
        async with self._cond:
            if item.kind == "video_frame" and not self.lossless:
                while self._frames >= self.max_frames:
                    self._drop_oldest_frame()
                    dropped += 1
            elif item.kind == "audio_chunk" and not self.lossless and self._audio_s + item.audio_s > self.max_audio_s:
                raise LimitError(
                    f"more than {self.max_audio_s:g} s of audio queued: the server cannot keep up "
                    "(send audio in real time, or use QUEUE_POLICY_BACKPRESSURE)",
                    field="max_audio_queue_s",
                )
            await self._cond.wait_for(lambda: self._closed or not wait_for_room or self._has_room(item))
            if self._closed:
                return dropped
            self._items.append(item)
            self._kinds[item.kind] += 1
            if item.kind == "video_frame":
                self._frames += 1
            self._audio_s += item.audio_s
            self._weight += item.weight
            self._bytes += item.size_bytes
            self._cond.notify_all()
        self.frames_dropped += dropped
        return dropped

    def _has_room(self, item: Item) -> bool:
        if self._items and (self._weight + item.weight > self.max_items
                            or self._bytes + item.size_bytes > self.max_bytes):
            return False
        if item.kind == "video_frame":
            return self._frames < self.max_frames
        if item.kind == "audio_chunk":
            return self._audio_s == 0.0 or self._audio_s + item.audio_s <= self.max_audio_s
        return True

    def _drop_oldest_frame(self) -> None:
        for i, queued in enumerate(self._items):
            if queued.kind == "video_frame":
                del self._items[i]
                self._frames -= 1
                self._kinds["video_frame"] -= 1
                self._weight -= queued.weight
                self._bytes -= queued.size_bytes
                return

    async def get(self) -> Item | None:
        """The next item, or None once the queue is closed and empty."""
        async with self._cond:
            await self._cond.wait_for(lambda: self._closed or bool(self._items))
            if not self._items:
                return None
            item = self._items.popleft()
            self._kinds[item.kind] -= 1
            self._weight -= item.weight
            self._bytes -= item.size_bytes
            if item.kind == "video_frame":
                self._frames -= 1
            self._audio_s = max(0.0, self._audio_s - item.audio_s)
            self._cond.notify_all()
            return item

    async def close(self) -> None:
        """No more puts; :meth:`get` drains what is queued, then returns None."""
        async with self._cond:
            self._closed = True
            self._cond.notify_all()
