"""Hardware-in-the-loop: the gateway's processes stalled and killed, against crane-sim.

Real processes, real signals: the cycle process frozen with SIGSTOP for 300 ms mid-move
(the gateway reports CYCLE_STALLED while it is silent, and the cycle, once it runs, latches
CYCLE_STALLED before the drive fault the soft-PLC's watchdog trip shows), and the API
process of a gateway started as its own process killed with SIGKILL mid-move (its cycle
stops the trolley with the anti-sway profile, writes API_LOST and ends; the swing left is
measured in the soft-PLC's recording). The virtual-time cases are in
tests/test_process_faults.py; these are the few that need the processes.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig, demo_profile, point_at
from gateway.demo.simulator import SimulatorProcess
from gateway.demo.swing_report import load_recording
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.hil_support import plane_swing_deg, press_until_cruising, recorded_until, recover
from tests.sim_support import wait_until
from tests.test_cycle_host import process_gone

pytestmark = [pytest.mark.hil]

STALL_S = 0.3  # issue 17: a 300 ms SIGSTOP, longer than the soft-PLC's 200 ms watchdog
SWING_BOUND_DEG = 0.05
WATCH_S = 4.0  # longer than the lab rig's pendulum periods: the swing's full amplitude
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def rows(pytestconfig: pytest.Config) -> list[Row]:
    return pytestconfig.stash.setdefault(ROWS_KEY, [])


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[DemoRig]:
    with DemoRig("modbus", tmp_path) as rig:
        yield rig


def test_a_300_ms_sigstop_of_the_cycle_is_reported_then_latched_as_cycle_stalled(
    rig: DemoRig, rows: list[Row]
) -> None:
    service = rig.service
    press_until_cruising(rig)
    pid = service.snapshot().process.pid
    assert pid is not None
    # The report must come while the stall lasts, its latch after it: the one bound here
    # is the stall itself (what the test did), not how quickly this loaded host answers.
    report_within_s = STALL_S * 0.9
    os.kill(pid, signal.SIGSTOP)
    stopped = time.monotonic()
    try:
        wait_until(
            lambda: service.snapshot().supervisor.fault is FaultCode.CYCLE_STALLED,
            report_within_s,
            "the stall reported while the cycle is silent",
        )
        reported_ms = (time.monotonic() - stopped) * 1e3
        during = service.snapshot()
        assert during.cycle.stalled and during.supervisor.state is GatewayState.FAULT
        time.sleep(max(0.0, STALL_S - (time.monotonic() - stopped)))
    finally:
        os.kill(pid, signal.SIGCONT)
    frozen_s = time.monotonic() - stopped
    wait_until(lambda: not service.snapshot().cycle.stalled, 2, "the cycle running again")
    status = service.snapshot().supervisor
    assert status.fault is FaultCode.CYCLE_STALLED, status.fault_text
    assert status.state is GatewayState.FAULT and "no output for" in status.fault_text
    sim = rig.sim.state()
    assert sim["watchdog_tripped"]  # what the PLC did: a drive fault, had it been latched
    assert not sim["outputs"]["run"]
    wait_until(lambda: rig.sim.state()["inputs"]["trolley_speed_mps"] == 0.0, 5, "at rest")
    assert service.snapshot().process.restarts == 0  # the same process, thawed
    recover(rig)
    rows.append(
        Row(
            case=f"4: SIGSTOP {frozen_s * 1e3:.0f} ms of the cycle process mid-move",
            transport="modbus",
            expected=f"{FaultCode.CYCLE_STALLED.value} CYCLE_STALLED, reported, then latched",
            observed=f"{status.fault.value} {status.fault.name}",
            time_to_fault_ms=reported_ms,
            bound_ms=report_within_s * 1e3,
            safe_outputs=not sim["outputs"]["run"],
            recovered=True,
        )
    )


GATEWAY = """
import sys, time
from gateway.service import GatewayService
if __name__ == "__main__":
    service = GatewayService(sys.argv[1])
    service.start()
    print(service.snapshot().process.pid, flush=True)
    time.sleep(120)
"""


def test_kill_9_of_the_api_process_mid_move_leaves_the_load_calm(
    tmp_path: Path, rows: list[Row]
) -> None:
    profile = demo_profile("modbus", tmp_path, 0)
    record = tmp_path / "recording.csv"
    sim = SimulatorProcess(profile, record, modbus_port=0, log=tmp_path / "crane-sim.log")
    sim.start()
    script = tmp_path / "gateway_main.py"
    script.write_text(GATEWAY, encoding="utf-8")
    gateway: subprocess.Popen[str] | None = None
    try:
        assert sim.modbus_port
        point_at(profile, "modbus", sim.modbus_port)
        gateway = subprocess.Popen(
            [sys.executable, str(script), str(profile)],
            stdout=subprocess.PIPE,
            stderr=(tmp_path / "gateway.log").open("w"),
            text=True,
            cwd=REPO,
        )
        assert gateway.stdout is not None
        cycle_pid = int(gateway.stdout.readline())
        wait_until(lambda: sim.state()["gateway_live"], 10, "the PLC sees the gateway")
        time.sleep(0.3)
        sim.operate("press_forward")
        wait_until(lambda: sim.state()["inputs"]["trolley_speed_mps"] > 0.17, 15, "cruising")
        time.sleep(1.0)
        killed_at = float(sim.state()["time_s"])
        gateway.kill()
        gateway.wait(5)
        wait_until(lambda: process_gone(cycle_pid), 15, "the cycle to stop the crane and end")
        wait_until(lambda: sim.state()["inputs"]["trolley_speed_mps"] == 0.0, 5, "at rest")
        # the last line: the PLC's watchdog trips on the heartbeat the ended cycle left
        wait_until(lambda: sim.state()["watchdog_tripped"], 2, "the PLC's watchdog trip")
        outputs = sim.state()["outputs"]
        assert not outputs["run"] and outputs["frequency_setpoint_hz"] == 0.0
        assert outputs["fault_code"] == FaultCode.API_LOST, outputs
        at_rest = float(sim.state()["time_s"])
        time.sleep(WATCH_S)
        until = float(sim.state()["time_s"])
        wait_until(lambda: recorded_until(record) >= until, 10, "the rows recorded")
        recording = load_recording(record)
        t = recording["t_s"]
        swing = plane_swing_deg(recording, "trolley")
        after = (t >= at_rest) & (t <= until)
        left = float(swing[after].max())
        stop = (t >= killed_at) & (t <= at_rest)
        stop_s = float(t[stop][-1] - t[stop][0])
        gateway_states = set(recording["gateway_state"][stop].astype(int))
        stalls = [lag for when, lag in sim.state()["stalls"] if when >= killed_at]
    finally:
        if gateway is not None:
            gateway.kill()
            gateway.wait(5)
        sim.close()
    assert GatewayState.STOPPING in gateway_states  # the shaped stop, not a bare 0 Hz
    assert left <= SWING_BOUND_DEG, (left, f"soft-PLC stalls {stalls} ms", np.max(swing))
    rows.append(
        Row(
            case=f"4: kill -9 of the API process mid-move: swing left {left:.4f} deg",
            transport="modbus",
            expected=f"{FaultCode.API_LOST.value} API_LOST after a shaped stop, <= 0.05 deg",
            observed=f"{outputs['fault_code']} in the PLC, at rest after {stop_s:.1f} s",
            time_to_fault_ms=stop_s * 1e3,
            bound_ms=None,
            safe_outputs=not outputs["run"] and outputs["frequency_setpoint_hz"] == 0.0,
            recovered=False,
        )
    )
