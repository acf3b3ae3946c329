"""The cycle's schedule: deadlines from the start, an overrun runs the current slot late.

A PlcLink here is an in-memory PLC (the protocols are tested against real servers
elsewhere); what is under test is the scheduling, which needs a read that can be made
slow on purpose.
"""

from __future__ import annotations

import asyncio
import itertools
import threading
from pathlib import Path
from types import SimpleNamespace

from gateway.control.cycle import ControlLoop
from gateway.control.metrics import CycleMetrics
from gateway.control.supervisor import Supervisor
from gateway.control.telemetry import TelemetryBuffer
from gateway.plc.link import PlcLink
from gateway.plc.signal_names import Value
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import load_profile
from tests.image_support import as_map, inputs
from tests.tiers import WALL_CLOCK

pytestmark = [WALL_CLOCK]

PROFILE = load_profile(Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml")


class InMemoryPlc(PlcLink):
    def __init__(self, slow_reads: dict[int, float]) -> None:
        super().__init__(PROFILE.control, "in memory")
        self.slow_reads = slow_reads  # read number -> extra seconds
        self.reads = 0
        self.writes: list[SimpleNamespace] = []  # as the map names them

    async def _connect(self) -> None:
        return None

    async def _disconnect(self) -> None:
        return None

    async def _read_inputs(self) -> PlcInputs:
        self.reads += 1
        await asyncio.sleep(self.slow_reads.get(self.reads, 0.0))
        return inputs(**self.signals())

    def signals(self) -> dict[str, Value]:
        """What the PLC reports on this read, by map names: a healthy crane at rest."""
        healthy = dict(estop_ok=True, drive_ready=True, remote_enable=True, rope_length_m=1.0)
        return healthy | {"plc_heartbeat": self.reads}

    async def _write_outputs(self, outputs: PlcOutputs) -> None:
        self.writes.append(as_map(outputs))

    async def read_sensors(self) -> PlantSensors | None:
        return None


def run_cycles(link: InMemoryPlc, seconds: float) -> ControlLoop:
    loop = ControlLoop(
        link, Supervisor(PROFILE), threading.Lock(), 0.02, TelemetryBuffer(), CycleMetrics()
    )
    stop = threading.Event()

    async def connected_run() -> None:
        await link.start()
        while not link.connected:  # noqa: ASYNC110 - the link offers no event to await
            await asyncio.sleep(0.001)
        threading.Timer(seconds, stop.set).start()
        await loop.run(stop)
        await link.close()

    asyncio.run(connected_run())
    return loop


def test_an_overrun_runs_the_slot_it_ran_into_at_once() -> None:
    link = InMemoryPlc({10: 0.025})  # the 10th read takes 25 ms: 5 ms into the next slot
    loop = run_cycles(link, 0.6)
    assert loop.late_cycles >= 1
    samples = loop.telemetry.latest(100)
    assert max(s.lateness_ms for s in samples) >= 4.0  # measured, not hidden
    slow = next(i for i, s in enumerate(samples) if s.seq == 9)  # the 10th cycle
    assert samples[slow + 1].t - samples[slow].t < 0.035  # ran at once, not a slot later


def test_a_long_stall_skips_the_slots_wholly_past_without_a_burst() -> None:
    link = InMemoryPlc({10: 0.075})  # 75 ms: two slots wholly past
    loop = run_cycles(link, 0.6)
    assert loop.missed_slots >= 2
    times = [s.t for s in loop.telemetry.latest(100)]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert max(gaps) > 0.06  # the stall
    # no burst: after the stalled cycle, at most the slot it ran into (at once, late) and
    # the next slot on schedule fall within one cycle time
    stalled = times[gaps.index(max(gaps)) + 1]
    assert sum(stalled < t <= stalled + 0.02 for t in times) <= 2


def test_stop_writes_safe_outputs_once() -> None:
    link = InMemoryPlc({})
    run_cycles(link, 0.1)
    final = link.writes[-1]
    assert not final.run and final.frequency_setpoint_hz == 0.0 and final.state == 5
