"""The PLC-side controls in virtual time, through each transport's map.

The soft-PLC's pendant (its operator commands) drives the signals as a PLC would: the
gateway's reset from the PLC, a speed-reference change during a move, a positioning move,
a target outside the travel, and a move with the anti-sway bypass.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gateway.codes import FaultCode, GatewayState
from sim_plant.virtual_rig import VirtualRig
from tests.virtual_support import (
    TRANSPORTS,
    assert_calm,
    fault,
    idle,
    lab_rig,
    recorded_rig,
    state,
    swings,
)

SETTLE_S = 4.0
POSITION_TOLERANCE_M = 0.005


@pytest.fixture(params=TRANSPORTS)
def transport(request: pytest.FixtureRequest) -> str:
    return str(request.param)


async def test_a_latched_fault_is_reset_from_the_pendant(transport: str) -> None:
    async with VirtualRig(lab_rig(transport)) as rig:
        rig.operate("drive_fault")
        await rig.run_until(lambda: fault(rig) is FaultCode.DRIVE_FAULT, 1, "drive fault")
        rig.operate("drive_fault_clear")
        await rig.run_for(0.3)
        assert fault(rig) is FaultCode.DRIVE_FAULT  # latched until someone resets
        rig.operate("press_fault_reset")
        await rig.run_until(lambda: idle(rig), 1, "reset from the PLC")
        rig.operate("release_fault_reset")


async def test_a_speed_reference_change_mid_move_is_a_shaped_step(
    transport: str, tmp_path: Path
) -> None:
    """Half speed, then full speed during the move: each change a shaped step of its own."""
    async with recorded_rig(lab_rig(transport), tmp_path) as rig:
        crane = rig.profile.crane
        rig.operate("speed_reference", fraction=0.5)
        await rig.run_for(0.2)
        started = rig.time_s
        rig.press("forward")
        await rig.run_until(lambda: state(rig) is GatewayState.CRUISING, 10, "half speed")
        await rig.run_for(1.5)
        assert rig.status.speed_reference == 0.5
        assert rig.inputs().speed_mps == pytest.approx(0.5 * crane.v_max, abs=0.002), str(rig)
        rig.operate("speed_reference", fraction=0.0)  # 0 = full
        await rig.run_until(lambda: state(rig) is GatewayState.ACCELERATING, 1, "the step")
        await rig.run_until(lambda: state(rig) is GatewayState.CRUISING, 10, "full speed")
        await rig.run_for(1.5)
        assert rig.inputs().speed_mps == pytest.approx(crane.v_max, abs=0.002), str(rig)
        rig.release("forward")
        await rig.run_until(lambda: idle(rig), 10, "at rest")
        await rig.run_for(SETTLE_S)
        rows = swings(rig, started, SETTLE_S)
        assert [r.kind for r in rows] == ["accelerate", "accelerate", "decelerate"], rows
        assert_calm(rig, rows)


async def test_a_positioning_move_is_shaped_and_ends_on_the_target(
    transport: str, tmp_path: Path
) -> None:
    async with recorded_rig(lab_rig(transport), tmp_path) as rig:
        target = 0.8  # inside the 0..4 m travel, from 0 m
        rig.axis_command("target", position_m=target)
        await rig.run_for(0.2)
        started = rig.time_s
        rig.press("go_to_target")
        await rig.run_until(lambda: rig.status.positioning, 0.1, "positioning")
        assert rig.status.target_position_m == pytest.approx(target)
        await rig.run_until(lambda: not rig.status.positioning and idle(rig), 20, "positioned")
        await rig.run_for(SETTLE_S)
        rows = swings(rig, started, SETTLE_S)
        assert [r.kind for r in rows] == ["accelerate", "decelerate"], rows
        assert_calm(rig, rows)
        position = rig.inputs().position_m  # the plant's, unquantised
        assert position == pytest.approx(target, abs=POSITION_TOLERANCE_M)
        rig.release("go_to_target")


async def test_a_target_outside_the_travel_is_refused(transport: str) -> None:
    async with VirtualRig(lab_rig(transport)) as rig:
        rig.axis_command("target", position_m=4.5)
        await rig.run_for(0.2)
        rig.press("go_to_target")
        refused = FaultCode.TARGET_OUT_OF_TRAVEL
        await rig.run_until(lambda: rig.status.refusal is refused, 0.1, "refusal 19")
        assert "travel" in rig.status.refusal_text and idle(rig)
        await rig.run_for(0.5)
        assert rig.outputs().fault_code == refused
        assert idle(rig) and rig.inputs().speed_mps == 0.0  # nothing moves


async def test_bypass_is_a_plain_ramp_reported_as_such(transport: str) -> None:
    async with VirtualRig(lab_rig(transport)) as rig:
        crane = rig.profile.crane
        rig.operate("bypass_on")
        await rig.run_until(lambda: rig.status.bypass, 0.1, "bypass in effect")
        assert not rig.outputs().anti_sway_active and rig.status.method == "trapezoid"
        seq = rig.telemetry.next_seq()
        rig.press("forward")
        await rig.run_until(lambda: state(rig) is GatewayState.CRUISING, 5, "cruising")
        rig.release("forward")
        await rig.run_until(lambda: idle(rig), 5, "at rest after the bypass move")
        samples = rig.telemetry.since(seq, limit=10_000)
        t = np.array([s.t for s in samples])
        v = np.array([s.setpoint_mps for s in samples])
        ramp = (v > 0.01) & (v < crane.v_max - 0.01)
        slope = np.diff(v)[ramp[:-1]] / np.diff(t)[ramp[:-1]]
        assert np.median(np.abs(slope)) == pytest.approx(crane.a_max, rel=0.05)
        assert all(s.bypass for s in samples)
