"""The labelling path's order for waiting units of work: leases first, answers bounded."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

from server.annotation.scheduling import ANSWER, LEASE, LeasesFirst


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Holders:
    """Requests that take a slot and hold it until told to let go, recording who got in."""

    def __init__(self, order: LeasesFirst) -> None:
        self.order = order
        self.got: list[str] = []
        self._go: dict[str, asyncio.Event] = {}
        self.tasks: dict[str, asyncio.Task[None]] = {}

    async def start(self, name: str) -> None:
        """Start request ``name`` (its kind is its first letter: L or A) and let it queue."""
        self._go[name] = asyncio.Event()
        self.tasks[name] = asyncio.create_task(self._hold(name))
        await _settle()

    async def _hold(self, name: str) -> None:
        async with self.order.slot(LEASE if name[0] == "L" else ANSWER):
            self.got.append(name)
            await self._go[name].wait()

    async def done(self, name: str) -> None:
        self._go[name].set()
        await self.tasks[name]
        await _settle()


async def _settle() -> None:
    for _ in range(5):
        await asyncio.sleep(0)


def run(test: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(test())  # type: ignore[arg-type]


def test_a_freed_slot_goes_to_the_oldest_lease_before_older_answers() -> None:
    async def scenario() -> None:
        h = Holders(LeasesFirst(2, answer_max_wait=10.0, clock=Clock()))
        for name in ["A1", "A2", "A3", "L1", "A4", "L2"]:
            await h.start(name)
        assert h.got == ["A1", "A2"] and h.order.free == 0
        await h.done("A1")
        assert h.got[2:] == ["L1"]
        await h.done("A2")
        assert h.got[3:] == ["L2"]
        await h.done("L1")
        await h.done("L2")
        assert h.got[4:] == ["A3", "A4"]  # then the answers, oldest first
        await h.done("A3")
        await h.done("A4")
        assert h.order.free == 2 and h.order.holding == {LEASE: 0, ANSWER: 0}

    run(scenario)


def test_an_answer_that_waited_long_enough_goes_before_the_leases() -> None:
    async def scenario() -> None:
        clock = Clock()
        h = Holders(LeasesFirst(1, answer_max_wait=0.5, clock=clock))
        await h.start("L0")
        await h.start("A1")
        clock.now = 0.4
        await h.start("L1")
        await h.done("L0")
        assert h.got == ["L0", "L1"]  # A1 waited 0.4 s: the lease first
        await h.start("L2")
        clock.now = 0.5
        await h.done("L1")
        assert h.got == ["L0", "L1", "A1"]  # 0.5 s: its turn, though L2 waits
        await h.done("A1")
        assert h.got[3:] == ["L2"]
        await h.done("L2")

    run(scenario)


def test_answers_hold_at_most_their_slots_and_a_lease_takes_the_one_left() -> None:
    async def scenario() -> None:
        h = Holders(LeasesFirst(3, answer_max_wait=10.0, answer_slots=2, clock=Clock()))
        for name in ["A1", "A2", "A3"]:
            await h.start(name)
        assert h.got == ["A1", "A2"] and h.order.free == 1  # A3 waits beside a free slot
        await h.start("L1")
        assert h.got == ["A1", "A2", "L1"]  # no wait for the answers' commits
        await h.start("A4")
        await h.done("L1")
        assert h.got == ["A1", "A2", "L1"] and h.order.free == 1  # the leases' slot stays free
        await h.done("A1")
        assert h.got[3:] == ["A3"]
        for name in ["A2", "A3"]:
            await h.done(name)
        await h.done("A4")
        assert h.got[4:] == ["A4"] and h.order.free == 3

    run(scenario)


def test_a_request_cancelled_while_it_waits_or_once_handed_a_slot_gives_nothing_away() -> None:
    async def scenario() -> None:
        order = LeasesFirst(1, answer_max_wait=10.0, clock=Clock())
        h = Holders(order)
        await h.start("L0")
        await h.start("L1")
        await h.start("A1")
        h.tasks["L1"].cancel()  # while it waits
        await _settle()
        assert order.waiting(LEASE) == 0 and order.waiting(ANSWER) == 1
        await h.done("L0")
        assert h.got == ["L0", "A1"]
        await h.done("A1")
        held = order.slot(ANSWER)  # the test holds the slot itself ...
        await held.__aenter__()
        await h.start("L2")
        await held.__aexit__(None, None, None)  # ... hands it to L2 ...
        h.tasks["L2"].cancel()  # ... which is cancelled before it runs
        await _settle()
        assert h.got == ["L0", "A1"] and order.free == 1 and order.holding[LEASE] == 0
        await h.start("L3")
        assert h.got[2:] == ["L3"]
        await h.done("L3")

    run(scenario)
