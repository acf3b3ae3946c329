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

asyncio wakes a sleeper on a 1 ms grid (epoll's resolution), so the real clock sleeps until
just before a deadline and spins the last ``SPIN_S`` on the monotonic clock; the cycle runs
in a process of its own (``gateway.control.cycle_process``), so the spin costs nobody else
a cycle.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol

SPIN_S = 0.0015  # the last stretch before a deadline is spun, not slept


class Clock(Protocol):
    """Monotonic seconds, and the two ways the cycle and the link wait for later ones."""

    def now(self) -> float:
        """Seconds on a clock that never goes back (its origin means nothing)."""

    async def sleep_until(self, deadline: float) -> None:
        """Return as soon after ``deadline`` (a ``now()`` value) as the clock can."""

    async def sleep(self, seconds: float) -> None:
        """Return once at least ``seconds`` have passed."""


class MonotonicClock:
    """Wall time: ``time.monotonic``, asyncio's sleep, and a spin for the last stretch."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, deadline: float) -> None:
        remaining = deadline - time.monotonic()
        if remaining > SPIN_S:
            await asyncio.sleep(remaining - SPIN_S)
        while time.monotonic() < deadline:
            pass

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)


MONOTONIC = MonotonicClock()
