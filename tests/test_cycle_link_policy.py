"""The cycle's link policy: by time, failed writes like failed reads, safe outputs at once.

The PLC is in memory (the protocols and the fault matrix run against real servers
elsewhere); what is under test is what the cycle does with failures, in real time. Where a
verdict depends on how long an outage lasted, the outage is measured (the PLC records when
each read arrived), so a host that stalls the cycle cannot make a test flaky.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import threading
import time
from types import SimpleNamespace

import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.control.cycle import ControlLoop
from gateway.control.metrics import CycleMetrics
from gateway.control.supervisor import Supervisor
from gateway.control.telemetry import TelemetryBuffer
from gateway.plc.link import LinkError
from gateway.plc.signal_names import Value
from gateway.plc.signals import PlcInputs, PlcOutputs
from tests.image_support import as_map
from tests.test_cycle_schedule import PROFILE, InMemoryPlc
from tests.tiers import WALL_CLOCK

pytestmark = [WALL_CLOCK]

LOSS_S = PROFILE.control.link_loss_s
PRESS_AT = 5  # the read from which forward is held (released before: a fresh press)


class FailingPlc(InMemoryPlc):
    """Holds forward from read PRESS_AT on; fails the reads and writes it is told to."""

    def __init__(
        self,
        failing_reads: range = range(0),
        failing_writes: range = range(0),
        max_setpoint_hz: float = float("inf"),
    ) -> None:
        super().__init__({})
        self.failing_reads = failing_reads
        self.failing_writes = failing_writes
        self.max_setpoint_hz = max_setpoint_hz
        self.good_reads: list[float] = []  # when each successful read arrived
        self.write_attempts = 0

    async def _read_inputs(self) -> PlcInputs:
        inputs = await super()._read_inputs()
        if self.reads in self.failing_reads:
            raise LinkError("no answer (test)")
        self.good_reads.append(time.monotonic())
        return inputs

    def signals(self) -> dict[str, Value]:
        return super().signals() | {"forward": self.reads >= PRESS_AT}

    async def _write_outputs(self, outputs: PlcOutputs) -> None:
        setpoint_hz = as_map(outputs).frequency_setpoint_hz
        if setpoint_hz > self.max_setpoint_hz:
            raise ValueError(f"'frequency_setpoint_hz': {setpoint_hz} too big")
        self.write_attempts += 1
        if self.write_attempts in self.failing_writes:
            raise LinkError("exception answer (test)")
        await super()._write_outputs(outputs)

    def longest_outage_s(self) -> float:
        return max(b - a for a, b in itertools.pairwise(self.good_reads))


def run(plc: FailingPlc, seconds: float) -> ControlLoop:
    loop = ControlLoop(
        plc, Supervisor(PROFILE), threading.Lock(), 0.02, TelemetryBuffer(), CycleMetrics()
    )
    stop = threading.Event()

    async def connected_run() -> None:
        await plc.start()
        while not plc.connected:  # noqa: ASYNC110 - the link offers no event to await
            await asyncio.sleep(0.001)
        threading.Timer(seconds, stop.set).start()
        await loop.run(stop)
        await plc.close()

    asyncio.run(connected_run())
    return loop


def first_with(loop: ControlLoop, code: FaultCode) -> int:
    samples = loop.telemetry.latest(1000)
    return next(i for i, s in enumerate(samples) if s.fault_code == code)


def assert_safe(outputs: SimpleNamespace, code: FaultCode) -> None:
    assert not outputs.run and outputs.frequency_setpoint_hz == 0.0
    assert outputs.state == GatewayState.FAULT and outputs.fault_code == code


def test_a_short_read_outage_keeps_the_move_on_schedule() -> None:
    plc = FailingPlc(failing_reads=range(20, 23))  # three reads, 60 ms, well inside 100 ms
    loop = run(plc, 0.8)
    samples = loop.telemetry.latest(1000)
    if plc.longest_outage_s() > LOSS_S:  # the host stalled the cycle: a real outage then
        assert samples[-1].fault_code == FaultCode.LINK_LOST
        return
    assert all(s.fault_code == 0 for s in samples)
    moving = [s for s in samples if s.state == GatewayState.ACCELERATING]
    speeds = [s.setpoint_mps for s in moving]
    assert len(moving) > 20 and speeds == sorted(speeds)  # accelerating right through it
    assert all(w.run for w in plc.writes[PRESS_AT + 1 : -1])  # the last: the final stop


def test_reads_failing_on_a_live_connection_latch_link_lost_and_write_the_safe_outputs() -> None:
    plc = FailingPlc(failing_reads=range(20, 10_000))
    loop = run(plc, 0.8)
    samples = loop.telemetry.latest(1000)
    lost = first_with(loop, FaultCode.LINK_LOST)
    failed_since = plc.good_reads[-1]
    latched_at = loop.started_at + samples[lost].t
    # Within link_loss_s of the last good read, give or take the cycle that noticed it and
    # any cycle the host started late meanwhile (measured).
    late_s = sum(s.lateness_ms for s in samples[lost - 8 : lost + 1]) / 1e3
    assert LOSS_S < latched_at - failed_since <= LOSS_S + 0.02 + late_s + 0.005
    # The cycle that latched it wrote the safe outputs, and every cycle since (writes work).
    first_safe = next(i for i, w in enumerate(plc.writes) if w.fault_code == FaultCode.LINK_LOST)
    assert plc.writes[first_safe - 1].run  # the move was on until then
    for written in plc.writes[first_safe:]:
        assert_safe(written, FaultCode.LINK_LOST)
    assert len(plc.writes) - first_safe >= len(samples) - lost - 1


def test_writes_failing_count_like_reads() -> None:
    plc = FailingPlc(failing_writes=range(20, 10_000))
    loop = run(plc, 0.6)
    samples = loop.telemetry.latest(1000)
    assert samples[-1].fault_code == FaultCode.LINK_LOST and samples[-1].setpoint_mps == 0.0
    assert len(plc.good_reads) == plc.reads  # every read got through all along


def test_outputs_that_do_not_fit_are_an_internal_fault_logged_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    plc = FailingPlc(max_setpoint_hz=10.0)  # the acceleration passes 10 Hz after ~0.4 s
    with caplog.at_level(logging.INFO, logger="gateway.control.cycle"):
        loop = run(plc, 1.5)
    samples = loop.telemetry.latest(1000)
    internal = first_with(loop, FaultCode.INTERNAL)
    assert samples[internal - 1].state == GatewayState.ACCELERATING
    # The cycle whose outputs did not fit sent the safe ones instead, with its heartbeat.
    assert plc.writes[-1].fault_code == FaultCode.INTERNAL
    before, latched = plc.writes[internal - 1], plc.writes[internal]
    assert before.run and latched.heartbeat == before.heartbeat + 1
    assert_safe(latched, FaultCode.INTERNAL)
    encode = [r for r in caplog.records if "do not fit" in r.getMessage()]
    assert len(encode) == 1 and encode[0].exc_info is None
    assert not any(r.exc_info for r in caplog.records)
    assert [r.getMessage() for r in caplog.records if "latched" in r.getMessage()] == [
        "fault 9 latched: gateway internal error"
    ]
