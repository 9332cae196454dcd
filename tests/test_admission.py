"""Room for calls: streams waiting for their config (ended by connection with the most
waiting first), unary calls per client (real asyncio, no server)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest
from helpcue.errors import LimitError
from helpcue.server.transport.admission import ConfigWaits, UnaryCalls, peer_address


async def stream(first_after_s: float | None, message: str = "config") -> AsyncIterator[str]:
    """A stream whose first message comes after ``first_after_s`` (None: never)."""
    await asyncio.sleep(3600 if first_after_s is None else first_after_s)
    yield message


def test_a_flood_on_one_connection_ends_its_own_streams_not_a_slow_real_one() -> None:
    async def main() -> tuple[str, list[BaseException | str]]:
        waits = ConfigWaits(limit=4, timeout_s=30)
        real = asyncio.ensure_future(waits.first(stream(0.3), "ipv4:10.0.0.2:40000"))
        await asyncio.sleep(0.01)
        flood = [asyncio.ensure_future(waits.first(stream(None), "ipv4:10.0.0.9:50000")) for _ in range(40)]
        await asyncio.sleep(0.05)
        assert len(waits) == 4
        first = await real
        for f in flood:
            f.cancel()
        return first, list(await asyncio.gather(*flood, return_exceptions=True))

    first, flood = asyncio.run(main())
    assert first == "config"
    ended = [r for r in flood if isinstance(r, LimitError)]
    assert len(ended) == 37  # 40 in, the real one and 3 of the flood stay
    assert all(r.field == "max_unconfigured_streams" for r in ended)


def test_without_a_first_message_in_time() -> None:
    async def main() -> None:
        waits = ConfigWaits(limit=4, timeout_s=0.1)
        with pytest.raises(LimitError, match=r"no SessionConfig within 0\.1 s"):
            await waits.first(stream(None), "ipv4:10.0.0.2:1")
        assert len(waits) == 0

    asyncio.run(main())


def test_unary_calls_per_client_and_in_all() -> None:
    calls = UnaryCalls(limit=3, per_client=2)
    with calls.slot("ipv4:10.0.0.1:1000") as a, calls.slot("ipv4:10.0.0.1:1001"):
        assert a == "client ipv4:10.0.0.1"
        with pytest.raises(LimitError, match="from this client") as info, calls.slot("ipv4:10.0.0.1:1002"):
            pass
        assert info.value.field == "max_unary_calls_per_client"
        with calls.slot("ipv6:[::1]:5000"), pytest.raises(LimitError, match="already 3"), \
                calls.slot("ipv4:10.0.0.3:1"):
            pass
    with calls.slot("ipv4:10.0.0.1:1003"), calls.slot("ipv4:10.0.0.1:1004"):
        pass  # freed again
    assert peer_address("ipv6:[::1]:5000") == "ipv6:[::1]"
    assert peer_address("unix:/tmp/sock") == "unix:/tmp/sock"
