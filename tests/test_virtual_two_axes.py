"""The two-axis lab rig in virtual time: bridge and trolley through each transport's map.

The soft-PLC simulates one plane per axis; the gateway's cycle shapes each axis on its own
plane's table. Swing is measured by the simulator's recording in each plane, never by the
gateway: the bridge alone, the trolley alone and a diagonal move with both at once must each
leave at most CALM_DEG in every plane, and a fault on one axis must stop both.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.demo.swing_report import TransitionSwing
from gateway.plc.signal_names import AxisName
from sim_plant.virtual_rig import VirtualRig
from tests.hil_support import plane_swing_deg
from tests.virtual_support import (
    TRANSPORTS,
    assert_calm,
    fault,
    idle,
    lab_rig,
    press_until_cruising,
    recorded_rig,
    recording,
    swings,
)

CRUISE_S = 2.0
SETTLE_S = 5.0


@pytest.fixture(params=TRANSPORTS)
def transport(request: pytest.FixtureRequest) -> str:
    return str(request.param)


async def move(
    rig: VirtualRig, axes: tuple[AxisName, ...]
) -> dict[AxisName, list[TransitionSwing]]:
    """Press the axes' forward buttons together, cruise, release, settle; the transitions
    each plane recorded."""
    started = await press_until_cruising(rig, *axes)
    await rig.run_for(CRUISE_S)
    for axis in axes:
        rig.release("forward", axis)
    await rig.run_until(lambda: idle(rig), 15, "at rest")
    await rig.run_for(SETTLE_S)
    return {axis: swings(rig, started, SETTLE_S, axis) for axis in axes}


def check_calm(rig: VirtualRig, moved: dict[AxisName, list[TransitionSwing]]) -> None:
    for axis, rows in moved.items():
        assert [r.kind for r in rows] == ["accelerate", "decelerate"], (axis, rows)
        assert_calm(rig, rows, axis)


@pytest.mark.parametrize(("axis", "other"), [("bridge", "trolley"), ("trolley", "bridge")])
async def test_one_axis_alone_is_calm_and_leaves_the_other_plane_as_it_was(
    transport: str, axis: AxisName, other: AxisName, tmp_path: Path
) -> None:
    async with recorded_rig(lab_rig(transport, two_axes=True), tmp_path) as rig:
        assert rig.profile.axis_names == ("trolley", "bridge")
        since = rig.time_s
        check_calm(rig, await move(rig, (axis,)))
        # The planes are decoupled: the other one stays at rest, as it was.
        rows = recording(rig)
        after = float(plane_swing_deg(rows, other)[rows["t_s"] >= since].max())
        assert after <= 1e-4, after
        assert rig.inputs(other).speed_mps == 0.0


async def test_a_diagonal_move_is_calm_in_both_planes(transport: str, tmp_path: Path) -> None:
    async with recorded_rig(lab_rig(transport, two_axes=True), tmp_path) as rig:
        check_calm(rig, await move(rig, ("trolley", "bridge")))


async def test_a_fault_on_the_bridge_stops_both_axes(transport: str) -> None:
    async with VirtualRig(lab_rig(transport, two_axes=True)) as rig:
        await press_until_cruising(rig, "trolley", "bridge")
        rig.axis_command("drive_fault", "bridge")
        await rig.run_until(lambda: fault(rig) is FaultCode.DRIVE_FAULT, 1, "drive fault")
        status = rig.status
        assert status.fault_axis == "bridge" and "(bridge)" in status.fault_text
        assert {a.state for a in status.axes.values()} == {GatewayState.FAULT}
        await rig.run_until(lambda: rig.inputs("trolley").speed_mps == 0.0, 5, "trolley stopped")
        await rig.run_until(lambda: rig.inputs("bridge").speed_mps == 0.0, 5, "bridge stopped")
        assert rig.outputs("bridge").fault_code == FaultCode.DRIVE_FAULT
        assert rig.outputs("trolley").fault_code == 0, "the trolley's own code stays 0"
        assert not rig.outputs("trolley").run and not rig.outputs("bridge").run
