"""The fair pool hands its threads out by least used time: a key that floods it does not
make another key's job wait behind the flood, jobs of one key run in order, results and
errors come back to their callers (real threads, real event loop)."""

from __future__ import annotations

import asyncio
import threading
from concurrent.futures import ThreadPoolExecutor

import pytest
from helpcue.server.fair_pool import FairPool


def test_a_flooding_key_does_not_delay_another_behind_its_queue() -> None:
    order: list[str] = []
    gate = threading.Event()

    def job(name: str) -> str:
        if name == "a0":
            gate.wait(10)  # the flood's first job is running when the other key arrives
        order.append(name)
        return name

    async def main() -> list[str]:
        with ThreadPoolExecutor(1) as executor:
            pool = FairPool(executor, 1)
            flood = [asyncio.ensure_future(pool.run("a", job, f"a{i}")) for i in range(10)]
            await asyncio.sleep(0.05)
            other = asyncio.ensure_future(pool.run("b", job, "b0"))
            await asyncio.sleep(0.05)
            assert pool.waiting == 10  # a1..a9 and b0
            gate.set()
            return list(await asyncio.gather(*flood, other))

    results = asyncio.run(main())
    assert results == [f"a{i}" for i in range(10)] + ["b0"]
    assert order[:2] == ["a0", "b0"]  # b0 right after the job that was running
    assert order[2:] == [f"a{i}" for i in range(1, 10)]  # a's jobs in their order


def test_errors_reach_their_caller_and_the_pool_goes_on() -> None:
    def fail() -> None:
        raise ValueError("bad input")

    async def main() -> int:
        with ThreadPoolExecutor(2) as executor:
            pool = FairPool(executor, 2)
            with pytest.raises(ValueError, match="bad input"):
                await pool.run("a", fail)
            pool.forget("a")
            return await pool.run("a", lambda: 7)

    assert asyncio.run(main()) == 7
