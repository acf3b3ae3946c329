"""Hardware-in-the-loop: a drive 20 % faster than commanded, over Modbus loopback.

The gateway service and a `crane-sim` process on the lab-rig profile; mid-cruise the
soft-PLC's drive is given a speed gain of 1.2 (``drive_speed_gain``), and the gateway must
latch OVERSPEED (30) within 0.5 s of wall-clock time plus what the host measurably stalled
meanwhile, with its outputs stopped, and move again after the drive is healed and reset.
Every case of the comparison runs cycle by cycle in virtual time: tests/test_drive_watch.py.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig, clear_start_up_fault
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.hil_support import describe, fault, idle, press_until_cruising, recover, state
from tests.host_faults import rerun_after_host_stalls
from tests.sim_support import wait_until

pytestmark = [pytest.mark.hil]

BOUND_S = 0.5  # the issue's


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[DemoRig]:
    with DemoRig("modbus", tmp_path) as rig:
        yield rig


@pytest.fixture
def rows(pytestconfig: pytest.Config) -> list[Row]:
    return pytestconfig.stash.setdefault(ROWS_KEY, [])


def stalls_s(rig: DemoRig, seq: int, since_sim_s: float) -> float:
    """The longest stall either process measured since the mark: the verdict's delay."""
    samples = rig.service.telemetry.since(seq, limit=1_000_000)
    gateway = max((s.output_delay_ms / 1e3 for s in samples), default=0.0)
    sim = max((lag / 1e3 for t, lag in rig.sim.state()["stalls"] if t >= since_sim_s), default=0.0)
    return max(gateway, sim)


@rerun_after_host_stalls
def test_a_drive_20_percent_fast_latches_overspeed_over_modbus(
    rig: DemoRig, rows: list[Row]
) -> None:
    wait_until(lambda: rig.service.snapshot().link.state == "connected", 15, "link up")
    clear_start_up_fault(rig.service)
    press_until_cruising(rig)
    time.sleep(1.0)
    seq = rig.service.telemetry.next_seq()
    start = time.monotonic()  # before the request: its round trip counts against the gateway
    injected = rig.sim.operate("drive_speed_gain", gain=1.2)["time_s"]
    wait_until(lambda: fault(rig) is not FaultCode.NONE, 3, "a fault")
    after_s = time.monotonic() - start
    observed = fault(rig)
    bound_s = BOUND_S + stalls_s(rig, seq, injected)
    wait_until(lambda: not rig.sim.state()["outputs"]["run"], 1, "run off at the PLC")
    outputs = rig.sim.state()["outputs"]
    safe = outputs["frequency_setpoint_hz"] == 0.0 and outputs["fault_code"] == observed
    rig.sim.operate("drive_speed_gain", gain=1.0)
    recover(rig)
    press_until_cruising(rig)
    recovered = fault(rig) is FaultCode.NONE and state(rig) is GatewayState.CRUISING
    rig.sim.operate("release_forward")
    wait_until(lambda: idle(rig), 10, "at rest again")
    rows.append(
        Row("drive 20 % faster than commanded, mid-cruise", "modbus", "30 OVERSPEED",
            f"{int(observed)} {observed.name}", after_s * 1000, bound_s * 1000, safe, recovered)
    )  # fmt: skip
    assert observed is FaultCode.OVERSPEED, describe(rig)
    assert after_s <= bound_s, describe(rig)
    assert safe and recovered, describe(rig)
