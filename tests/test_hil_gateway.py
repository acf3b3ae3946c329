"""Hardware-in-the-loop: the gateway against the soft-PLC over real loopback sockets.

The soft-PLC runs in its own process (`crane-sim`), the gateway's cycle in the process its
service starts from here; swing is measured by the simulator (its recording), never by the
gateway.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoPlan, DemoRig, play
from tests.hil_support import (
    calm_bound,
    fault,
    idle,
    measure_recorded,
    press_until_cruising,
    recover,
    state,
    wait_until,
)
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]


@pytest.fixture(scope="module", params=["modbus", "opcua"])
def rig(request, tmp_path_factory) -> Iterator[DemoRig]:
    workdir: Path = tmp_path_factory.mktemp(f"hil-{request.param}")
    with DemoRig(request.param, workdir) as rig:
        yield rig


@pytest.fixture(autouse=True)
def back_to_rest(rig: DemoRig) -> Iterator[None]:
    """Whatever a test left behind (a fault, a held button), the next one starts at rest."""
    yield
    running = rig.service.snapshot().process.running
    if running and rig.sim.process and rig.sim.process.poll() is None:
        recover(rig)


@rerun_after_host_stalls
def test_erl_cycle_is_calm(rig: DemoRig) -> None:
    plan = DemoPlan(methods=("erl",), cruise_s=2.0, settle_s=5.0)
    seq = rig.service.telemetry.next_seq()
    rows = measure_recorded(rig, play(plan, rig.sim, rig.service), plan.settle_s)
    bound, why = calm_bound(rig, seq, rows)
    assert [r.kind for r in rows] == ["accelerate", "decelerate"]
    for row in rows:
        assert row.residual_dmp_deg <= bound, (why, row)
        assert row.window_s >= 1.5  # the cruise (2 s) or the settling time after the stop


@rerun_after_host_stalls
def test_release_during_acceleration_ends_calm(rig: DemoRig) -> None:
    wait_until(lambda: idle(rig), 15, "gateway idle")
    started = rig.sim.state()["time_s"]
    seq = rig.service.telemetry.next_seq()
    rig.sim.operate("press_forward")
    time.sleep(0.8)
    rig.sim.operate("release_forward")
    time.sleep(0.3)
    wait_until(lambda: idle(rig), 10, "at rest")
    time.sleep(4.0)
    rows = [r for r in measure_recorded(rig, [(started, "erl")], 4.0) if r.start_s >= started]
    assert rows, "no transition recorded"
    bound, why = calm_bound(rig, seq, rows)
    assert rows[-1].residual_dmp_deg <= bound, (why, rows[-1])


@rerun_after_host_stalls
def test_no_shaping_leaves_the_large_swing(rig: DemoRig) -> None:
    """After the calm tests: the model has no damping, so this swing stays for the rest."""
    plan = DemoPlan(methods=("none",), cruise_s=2.0, settle_s=3.0)
    rows = measure_recorded(rig, play(plan, rig.sim, rig.service), plan.settle_s)
    assert rows[-1].kind == "decelerate" and rows[-1].residual_dmp_deg > 1.0, rows[-1]
    rig.service.update_profile({"shaping": {"method": "erl"}})


def test_killed_simulator_faults_within_three_cycles_and_needs_reset_and_press(rig) -> None:
    press_until_cruising(rig)
    seq = rig.service.telemetry.next_seq()
    rig.sim.kill()
    # In the telemetry, not the status: the status comes first, the cycle's sample at its end.
    wait_until(
        lambda: any(s.fault_code == FaultCode.LINK_LOST for s in rig.service.telemetry.since(seq)),
        2,
        "link loss reported",
    )
    samples = rig.service.telemetry.since(seq)
    first_fault = next(s for s in samples if s.fault_code == FaultCode.LINK_LOST)
    healthy = [s for s in samples if s.seq < first_fault.seq and s.trolley_speed_mps is not None]
    last_answer = healthy[-1].seq if healthy else seq
    assert first_fault.seq - last_answer <= 3
    assert first_fault.setpoint_mps == 0.0

    rig.sim.start()  # the PLC comes back on the same port
    wait_until(lambda: rig.service.snapshot().link.state == "connected", 30, "reconnect")
    assert rig.service.snapshot().link.reconnects >= 1
    rig.sim.operate("press_forward")
    time.sleep(0.5)
    assert state(rig) is GatewayState.FAULT  # no motion after a reconnect without a reset
    assert rig.sim.state()["inputs"]["trolley_speed_mps"] == 0.0
    rig.service.request_reset()
    wait_until(lambda: idle(rig), 10, "idle after reset")
    time.sleep(0.3)
    assert rig.sim.state()["inputs"]["trolley_speed_mps"] == 0.0  # button still held: no start
    rig.sim.operate("release_forward")
    time.sleep(0.1)  # a real release: the gateway must see it (it samples every 20 ms)
    press_until_cruising(rig)
    rig.sim.operate("release_forward")
    wait_until(lambda: idle(rig), 10, "at rest")


def test_estop_mid_move_faults_and_the_drive_stops(rig: DemoRig) -> None:
    press_until_cruising(rig)
    rig.sim.operate("estop")
    wait_until(lambda: fault(rig) is FaultCode.ESTOP, 1, "e-stop fault")
    wait_until(lambda: rig.sim.state()["inputs"]["trolley_speed_mps"] == 0.0, 2, "drive stop")
    rig.sim.operate("estop_release")
    time.sleep(0.2)
    assert state(rig) is GatewayState.FAULT  # latched until reset
    recover(rig)


def test_drive_fault_mid_move_faults(rig: DemoRig) -> None:
    if rig.protocol != "modbus":
        pytest.skip("drive fault handling is transport-independent; covered over Modbus")
    press_until_cruising(rig)
    rig.sim.operate("drive_fault")
    wait_until(lambda: fault(rig) is FaultCode.DRIVE_FAULT, 1, "drive fault")
    assert rig.service.snapshot().supervisor.setpoint_mps == 0.0
    recover(rig)


@rerun_after_host_stalls
def test_both_buttons_stop_with_the_profile(rig: DemoRig) -> None:
    if rig.protocol != "modbus":
        pytest.skip("button logic is transport-independent; covered over Modbus")
    press_until_cruising(rig)
    rig.sim.operate("press_reverse")
    wait_until(lambda: state(rig) is GatewayState.STOPPING, 1, "stopping")
    wait_until(lambda: idle(rig), 10, "at rest")
    recover(rig)


def test_killed_gateway_is_stopped_by_the_plc_watchdog(rig: DemoRig) -> None:
    """Last: it stops the rig's gateway. The PLC sees the heartbeat freeze mid-move."""
    press_until_cruising(rig)
    rig.service.stop()  # nothing left to recover: back_to_rest sees no cycle running
    # The 200 ms + ramp timing is checked tick-exact in tests/test_sim_plc.py; here, over
    # real sockets and processes, that the trip happens and stops the trolley.
    wait_until(lambda: rig.sim.state()["watchdog_tripped"], 3, "watchdog trip")
    wait_until(lambda: rig.sim.state()["inputs"]["trolley_speed_mps"] == 0.0, 5, "stopped")
    time.sleep(0.3)
    assert rig.sim.state()["watchdog_tripped"]  # latched until the fault-reset bit
