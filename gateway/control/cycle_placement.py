"""Where a site's cycles run: which core each is pinned to, and when in its period.

Every cycle runs at the same SCHED_FIFO priority, and at one priority a cycle that is due
waits for the one running to block or finish. Measured with 20 idle cranes on this 2-core
host (`bench/site_cost.py`): all pinned to the last core, their work took 84 % of it and
queued into each other, lateness p99 20 ms and a quarter of the slots missed. So the
cranes are dealt over the allowed cores, the last first (the first is where the OS and
most single-threaded work land, so it gets a crane only when the last has one), and the
cycles sharing a core are spread over the period: the j-th of n on a core runs j/n of a
period into it, on the host's one monotonic clock (``RealtimeConfig.phase``).
"""

from __future__ import annotations

import os

from gateway.control.realtime import RealtimeConfig


def allowed_cpus() -> list[int]:
    """The cores this process may run on, the last first."""
    if not hasattr(os, "sched_getaffinity"):
        return []
    return sorted(os.sched_getaffinity(0), reverse=True)


def cycle_placements(count: int, cpus: list[int]) -> list[RealtimeConfig]:
    """The realtime asks of ``count`` cycles dealt over ``cpus`` (in that order); with no
    cpus known, each keeps the default core and only the phases are spread."""
    if not cpus:
        return [RealtimeConfig(phase=k / count) for k in range(count)]
    per_cpu = [len(range(c, count, len(cpus))) for c in range(len(cpus))]
    return [
        RealtimeConfig(cpu=cpus[k % len(cpus)], phase=(k // len(cpus)) / per_cpu[k % len(cpus)])
        for k in range(count)
    ]
