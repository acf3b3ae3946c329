"""A wake-up at a deadline to the microsecond, on the event loop: a Linux timer fd.

asyncio's own sleep wakes on epoll's 1 ms grid (CPython 3.11 rounds the timeout up to
whole milliseconds), so a cycle that slept to its deadline woke up to a millisecond late;
before this timer it slept to 1.5 ms short and spun the rest on the clock, which cost
7.5 % of a core per crane at a 20 ms cycle doing nothing. A timer fd armed at the deadline
(absolute, on CLOCK_MONOTONIC, the clock ``time.monotonic`` reads) becomes readable when
the kernel's high-resolution timer fires, and epoll wakes for a readable fd at once, so
the loop waits for it as for any socket and costs nothing while it waits.

Measured on this project's 2-core VM, a bare 20 ms loop pinned at SCHED_FIFO 20, 300
cycles each: the spin took 4.8 % of a core and woke 0.001 / 0.004 ms late (p50 / p99);
the timer fd 1.2-1.3 % and 0.23 / 0.34-0.48 ms (the vCPU's wake-up from idle, which the
spin never let it enter). That lateness is well inside the cycle's 1 ms target, and the
3.5 % of a core it saves is per crane.

``os.timerfd_create`` arrives with Python 3.13; on 3.11 the three libc calls are made
through ctypes (glibc and musl export them). The fd stays registered with its loop for
the loop's life: arming it again is one system call a cycle.
"""

from __future__ import annotations

import asyncio
import ctypes
import os
import weakref

_CLOCK_MONOTONIC = 1
_TFD_TIMER_ABSTIME = 1
_libc = ctypes.CDLL(None, use_errno=True)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _checked(result: int, call: str) -> int:
    if result < 0:
        error = ctypes.get_errno()
        raise OSError(error, f"{call}: {os.strerror(error)}")
    return result


_DISARMED_REF = ctypes.byref(_Itimerspec())  # all zero: timerfd_settime disarms


class DeadlineTimer:
    """One timer fd on one loop, for one waiter at a time (``MonotonicClock`` keeps a
    pool per loop, so concurrent waiters each get their own)."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        flags = os.O_NONBLOCK | os.O_CLOEXEC  # TFD_NONBLOCK, TFD_CLOEXEC
        self._fd = _checked(_libc.timerfd_create(_CLOCK_MONOTONIC, flags), "timerfd_create")
        self._waiter: asyncio.Future[None] | None = None
        # armed again each cycle: one structure, filled in, not three built per wait
        self._spec = _Itimerspec()
        self._spec_ref = ctypes.byref(self._spec)
        loop.add_reader(self._fd, self._fired)
        # The fd lives as long as its loop; no reference back to the loop, so that a pool
        # keyed weakly by loops (``MonotonicClock``) lets a finished one go.
        weakref.finalize(loop, os.close, self._fd)

    async def wait(self, deadline: float) -> None:
        """Return once ``time.monotonic()`` has reached ``deadline``."""
        seconds = int(deadline // 1)
        at = self._spec.it_value
        at.tv_sec = seconds
        at.tv_nsec = min(int((deadline - seconds) * 1e9) + 1, 999_999_999)  # never early
        self._waiter = asyncio.get_running_loop().create_future()
        _checked(
            _libc.timerfd_settime(self._fd, _TFD_TIMER_ABSTIME, self._spec_ref, None),
            "timerfd_settime",
        )
        try:
            await self._waiter
        except BaseException:
            # cancelled before it fired: disarm, so a stale expiry wakes nobody later (a
            # timer that fired is disarmed already: it has no interval)
            _libc.timerfd_settime(self._fd, 0, _DISARMED_REF, None)
            raise
        finally:
            self._waiter = None

    def _fired(self) -> None:
        try:
            os.read(self._fd, 8)  # the expiry count; reading clears readability
        except BlockingIOError:
            return
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)
