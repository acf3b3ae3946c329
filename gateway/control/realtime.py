"""Real-time hygiene for the cycle process, each step optional and reported, never fatal.

What a general-purpose OS allows a 20 ms loop to ask for, measured on this project's 2-core
host (bench/cycle.py): pinned to one core at SCHED_FIFO a bare sleep+spin loop woke at
most 2.6 ms late over 30 s while other work loaded the machine; at normal priority the
same loop woke up to 100 ms late and missed 10 slots. So the cycle process

- pins itself to one core (the last allowed one: the first cores are where the OS and
  most single-threaded work land), so its caches and timers stay put;
- asks for SCHED_FIFO at a modest priority, above every normal process and below the
  kernel's own real-time threads (interrupt threads run at 50 on PREEMPT_RT). Containers
  usually lack CAP_SYS_NICE: that is reported as "not permitted" and the cycle runs at
  normal priority. The kernel's real-time throttling (95 % of a period by default) keeps a
  runaway cycle from taking the core whole;
- freezes the garbage collector's view of everything that exists once it has started
  (``gc.freeze``): a full collection then never walks the libraries, profile and tables.

Both scheduling calls act on the calling thread on Linux; threads started afterwards
inherit them, so they run first thing in the process.
"""

from __future__ import annotations

import contextlib
import errno
import gc
import os
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class RealtimeConfig(BaseModel):
    """What the cycle process asks of the OS; None / False leaves that step out."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cpu: int | Literal["last"] | None = Field(
        default="last", description="pin the cycle to this CPU ('last': the last allowed one)"
    )
    fifo_priority: int | None = Field(
        default=20, ge=1, le=49, description="SCHED_FIFO priority (None: normal scheduling)"
    )
    gc_freeze: bool = Field(default=True, description="gc.freeze() once started")
    phase: float | None = Field(
        default=None,
        ge=0.0,
        lt=1.0,
        description="where in its period the cycle runs, as a fraction of it, on the host's "
        "monotonic clock (None: where the process started). A site staggers its cranes so "
        "that their cycles, pinned to the same core at the same priority, do not queue",
    )


class RealtimeReport(BaseModel):
    """What the cycle process got, one phrase per step (logged, and in /api/v1/state)."""

    model_config = ConfigDict(frozen=True)

    affinity: str = Field(description="e.g. 'cpu 1', 'off', 'failed: ...'")
    scheduler: str = Field(description="e.g. 'SCHED_FIFO 20', 'not permitted', 'off'")
    gc: str = Field(description="e.g. 'frozen (41230 objects)', 'off'")

    def line(self) -> str:
        return f"affinity {self.affinity}; scheduler {self.scheduler}; gc {self.gc}"

    @property
    def refused(self) -> bool:
        """Whether the OS refused a step that was asked for (left out by config is not)."""
        return any(
            value.startswith(("not permitted", "not available", "failed:"))
            for value in (self.affinity, self.scheduler, self.gc)
        )


def _failure(error: OSError) -> str:
    if error.errno in (errno.EPERM, errno.EACCES):
        return "not permitted"
    return f"failed: {error.strerror or error}"


def pin(cpu: int | Literal["last"] | None) -> str:
    """Pin the calling thread (and threads it starts later) to one CPU."""
    if cpu is None:
        return "off"
    if not hasattr(os, "sched_setaffinity"):
        return "not available"
    try:
        allowed = os.sched_getaffinity(0)
        chosen = max(allowed) if cpu == "last" else cpu
        os.sched_setaffinity(0, {chosen})
    except OSError as error:
        return _failure(error)
    return f"cpu {chosen} of {len(allowed)}"


def prioritise(priority: int | None) -> str:
    """SCHED_FIFO at ``priority`` for the calling thread (and threads it starts later)."""
    if priority is None:
        return "off"
    if not hasattr(os, "sched_setscheduler"):
        return "not available"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as error:
        return _failure(error)
    return f"SCHED_FIFO {priority}"


def freeze_heap(enabled: bool) -> str:
    """Move every object that exists now out of the collector's reach."""
    if not enabled:
        return "off"
    gc.freeze()
    return f"frozen ({gc.get_freeze_count()} objects)"


def step_aside() -> None:
    """For a worker the cycle process spawns (the transition planner): it inherits the
    cycle's CPU and SCHED_FIFO priority, and a solve at that priority on that CPU would
    take the CPU from the cycle it serves. Normal scheduling, niced, and the CPUs the cycle
    is not pinned to (all of them where it is pinned to none or to every one)."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(OSError):
        os.nice(10)
    if hasattr(os, "sched_setaffinity"):
        everything = set(range(os.cpu_count() or 1))
        others = everything - os.sched_getaffinity(0)
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, others or everything)
