"""Process faults in virtual time: a stalled cycle, and a cycle whose API process died.

The cycle against the soft-PLC on one simulated clock (``sim_plant.virtual_rig``): a stall
is the cycle frozen while the plant and the PLC run on (``freeze_gateway``) and then let
go from the wait it was in (``thaw_gateway``), as SIGSTOP and SIGCONT do to its process;
the API's death is what the cycle process's command thread does when its pipe closes
(``lose_api``). Swing is measured in the soft-PLC's plant. What the real processes do
(the signals, the pipe, the host's report) is tests/test_hil_process_faults.py's.
"""

from __future__ import annotations

import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.control import supervisor as supervisor_module
from sim_plant.virtual_rig import VirtualRig
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.virtual_support import (
    TRANSPORTS,
    fault,
    idle,
    lab_rig,
    press_until_cruising,
    recover,
    state,
)

SWING_BOUND_DEG = 0.05  # issue 17: what kill -9 of the API may leave on the lab rig
WATCH_S = 4.0  # longer than the lab rig's pendulum periods: the swing's full amplitude


@pytest.fixture(params=TRANSPORTS)
def transport(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture
def rows(pytestconfig: pytest.Config) -> list[Row]:
    return pytestconfig.stash.setdefault(ROWS_KEY, [])


async def swing_left(rig: VirtualRig) -> float:
    """The largest swing in the trolley's plane over WATCH_S from now, in degrees."""
    largest = rig.swing_deg()
    for _ in range(round(WATCH_S / rig.cycle_s)):
        await rig.run_for(rig.cycle_s)
        largest = max(largest, rig.swing_deg())
    return largest


async def stall(rig: VirtualRig, seconds: float) -> None:
    rig.freeze_gateway()
    await rig.run_for(seconds)
    rig.thaw_gateway()


async def test_a_stall_past_the_plc_watchdog_latches_cycle_stalled_before_the_drive_fault(
    transport: str, rows: list[Row]
) -> None:
    async with VirtualRig(lab_rig(transport)) as rig:
        await press_until_cruising(rig)
        stalled_at = rig.time_s
        await stall(rig, 0.3)
        assert rig.state().watchdog_tripped  # the PLC's own stop: the cascade's consequence
        assert rig.inputs().speed_mps > 0.0  # on the drive's ramp
        await rig.run_until(lambda: fault(rig) is not FaultCode.NONE, 0.1, "a fault")
        faulted_at = rig.time_s
        status = rig.status
        assert status.fault is FaultCode.CYCLE_STALLED, status.fault_text
        assert "the PLC's watchdog is 200 ms" in status.fault_text
        written = rig.outputs()
        assert written.fault_code == FaultCode.CYCLE_STALLED
        assert written.state == GatewayState.FAULT and not written.run
        assert written.frequency_setpoint_hz == 0.0
        await rig.run_until(lambda: rig.inputs().speed_mps == 0.0, 5, "the drive at rest")
        assert fault(rig) is FaultCode.CYCLE_STALLED  # the drive fault after it is no cause
        await recover(rig)  # the reset also acknowledges the PLC's trip
        assert not rig.state().watchdog_tripped
        await press_until_cruising(rig)
        rows.append(
            Row(
                case="4: cycle stalled 300 ms mid-move (virtual)",
                transport=transport,
                expected=f"{FaultCode.CYCLE_STALLED.value} CYCLE_STALLED",
                observed=f"{status.fault.value} {status.fault.name}",
                time_to_fault_ms=(faulted_at - stalled_at) * 1e3,
                bound_ms=(0.3 + 2 * rig.cycle_s) * 1e3,
                safe_outputs=not written.run and written.frequency_setpoint_hz == 0.0,
                recovered=True,
            )
        )


async def test_a_stall_shorter_than_the_plc_watchdog_latches_nothing() -> None:
    async with VirtualRig(lab_rig("modbus")) as rig:
        await press_until_cruising(rig)
        await stall(rig, 0.15)
        await rig.run_for(0.5)
        assert not rig.state().watchdog_tripped
        assert fault(rig) is FaultCode.NONE, rig.status.fault_text
        assert state(rig) is GatewayState.CRUISING


async def test_the_api_lost_mid_move_stops_with_the_profile_then_the_cycle_ends(
    transport: str, rows: list[Row]
) -> None:
    async with VirtualRig(lab_rig(transport)) as rig:
        await press_until_cruising(rig)
        await rig.run_for(1.0)
        before = rig.swing_deg()
        lost_at = rig.time_s
        rig.lose_api()
        await rig.run_until(lambda: state(rig) is GatewayState.STOPPING, 0.1, "stopping")
        assert rig.outputs().run  # decelerating on the profile, not run off at 0 Hz
        await rig.run_until(lambda: rig.cycle_ended, 10, "the cycle to end")
        ended_at = rig.time_s
        status = rig.status
        assert status.fault is FaultCode.API_LOST and status.fault_text.endswith("at rest")
        written = rig.outputs()
        assert written.fault_code == FaultCode.API_LOST
        assert written.state == GatewayState.FAULT and not written.run
        # at rest as a release leaves it: the plan ended, the drive's lag runs out on its ramp
        await rig.run_until(lambda: rig.inputs().speed_mps == 0.0, 0.5, "the drive at rest")
        swing = await swing_left(rig)
        assert swing <= SWING_BOUND_DEG, (swing, before)
        rows.append(
            Row(
                case=f"4: API lost mid-move (virtual): shaped stop, swing left {swing:.4f} deg",
                transport=transport,
                expected=f"{FaultCode.API_LOST.value} API_LOST at rest, swing <= 0.05 deg",
                observed=f"{status.fault.value} {status.fault.name}",
                time_to_fault_ms=(ended_at - lost_at) * 1e3,
                bound_ms=None,
                safe_outputs=not written.run and written.frequency_setpoint_hz == 0.0,
                recovered=False,
            )
        )


async def test_a_fault_at_once_leaves_the_load_swinging_where_the_api_loss_does_not(
    rows: list[Row],
) -> None:
    """The baseline: what a bare 0 Hz (any latched fault, and the API's death until now)
    leaves from the same cruise."""
    async with VirtualRig(lab_rig("modbus")) as rig:
        await press_until_cruising(rig)
        await rig.run_for(1.0)
        with rig.lock:
            rig.supervisor.fail_internal("the unshaped stop, for comparison")
        await rig.run_until(lambda: rig.inputs().speed_mps == 0.0, 5, "the drive at rest")
        swing = await swing_left(rig)
        assert swing > 10 * SWING_BOUND_DEG
        rows.append(
            Row(
                case=f"4: baseline, 0 Hz at once mid-move (virtual): swing left {swing:.2f} deg",
                transport="modbus",
                expected="9 INTERNAL (the unshaped stop)",
                observed=f"{fault(rig).value} {fault(rig).name}",
                time_to_fault_ms=None,
                bound_ms=None,
                safe_outputs=not rig.outputs().run,
                recovered=False,
            )
        )


async def test_the_api_lost_at_rest_ends_the_cycle_at_once_and_nothing_starts() -> None:
    async with VirtualRig(lab_rig("modbus")) as rig:
        await rig.run_until(lambda: idle(rig), 5, "idle")
        rig.lose_api()
        rig.press("forward")
        took = await rig.run_until(lambda: rig.cycle_ended, 0.1, "the cycle to end")
        assert took <= 2 * rig.cycle_s
        assert fault(rig) is FaultCode.API_LOST
        assert not rig.outputs().run and rig.outputs().fault_code == FaultCode.API_LOST
        await rig.run_for(1.0)
        assert rig.inputs().speed_mps == 0.0


async def test_a_fault_during_the_stop_after_the_api_loss_stays_the_one_latched() -> None:
    async with VirtualRig(lab_rig("modbus")) as rig:
        await press_until_cruising(rig)
        rig.lose_api()
        await rig.run_until(lambda: state(rig) is GatewayState.STOPPING, 0.1, "stopping")
        rig.operate("estop")
        await rig.run_until(lambda: rig.cycle_ended, 0.2, "the cycle to end")
        assert fault(rig) is FaultCode.ESTOP
        assert rig.outputs().fault_code == FaultCode.ESTOP and not rig.outputs().run


async def test_a_stop_after_the_api_loss_that_overruns_its_plan_is_cut_short(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The bound on the stop: past its planned end plus the margin, setpoint 0 at once.
    A margin below zero makes a stop that is still running count as overrun."""
    monkeypatch.setattr(supervisor_module, "API_LOST_MARGIN_S", -60.0)
    async with VirtualRig(lab_rig("modbus")) as rig:
        await press_until_cruising(rig)
        rig.lose_api()
        await rig.run_until(lambda: rig.cycle_ended, 2 * rig.cycle_s, "the cycle to end")
        assert fault(rig) is FaultCode.API_LOST
        assert rig.status.fault_text.endswith("the planned stop overran: setpoint 0")
        assert not rig.outputs().run and rig.outputs().frequency_setpoint_hz == 0.0
