"""What waiting for the cycle's deadlines costs: the timer fd against the spin it replaced.

    python bench/deadline_wait.py [--cycles 500] [--cycle-ms 20]

Each method in a process of its own with the cycle's real-time settings (pinned to the
last core, SCHED_FIFO where permitted), on an event loop, doing nothing but waiting for
deadlines start + k * cycle: the CPU it takes (its thread's CPU time over the wall time)
and how late it wakes (p50 / p99 / max). The baseline in the same run is the method the
cycle used before (``sleep_until_by_spin``: asyncio's sleep to 1.5 ms short, then a spin
on the clock). Target (issue 20: at most 3 % of a core per added crane, lateness p99 at
most 2 ms): the timer fd under 2 % with p99 under 1 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import time
from collections.abc import Awaitable, Callable
from multiprocessing.connection import Connection

import numpy as np

from gateway.clock import MONOTONIC
from gateway.control.realtime import RealtimeConfig, pin, prioritise

SPIN_S = 0.0015  # the stretch the old wait spun


async def sleep_until_by_spin(deadline: float) -> None:
    remaining = deadline - time.monotonic()
    if remaining > SPIN_S:
        await asyncio.sleep(remaining - SPIN_S)
    while time.monotonic() < deadline:
        pass


METHODS: dict[str, Callable[[float], Awaitable[None]]] = {
    "baseline: sleep + 1.5 ms spin": sleep_until_by_spin,
    "timer fd (gateway.clock)": MONOTONIC.sleep_until,
}


async def _waits(method: str, cycles: int, cycle_s: float) -> tuple[list[float], float]:
    wait = METHODS[method]
    lateness = []
    start, cpu = time.monotonic(), time.thread_time()
    for k in range(1, cycles + 1):
        deadline = start + k * cycle_s
        await wait(deadline)
        lateness.append((time.monotonic() - deadline) * 1e3)
    return lateness, (time.thread_time() - cpu) / (time.monotonic() - start) * 100


def _run(conn: Connection, method: str, cycles: int, cycle_s: float) -> None:
    config = RealtimeConfig()
    granted = f"{pin(config.cpu)}, {prioritise(config.fifo_priority)}"
    lateness, cpu = asyncio.run(_waits(method, cycles, cycle_s))
    conn.send((granted, lateness, cpu))


def measure(method: str, cycles: int, cycle_s: float) -> tuple[str, np.ndarray, float]:
    context = multiprocessing.get_context("spawn")
    receiver, sender = context.Pipe(duplex=False)
    process = context.Process(target=_run, args=(sender, method, cycles, cycle_s))
    process.start()
    sender.close()
    granted, lateness, cpu = receiver.recv()
    process.join(10)
    return granted, np.array(lateness), cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=500)
    parser.add_argument("--cycle-ms", type=float, default=20.0)
    args = parser.parse_args()
    cycle_s = args.cycle_ms / 1e3
    print(f"{args.cycles} waits of {args.cycle_ms:g} ms per row, each method twice, alternating")
    print(f"{'method':<32} {'cpu %':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}")
    granted = ""
    for _ in range(2):
        for method in METHODS:
            granted, lateness, cpu = measure(method, args.cycles, cycle_s)
            p50, p99 = np.percentile(lateness, [50, 99])
            print(f"{method:<32} {cpu:>6.2f} {p50:>8.3f} {p99:>8.3f} {lateness.max():>8.3f}")
    print(f"({granted})")


if __name__ == "__main__":
    main()
