"""A request that holds the API process's interpreter leaves the cycle's timing untouched.

A test-only route parses a 10 MB JSON body in the gateway's (this) process: json.loads
is C code that never lets go of the GIL, so the parse time is how long it was held,
300-800 ms here (a thread of this process that wakes every millisecond waited as long).
That is how a 10 MB body once stalled the crane while the cycle was a thread of this
process: had the cycle shared the interpreter, it would have started that late, every
slot in between missed. The cycle, in its own process, is measured from its telemetry
over an idle window and over the hogs right after, against crane-sim.

What bounds it, measured on this 2-core VM: its host preempts the vCPUs, so even a
SCHED_FIFO thread wakes 5-10 ms late about twice a second (tests/host_stalls.py), and
such a stall can make a cycle late or, rarely, overrun its slot, hog or no hog. The
probe runs alongside, and a cycle is excused only where it saw a CPU stall at the same
moment, or where crane-sim itself ran behind then (its own lag episodes, from its state):
a PLC that answers late makes a cycle that started on time overrun, whoever holds this
process's interpreter, and on a loaded 2-core host crane-sim waits for a core too.
Otherwise, during the hogs: no slot missed, no overrun, and no cycle more than
LATENESS_MARGIN_MS later than the idle window's worst undisturbed cycle (measured: under
0.1 ms more at SCHED_FIFO; up to 4 ms more at normal priority, when the hog shares the
cycle's core now and then).

A cycle held up by the parses would be late by about as long as a parse held the
interpreter, every parse. A disturbance shorter than half the shortest hold, where neither
probe saw a stall (the cycle process waited for a core the suite's other workers held: 40
ms seen once in a full run), cannot be the hold, so the test runs again then
(``HostStall``, at most ``ATTEMPTS`` in all, fresh fixtures); any other failure fails it.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from fastapi import Request

from gateway.api.app import create_app
from gateway.control.telemetry import Sample
from gateway.demo.runner import DemoRig, at_rest, clear_start_up_fault, wait_for
from gateway.service import GatewayService
from tests.host_faults import ATTEMPTS, HostStall
from tests.host_stalls import HostStallProbe

pytestmark = [pytest.mark.hil]

BODY = ("[" + ",".join(["0"] * 5_000_000) + "]").encode()  # 10 MB
HOGS = 6
IDLE_S = 3.0
HELD_AT_LEAST_S = 0.1  # each parse must hold the interpreter this long, or nothing is shown
LATENESS_MARGIN_MS = 5.0


@dataclass(frozen=True)
class Cycle:
    """One cycle of a window, from its slot (start minus lateness) to the next cycle."""

    sample: Sample
    start: float  # time.monotonic() of its slot
    end: float  # time.monotonic() the next cycle ran
    skipped_after: bool  # a slot passed without a cycle before the next one

    def overran(self, cycle_s: float) -> bool:
        return self.sample.output_delay_ms > cycle_s * 1e3 or self.skipped_after


@dataclass(frozen=True)
class Window:
    cycles: list[Cycle]
    missed_slots: int
    late_cycles: int


async def measure(service: GatewayService, during: asyncio.Future[None] | None) -> Window:
    """The cycles run until ``during`` is done (or for IDLE_S), with the counters' change."""
    before = service.snapshot()  # pumps the ring: next_seq is up to date
    seq = service.telemetry.next_seq()
    if during is None:
        await asyncio.sleep(IDLE_S)
    else:
        await during
    after = service.snapshot()
    samples = service.telemetry.since(seq, 100_000)
    assert [s.seq for s in samples] == list(range(seq, seq + len(samples)))
    cycle_s = after.cycle.cycle_s
    cycles = [
        Cycle(
            sample,
            service.epoch + sample.t - sample.lateness_ms / 1e3,
            service.epoch + following.t,
            following.t - sample.t > 1.5 * cycle_s,
        )
        for sample, following in itertools.pairwise(samples)
    ]
    return Window(
        cycles,
        after.cycle.missed_slots - before.cycle.missed_slots,
        after.cycle.late_cycles - before.cycle.late_cycles,
    )


