"""The gateway's clock (``gateway.clock.Clock``) in lockstep with a soft-PLC's virtual time.

Time is the soft-PLC's own: its tick count times its step (``SoftPlc.time_s``), moved only
by stepping it. When the gateway's cycle waits for a deadline the soft-PLC is stepped, tick
by tick, to the first tick at or after it, and the wait returns at once: the cycle then
reads inputs the plant published at exactly that moment, and its outputs reach the PLC's
next scan. No wall time passes, so a cycle costs what its code and 20 plant ticks cost.

Whoever drives the rig (``sim_plant.virtual_rig``) says how far the cycle may run
(``run_to``): a deadline past that parks the cycle until the driver moves on, so a test
acts between two cycles, at a known time. Other waits (a link's reconnect backoff) do not
move time; they return once the cycle's deadlines, or ``step_to``, have moved it past them.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math

from sim_plant.softplc import SoftPlc

_EPS_S = 1e-9  # deadlines are sums of floats: equal within this counts as equal


class PlantClock:
    """``now``, ``sleep_until`` and ``sleep`` on ``plc``'s simulated time."""

    def __init__(self, plc: SoftPlc) -> None:
        self._plc = plc
        self._horizon = plc.time_s  # nothing runs past this until the driver says so
        self._parked = asyncio.Event()  # the cycle waits for a deadline past the horizon
        self._moved = asyncio.Event()  # the driver moved the horizon
        self._order = itertools.count()
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []

    def now(self) -> float:
        return self._plc.time_s

    async def sleep_until(self, deadline: float) -> None:
        """The cycle's wait: park while ``deadline`` is past the horizon, then step there."""
        while deadline > self._horizon + _EPS_S:
            self._parked.set()
            self._moved.clear()
            await self._moved.wait()
        self.step_to(deadline)
        await asyncio.sleep(0)  # whatever the step woke (a backoff) runs before the cycle

    async def sleep(self, seconds: float) -> None:
        """A wait that moves no time: returns once time has passed ``now() + seconds``."""
        woken = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (self.now() + seconds, next(self._order), woken))
        await woken

    def step_to(self, t: float) -> None:
        """Step the soft-PLC to its first tick at or after ``t`` (not back), waking every
        ``sleep`` that is then due."""
        plc = self._plc
        ticks = math.ceil(t / plc.config.step_s - 1e-6) - plc.ticks
        if ticks > 0:
            plc.step(ticks * plc.config.step_s)
        sleepers = self._sleepers
        while sleepers and sleepers[0][0] <= self.now() + _EPS_S:
            _due, _order, woken = heapq.heappop(sleepers)
            if not woken.done():  # a cancelled sleep
                woken.set_result(None)

    async def run_to(self, t: float) -> None:
        """Let the cycle run every deadline up to ``t``; returns once it waits for a later
        one. The cycle must be running (``VirtualRig`` watches for its end)."""
        self._horizon = t
        self._parked.clear()
        self._moved.set()
        await self._parked.wait()
