"""The clocks the cycle keeps time by: the real one never wakes early, the soft-PLC's one
moves only with the plant and only as far as its driver allows."""

from __future__ import annotations

import asyncio
import ctypes
import gc
import os
import time

import pytest

from gateway.clock import MONOTONIC
from gateway.deadline_timer import DeadlineTimer, _Itimerspec, _libc
from sim_plant.plant_clock import PlantClock
from sim_plant.softplc import SoftPlc
from tests.sim_support import lab_rig


async def test_the_real_clock_wakes_at_the_deadline_never_before() -> None:
    """The timer fd wakes within tens of microseconds on an idle host; a loaded one adds
    preemption, so only 'never early' and a generous bound are asserted."""
    for _ in range(10):
        deadline = MONOTONIC.now() + 0.005
        await MONOTONIC.sleep_until(deadline)
        woke = time.monotonic()
        assert deadline <= woke < deadline + 0.1
    start = MONOTONIC.now()
    await MONOTONIC.sleep(0.01)
    assert MONOTONIC.now() - start >= 0.01


async def test_overlapping_waits_each_wake_at_their_own_deadline() -> None:
    """Two tasks of one loop waiting at once (each its own timer), and a wait cancelled
    before its deadline, whose timer must not wake the next waiter early."""
    start = MONOTONIC.now()
    cancelled = asyncio.create_task(MONOTONIC.sleep_until(start + 0.020))
    await asyncio.sleep(0)  # it arms its timer and waits; cancelled before it could fire
    cancelled.cancel()
    woke: dict[str, float] = {}

    async def wait(name: str, after_s: float) -> None:
        await MONOTONIC.sleep_until(start + after_s)
        woke[name] = MONOTONIC.now() - start

    await asyncio.gather(wait("long", 0.060), wait("short", 0.040))
    assert 0.040 <= woke["short"] < woke["long"] and woke["long"] >= 0.060
    assert cancelled.cancelled()


async def test_the_plant_clock_steps_the_soft_plc_to_each_deadline() -> None:
    plc = SoftPlc(lab_rig())
    clock = PlantClock(plc)
    woken: list[float] = []

    async def cycle() -> None:
        for slot in range(1, 100):
            await clock.sleep_until(slot * 0.0205)  # not on the 1 ms tick grid
            woken.append(clock.now())

    async def backoff() -> None:
        await clock.sleep(0.05)
        woken.append(-clock.now())  # negative: told apart from the cycle's

    task = asyncio.gather(cycle(), backoff())
    await asyncio.sleep(0)  # both start at 0 s: the cycle parks, the backoff is due at 0.05 s
    await clock.run_to(0.1)  # parks at the first deadline past 0.1 s
    # the first tick at or after each deadline; the backoff, due at 0.05 s, runs at the
    # deadline that passed it, before the cycle does
    assert woken == pytest.approx([0.021, 0.041, -0.062, 0.062, 0.082])
    assert plc.ticks == 82  # the plant stepped with the deadlines, not beyond
    for _ in range(3):
        await asyncio.sleep(0)
    assert plc.ticks == 82  # nothing moves while the driver waits
    await clock.run_to(0.15)
    assert woken[-3:] == pytest.approx([0.103, 0.123, 0.144]) and plc.ticks == 144
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)


def test_a_finished_loop_takes_its_timer_fd_with_it() -> None:
    """Each asyncio.run has a loop of its own; its timer fd must not outlive it (a test
    suite runs thousands of loops, a process that leaks an fd each runs out)."""

    async def wait_once() -> None:
        await MONOTONIC.sleep_until(MONOTONIC.now() + 0.001)

    asyncio.run(wait_once())
    gc.collect()
    before = len(os.listdir("/proc/self/fd"))
    for _ in range(20):
        asyncio.run(wait_once())
    gc.collect()
    assert len(os.listdir("/proc/self/fd")) <= before


def _armed(timer: DeadlineTimer) -> bool:
    """Whether the timer fd has an expiry pending (timerfd_gettime: time left, or zero)."""
    left = _Itimerspec()
    assert _libc.timerfd_gettime(timer._fd, ctypes.byref(left)) == 0
    return (left.it_value.tv_sec, left.it_value.tv_nsec) != (0, 0)


async def test_a_timer_is_left_disarmed_after_it_fired_and_after_a_cancelled_wait() -> None:
    """A wait that ended either way leaves nothing armed to wake the loop later: the
    kernel disarms a fired one-shot timer, the wait disarms one it was cancelled from."""
    timer = DeadlineTimer(asyncio.get_running_loop())
    await timer.wait(time.monotonic() + 0.002)
    assert not _armed(timer)
    waiting = asyncio.create_task(timer.wait(time.monotonic() + 10.0))
    await asyncio.sleep(0)  # armed and waiting
    assert _armed(timer)
    waiting.cancel()
    with pytest.raises(asyncio.CancelledError):
        await waiting
    assert not _armed(timer)
