"""Room for a call before the servicer works on it: the streams that wait for their
config, and the unary calls of each client.

* :class:`ConfigWaits`: at most ``max_unconfigured_streams`` streams wait for their
  ``SessionConfig`` at once, so that streams that never send one cannot take the slots of
  gRPC's concurrent-call limit that health checks, admin calls and real sessions need. A
  new stream beyond that ends a waiting one (RESOURCE_EXHAUSTED) and gets its chance: the
  one that has waited longest on the connection with the most streams waiting. A client
  sends its config right away, on a connection of its own, so a flood of streams that
  never send one ends its own streams first; only a flood spread over as many
  connections, and faster than a config arrives, can end a real one.
* :class:`UnaryCalls`: at most ``max_unary_calls`` ScoreUtterance / GetSessionState calls
  in progress, ``max_unary_calls_per_client`` from one peer address.

Both live on the event loop; neither is thread-safe.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections import OrderedDict
from collections.abc import AsyncIterator, Iterator
from typing import TypeVar

from helpcue.errors import LimitError, ProtocolError

__all__ = ["ConfigWaits", "UnaryCalls", "peer_address"]

T = TypeVar("T")


def peer_address(peer: str) -> str:
    """A call's client as its address without the port (``ipv4:10.0.0.7``); a peer gRPC
    gives another way (``unix:...``) as it is."""
    kind, _, rest = peer.partition(":")
    if kind in ("ipv4", "ipv6") and ":" in rest:
        return f"{kind}:{rest.rsplit(':', 1)[0]}"
    return peer


class ConfigWaits:
    """The streams waiting for their first message (see module docstring)."""

    def __init__(self, limit: int, timeout_s: float) -> None:
        self.limit = limit
        self.timeout_s = timeout_s
        #: By connection (gRPC's peer: address and port), in arrival order: each stream's
        #: number and the event that ends its wait when a newer stream needs its place.
        self._waiting: dict[str, OrderedDict[int, asyncio.Event]] = {}
        self._count = 0
        self._next = 0

    def __len__(self) -> int:
        return self._count

    def _evict(self) -> None:
        """End the oldest waiting stream of the connection with the most of them (of
        connections with as many, the one whose oldest stream came first)."""
        peer = max(self._waiting, key=lambda p: (len(self._waiting[p]), -next(iter(self._waiting[p]))))
        _n, evict = self._waiting[peer].popitem(last=False)
        self._forget(peer)
        evict.set()

    def _forget(self, peer: str) -> None:
        self._count -= 1
        if not self._waiting[peer]:
            del self._waiting[peer]

    async def first(self, requests: AsyncIterator[T], peer: str = "") -> T:
        """The stream's first message, within ``timeout_s``; LimitError naming
        ``first_message_timeout_s`` or ``max_unconfigured_streams`` otherwise, ProtocolError
        when the stream ends first. Other errors of the stream (a message that does not
        parse) come out as they are. ``peer`` is the call's connection."""
        while self._count >= self.limit:
            self._evict()
        me, evicted = self._next, asyncio.Event()
        self._next += 1
        self._waiting.setdefault(peer, OrderedDict())[me] = evicted
        self._count += 1
        read = asyncio.ensure_future(anext(requests))
        shed = asyncio.ensure_future(evicted.wait())
        try:
            await asyncio.wait((read, shed), timeout=self.timeout_s, return_when=asyncio.FIRST_COMPLETED)
            if not read.done():
                if evicted.is_set():
                    raise LimitError(f"more than {self.limit} streams were waiting for their SessionConfig, this "
                                     "one the longest on the connection with the most; send the config as the "
                                     "first message", field="max_unconfigured_streams")
                raise LimitError(f"no SessionConfig within {self.timeout_s:g} s", field="first_message_timeout_s")
            return read.result()
        except StopAsyncIteration:
            raise ProtocolError("the stream ended before its SessionConfig", field="config") from None
        finally:
            streams = self._waiting.get(peer)
            if streams is not None and streams.pop(me, None) is not None:
                self._forget(peer)
            for task in (read, shed):
                task.cancel()


class UnaryCalls:
    """ScoreUtterance / GetSessionState calls in progress, in all and by peer address."""

    def __init__(self, limit: int, per_client: int) -> None:
        self.limit = limit
        self.per_client = per_client
        self._total = 0
        self._by_client: dict[str, int] = {}

    @contextlib.contextmanager
    def slot(self, peer: str) -> Iterator[str]:
        """Room for one more call from ``peer`` (LimitError otherwise); yields the
        client's key (for the fair text threads)."""
        client = peer_address(peer)
        if self._total >= self.limit:
            raise LimitError(f"already {self.limit} ScoreUtterance/GetSessionState calls in progress; retry shortly",
                             field="max_unary_calls")
        if self._by_client.get(client, 0) >= self.per_client:
            raise LimitError(f"already {self.per_client} ScoreUtterance/GetSessionState calls in progress from this "
                             "client; wait for them", field="max_unary_calls_per_client")
        self._total += 1
        self._by_client[client] = self._by_client.get(client, 0) + 1
        try:
            yield f"client {client}"
        finally:
            self._total -= 1
            self._by_client[client] -= 1
            if not self._by_client[client]:
                del self._by_client[client]
