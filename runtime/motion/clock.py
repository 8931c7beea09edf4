"""Clocks for the control loop: the event loop's own, and a simulated one that never waits."""

from __future__ import annotations

import asyncio
import heapq
import itertools


class MonotonicClock:
    """Real time from the running event loop's monotonic clock."""

    def now(self) -> float:
        """Seconds on the event loop's clock."""
        return asyncio.get_running_loop().time()

    async def sleep_until(self, deadline: float) -> None:
        """Sleep until ``deadline`` (returns at once if it has passed)."""
        await asyncio.sleep(max(0.0, deadline - self.now()))


class SimulatedClock:
    """Virtual time that jumps from deadline to deadline, so a simulated drive takes no wall time.

    Sleepers wake in deadline order. Before each jump the clock lets every task that is ready
    run (a few rounds of the event loop), so tasks interleave as they would in real time. Only
    for code whose waits all go through this clock: a task blocked on a socket is not waited for.
    """

    #: Event-loop rounds given to ready tasks before time jumps.
    SETTLE_ROUNDS = 4

    def __init__(self, start_s: float = 0.0) -> None:
        self._now = start_s
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = itertools.count()
        self._advancing = False

    def now(self) -> float:
        """Seconds of simulated time."""
        return self._now

    async def sleep_until(self, deadline: float) -> None:
        """Wait until simulated time reaches ``deadline``."""
        if deadline <= self._now:
            await asyncio.sleep(0)
            return
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        heapq.heappush(self._sleepers, (deadline, next(self._order), fut))
        if not self._advancing:
            self._advancing = True
            loop.call_soon(self._settle, self.SETTLE_ROUNDS)
        await fut

    def _settle(self, rounds: int) -> None:
        loop = asyncio.get_running_loop()
        if rounds > 0:
            loop.call_soon(self._settle, rounds - 1)
            return
        while self._sleepers and self._sleepers[0][2].done():  # cancelled sleepers
            heapq.heappop(self._sleepers)
        if not self._sleepers:
            self._advancing = False
            return
        deadline, _, fut = heapq.heappop(self._sleepers)
        self._now = max(self._now, deadline)
        fut.set_result(None)
        loop.call_soon(self._settle, self.SETTLE_ROUNDS)
