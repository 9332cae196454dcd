"""The fair pool hands its threads out by least used time: a key that floods it does not
make another key's job wait behind the flood, jobs of one key run in order, results and
errors come back to their callers (real threads, real event loop)."""

from __future__ import annotations

import asyncio
import threading
from concurrent.futures import ThreadPoolExecutor

import pytest
from helpcue.server.sessions.fair_pool import BULK, OFFLINE, REALTIME, FairPool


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


def test_a_real_time_job_takes_a_reserved_thread_while_bulk_work_holds_the_others() -> None:
    """One thread for all, one kept for real time: a flood's bulk job is running (and more
    wait) when a real-time job arrives; it runs at once, beside the flood, instead of
    waiting for the running job. Bulk jobs never take the reserved thread."""
    gate = threading.Event()
    running: list[str] = []

    def job(name: str) -> str:
        running.append(name)
        if name.startswith("bulk"):
            gate.wait(10)
        return name

    async def main() -> tuple[str, list[str], int]:
        with ThreadPoolExecutor(2) as executor:
            pool = FairPool(executor, 1, reserved=1)
            flood = [asyncio.ensure_future(pool.run("flood", job, f"bulk{i}", job_class=BULK)) for i in range(3)]
            other = asyncio.ensure_future(pool.run("other", job, "bulk-other", job_class=BULK))
            await asyncio.sleep(0.05)
            live = await asyncio.wait_for(pool.run("robot", job, "realtime", job_class=REALTIME), 5)
            seen, waiting = list(running), pool.waiting
            gate.set()
            await asyncio.gather(*flood, other)
            return live, seen, waiting

    live, seen, waiting = asyncio.run(main())
    assert live == "realtime"
    assert seen == ["bulk0", "realtime"]  # the reserved thread ran it while bulk0 held the shared one
    assert waiting == 3  # bulk1, bulk2 and bulk-other still wait for the shared thread


def test_classes_go_in_order_real_time_bulk_offline() -> None:
    """With one thread busy, waiting jobs start by class (real time, then bulk, then
    offline), whatever their used time, and by used time within a class."""
    gate = threading.Event()
    order: list[str] = []

    def job(name: str) -> None:
        if name == "first":
            gate.wait(10)
        order.append(name)

    async def main() -> None:
        with ThreadPoolExecutor(1) as executor:
            pool = FairPool(executor, 1)
            jobs = [asyncio.ensure_future(pool.run("busy", job, "first", job_class=BULK))]
            await asyncio.sleep(0.05)
            for name, cls in (("score", OFFLINE), ("recording", BULK), ("robot", REALTIME)):
                jobs.append(asyncio.ensure_future(pool.run(name, job, name, job_class=cls)))
            await asyncio.sleep(0.05)
            gate.set()
            await asyncio.gather(*jobs)

    asyncio.run(main())
    assert order == ["first", "robot", "recording", "score"]