def simulator_lags(rig: DemoRig) -> list[tuple[float, float]]:
    """crane-sim's lag episodes as (start, end) on this process's monotonic clock. Its state
    stamps each with the simulated time it caught up at and its peak lag; the simulated
    clock keeps pace with the wall (it catches up after a lag), so one reading of both
    anchors it."""
    asked = time.monotonic()
    state = rig.sim.state()
    offset = (asked + time.monotonic()) / 2 - state["time_s"]
    return [(t + offset - lag_ms / 1e3, t + offset) for t, lag_ms in state["stalls"]]


@pytest.fixture
async def gateway(
    tmp_path: Path,
) -> AsyncIterator[tuple[GatewayService, httpx.AsyncClient, DemoRig]]:
    with DemoRig("modbus", tmp_path) as rig:
        wait_for(lambda: at_rest(rig.service), 20, "the gateway connected and at rest")
        clear_start_up_fault(rig.service)
        app = create_app(rig.service, None, tmp_path)

        @app.put("/test/hog")
        async def hog(request: Request) -> dict[str, float]:
            body = await request.body()
            started = time.perf_counter()
            json.loads(body)
            return {"parse_s": time.perf_counter() - started}

        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://gateway") as client:
            yield rig.service, client, rig


@pytest.mark.flaky(reruns=ATTEMPTS - 1, only_rerun=[HostStall.__name__])
async def test_a_request_holding_the_api_interpreter_leaves_the_cycle_untouched(
    gateway: tuple[GatewayService, httpx.AsyncClient, DemoRig],
) -> None:
    service, client, rig = gateway
    cycle_s = service.snapshot().cycle.cycle_s
    parses: list[float] = []

    async def hogs() -> None:
        for _ in range(HOGS):
            parses.append((await client.put("/test/hog", content=BODY)).json()["parse_s"])

    with HostStallProbe() as probe:
        idle = await measure(service, None)
        during = await measure(service, asyncio.ensure_future(hogs()))

    held = f"interpreter held {[round(p * 1e3) for p in parses]} ms by the parses"
    assert min(parses) >= HELD_AT_LEAST_S, held

    lags = simulator_lags(rig)

    def simulator_lagged(cycle: Cycle) -> bool:
        return any(start <= cycle.end and end >= cycle.start - cycle_s for start, end in lags)

    def disturbed(cycle: Cycle) -> bool:
        return bool(probe.during(cycle.start - cycle_s, cycle.end)) or simulator_lagged(cycle)

    quiet = [c.sample.lateness_ms for c in idle.cycles if not disturbed(c)]
    bound_ms = max(quiet) + LATENESS_MARGIN_MS
    anomalies = [c for c in during.cycles if c.sample.lateness_ms > bound_ms or c.overran(cycle_s)]
    unexplained = [c for c in anomalies if not disturbed(c)]
    lateness = sorted(c.sample.lateness_ms for c in during.cycles)
    worst_stall = max((s.end - s.start for s in probe.stalls), default=0.0)
    measured = (
        f"{held}; idle: worst undisturbed cycle {max(quiet):.3f} ms late; during "
        f"{len(lateness)} cycles: worst {lateness[-1]:.3f} ms, missed {during.missed_slots}, "
        f"overran {during.late_cycles}; {len(anomalies) - len(unexplained)} beyond "
        f"{bound_ms:.2f} ms or overrun with a host stall at the moment; host stalls seen "
        f"{len(probe.stalls)}, worst {worst_stall * 1e3:.1f} ms; crane-sim lag episodes "
        f"{len(lags)}"
    )
    if unexplained:
        why = f"{measured}; unexplained: {[c.sample for c in unexplained]}"
        shortest_hold_ms = min(parses) * 1e3
        worst_ms = max(max(c.sample.lateness_ms, c.sample.output_delay_ms) for c in unexplained)
        if worst_ms < shortest_hold_ms / 2:
            raise HostStall(f"disturbed {worst_ms:.0f} ms, not the parses' hold: {why}")
        raise AssertionError(why)
    # the counters agree: a slot missed or an overrun shows as an (excused) anomaly above
    assert during.missed_slots + during.late_cycles <= 2 * len(anomalies), measured
