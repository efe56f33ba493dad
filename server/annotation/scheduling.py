"""The order in which waiting labelling requests get the database: the next pair first.

At 20 annotators on PostgreSQL the labelling units of work queue for a few worker threads
(:class:`server.annotation.fast_path.LabelFastPath`), and in arrival order a next-query waited
behind every answer ahead of it. Yet an answer is what nobody watches: the page keeps it in its
outbox (``web/outbox.js``, in localStorage until the server acknowledges it) and sends it in
the background, while the next pair is what the annotator waits to see (the page asks for it
while the current pair plays; on the first pair, or when the annotator is quicker than that
request, the screen waits for it). So :class:`LeasesFirst`:

- hands a freed slot to the oldest waiting lease before the oldest waiting answer, unless that
  answer has waited ``answer_max_wait`` seconds or more (a stream of leases delays an answer
  by that much, not without bound);
- lets answers hold at most ``answer_slots`` of the slots at once, so that a lease need not
  wait for an answer's commit to reach the disk (the fast path keeps one of its threads for
  leases).

A closed-loop client, one that waits for its answer's acknowledgement before it asks for the
next pair, labels no faster for this: the time of its label moves from the lease to the answer.
The measurements are in results/annotation/README.md.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

LEASE, ANSWER = "lease", "answer"


class LeasesFirst:
    """``slots`` holders at once on one event loop, waiting leases before waiting answers.

    Args:
        slots: How many may hold a slot at once.
        answer_max_wait: Seconds after which a waiting answer goes before the waiting leases.
        answer_slots: How many of the slots answers may hold at once (all of them if None).
        clock: Monotonic seconds (tests pass their own).

    Attributes:
        free: Slots nobody holds.
        holding: Slots held by each kind, ``{"lease": n, "answer": n}``.
    """

    def __init__(
        self,
        slots: int,
        answer_max_wait: float,
        answer_slots: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.free = slots
        self.answer_max_wait = answer_max_wait
        self.answer_slots = slots if answer_slots is None else min(slots, answer_slots)
        self.holding = {LEASE: 0, ANSWER: 0}
        self._now = clock
        self._waiting: dict[str, deque[tuple[float, asyncio.Future[None]]]] = {
            LEASE: deque(),
            ANSWER: deque(),
        }

    def waiting(self, kind: str) -> int:
        """How many requests of ``kind`` wait for a slot (cancelled ones may still count)."""
        return len(self._waiting[kind])

    @asynccontextmanager
    async def slot(self, kind: str) -> AsyncIterator[None]:
        """Hold one slot for a request of ``kind`` (:data:`LEASE` or :data:`ANSWER`)."""
        await self._acquire(kind)
        try:
            yield
        finally:
            self._release(kind)

    def _may_take(self, kind: str) -> bool:
        return kind == LEASE or self.holding[ANSWER] < self.answer_slots

    async def _acquire(self, kind: str) -> None:
        # A waiting lease means no slot is free, so an answer that finds one passes nobody.
        if self.free and not self._waiting[kind] and self._may_take(kind):
            self._take(kind)
            return
        future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        entry = (self._now(), future)
        self._waiting[kind].append(entry)
        try:
            await future
        except asyncio.CancelledError:
            if future.done() and not future.cancelled():  # handed a slot, then cancelled
                self._release(kind)
            else:
                self._waiting[kind].remove(entry)
            raise

    def _take(self, kind: str) -> None:
        self.free -= 1
        self.holding[kind] += 1

    def _release(self, kind: str) -> None:
        """Give the slot back, and hand the free slots to the next waiters
        (:meth:`_next_kind`)."""
        self.holding[kind] -= 1
        self.free += 1
        while self.free:
            after = self._next_kind()
            if after is None:
                return
            _, future = self._waiting[after].popleft()
            if not future.done():  # not cancelled while it waited
                self._take(after)
                future.set_result(None)

    def _next_kind(self) -> str | None:
        """Whose turn it is: the oldest lease, or the oldest answer where it may take a slot
        and either no lease waits or it has waited ``answer_max_wait``."""
        leases, answers = self._waiting[LEASE], self._waiting[ANSWER]
        answer_due = answers and (not leases or self._now() - answers[0][0] >= self.answer_max_wait)
        if answer_due and self._may_take(ANSWER):
            return ANSWER
        return LEASE if leases else None
