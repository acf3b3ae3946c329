"""The gateway's cycle against the soft-PLC in virtual time: moves, stops and faults.

The cycle, the supervisor and the soft-PLC run cycle by cycle on the soft-PLC's clock,
through the memory link and each transport's map (`sim_plant.virtual_rig`); swing is
measured by the simulator (its recording), never by the gateway. What sockets and wall
time add (reconnects over TCP, a real watchdog race) is left to tests/test_hil_gateway.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.codes import FaultCode, GatewayState
from sim_plant.virtual_rig import VirtualRig
from tests.virtual_support import (
    TRANSPORTS,
    assert_calm,
    fault,
    idle,
    lab_rig,
    press_until_cruising,
    recorded_rig,
    recover,
    state,
    swings,
)

CRUISE_S = 2.0
SETTLE_S = 5.0


@pytest.fixture(params=TRANSPORTS)
def transport(request: pytest.FixtureRequest) -> str:
    return str(request.param)


async def move(rig: VirtualRig, cruise_s: float = CRUISE_S) -> float:
    """Press, cruise, release, come to rest and settle; the time of the press."""
    pressed = await press_until_cruising(rig)
    await rig.run_for(cruise_s)
    rig.release("forward")
    await rig.run_until(lambda: idle(rig), 10, "at rest")
    await rig.run_for(SETTLE_S)
    return pressed


async def test_erl_cycle_is_calm(transport: str, tmp_path: Path) -> None:
    async with recorded_rig(lab_rig(transport), tmp_path) as rig:
        rows = swings(rig, await move(rig), SETTLE_S)
        assert [r.kind for r in rows] == ["accelerate", "decelerate"]
        assert_calm(rig, rows)
        for row in rows:
            assert row.window_s >= 1.5  # the cruise (2 s) or the settling time after the stop


async def test_release_during_acceleration_ends_calm(transport: str, tmp_path: Path) -> None:
    async with recorded_rig(lab_rig(transport), tmp_path) as rig:
        started = rig.time_s
        rig.press("forward")
        await rig.run_for(0.8)
        assert state(rig) is GatewayState.ACCELERATING
        rig.release("forward")
        await rig.run_until(lambda: idle(rig), 10, "at rest")
        await rig.run_for(4.0)
        rows = swings(rig, started, 4.0)
        assert rows, "no transition recorded"
        assert_calm(rig, rows[-1:])


async def test_no_shaping_leaves_the_large_swing(transport: str, tmp_path: Path) -> None:
    profile = lab_rig(transport)
    unshaped = profile.model_copy(
        update={"shaping": profile.shaping.model_copy(update={"method": "none"})}
    )
    async with recorded_rig(unshaped, tmp_path) as rig:
        rows = swings(rig, await move(rig), 3.0)
        assert rows[-1].kind == "decelerate" and rows[-1].residual_dmp_deg > 1.0, rows[-1]


async def test_a_lost_link_faults_within_three_cycles_and_needs_reset_and_press(
    transport: str,
) -> None:
    async with VirtualRig(lab_rig(transport)) as rig:
        await press_until_cruising(rig)
        seq = rig.telemetry.next_seq()
        rig.link.unplug()
        await rig.run_until(lambda: fault(rig) is FaultCode.LINK_LOST, 0.2, "link loss")
        samples = rig.telemetry.since(seq)
        first_fault = next(s for s in samples if s.fault_code == FaultCode.LINK_LOST)
        # a cycle with inputs to act on reports the rope length it read
        healthy = [s for s in samples if s.seq < first_fault.seq and s.rope_length_m is not None]
        last_answer = healthy[-1].seq if healthy else seq
        assert first_fault.seq - last_answer <= 3
        assert first_fault.setpoint_mps == 0.0

        await rig.run_for(0.5)  # the PLC's watchdog trips meanwhile: the drive stops
        rig.link.plug()
        await rig.run_until(lambda: rig.link.connected, 5, "reconnect")
        assert rig.link.counters.reconnects >= 1
        await rig.run_until(lambda: rig.inputs().speed_mps == 0.0, 5, "the drive stopped")
        await rig.run_for(0.5)  # forward still held: no motion without a reset
        assert state(rig) is GatewayState.FAULT
        assert rig.inputs().speed_mps == 0.0
        rig.request_reset()
        await rig.run_until(lambda: idle(rig), 10, "idle after reset")
        await rig.run_for(0.3)
        assert rig.inputs().speed_mps == 0.0  # button still held: no start
        assert idle(rig)
        rig.release("forward")
        await press_until_cruising(rig)


async def test_estop_mid_move_faults_and_the_drive_stops(transport: str) -> None:
    async with VirtualRig(lab_rig(transport)) as rig:
        await press_until_cruising(rig)
        rig.operate("estop")
        await rig.run_until(lambda: fault(rig) is FaultCode.ESTOP, 1, "e-stop fault")
        await rig.run_until(lambda: rig.inputs().speed_mps == 0.0, 2, "drive stop")
        rig.operate("estop_release")
        await rig.run_for(0.2)
        assert state(rig) is GatewayState.FAULT  # latched until reset
        await recover(rig)


async def test_drive_fault_mid_move_faults() -> None:
    async with VirtualRig(lab_rig("modbus")) as rig:
        await press_until_cruising(rig)
        rig.operate("drive_fault")
        await rig.run_until(lambda: fault(rig) is FaultCode.DRIVE_FAULT, 1, "drive fault")
        assert rig.status.setpoint_mps == 0.0
        await recover(rig)


async def test_both_buttons_stop_with_the_profile() -> None:
    async with VirtualRig(lab_rig("modbus")) as rig:
        await press_until_cruising(rig)
        rig.press("reverse")
        await rig.run_until(lambda: state(rig) is GatewayState.STOPPING, 1, "stopping")
        await rig.run_until(lambda: idle(rig), 10, "at rest")
        await recover(rig)


async def test_a_killed_gateway_is_stopped_by_the_plc_watchdog() -> None:
    """The cycle stops mid-move without a last write: the PLC sees the heartbeat freeze."""
    async with VirtualRig(lab_rig("modbus")) as rig:
        await press_until_cruising(rig)
        rig.freeze_gateway()
        await rig.run_for(0.15)
        assert not rig.state().watchdog_tripped  # 200 ms without a heartbeat change
        await rig.run_for(0.1)
        assert rig.state().watchdog_tripped
        assert rig.inputs().speed_mps > 0.0  # stopping on the drive's ramp, not at once
        await rig.run_for(5.0)
        assert rig.inputs().speed_mps == 0.0
        assert rig.state().watchdog_tripped  # latched until the fault-reset bit
