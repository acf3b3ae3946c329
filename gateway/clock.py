"""The clock the control cycle and the PLC link keep time by: real, or a test's virtual one.

Both read time and wait through a ``Clock`` rather than ``time`` and ``asyncio`` directly,
so a test can run them in virtual time (``sim_plant.plant_clock.PlantClock``: every wait
returns at once, with the soft-PLC stepped to the time waited for) and check the cycle's
logic cycle by cycle without waiting for wall time. Production passes nothing and gets
``MONOTONIC``.

Two waits, because they ask for different things: the cycle waits for a deadline of its
schedule (``sleep_until``, to the microsecond), a reconnecting link waits for a backoff to
pass (``sleep``, any later wake-up will do). A virtual clock moves time at the cycle's
deadlines and lets a backoff wait for that.

asyncio wakes a sleeper on a 1 ms grid (epoll's resolution), so the real clock waits for a
deadline on a timer fd (``gateway.deadline_timer``), which the kernel fires to the
microsecond, rather than spinning the last stretch (4.8 % of a core per crane at 20 ms:
`bench/deadline_wait.py`).
"""

from __future__ import annotations

import asyncio
import time
import weakref
from typing import Protocol

from gateway.deadline_timer import DeadlineTimer


class Clock(Protocol):
    """Monotonic seconds, and the two ways the cycle and the link wait for later ones."""

    def now(self) -> float:
        """Seconds on a clock that never goes back (its origin means nothing)."""

    async def sleep_until(self, deadline: float) -> None:
        """Return as soon after ``deadline`` (a ``now()`` value) as the clock can."""

    async def sleep(self, seconds: float) -> None:
        """Return once at least ``seconds`` have passed."""


class MonotonicClock:
    """Wall time: ``time.monotonic``, a timer fd per waiter for deadlines, asyncio's sleep
    for backoffs."""

    def __init__(self) -> None:
        # idle timers per loop: one for the cycle, more only while waits overlap
        self._idle: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, list[DeadlineTimer]]
        self._idle = weakref.WeakKeyDictionary()

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, deadline: float) -> None:
        loop = asyncio.get_running_loop()
        idle = self._idle.setdefault(loop, [])
        timer = idle.pop() if idle else DeadlineTimer(loop)
        try:
            await timer.wait(deadline)
        finally:
            idle.append(timer)

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)


MONOTONIC = MonotonicClock()
