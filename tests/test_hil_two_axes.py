"""Hardware-in-the-loop on the two-axis lab rig: bridge and trolley over real loopback sockets.

The soft-PLC (`crane-sim`, its own process) simulates one plane per axis; the gateway's
cycle shapes each axis on its own plane's table. Swing is measured by the simulator's
recording in each plane, never by the gateway: the bridge alone, the trolley alone and a
diagonal move with both at once must each leave at most CALM_DEG in every plane, and a
fault on one axis must stop both.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.axes import AxisName
from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig
from gateway.demo.swing_report import TransitionSwing, load_recording
from tests.hil_support import (
    calm_bound,
    describe,
    fault,
    measure_recorded,
    plane_swing_deg,
    recover,
    wait_until,
)
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]

CRUISE_S = 2.0
SETTLE_S = 5.0
BUTTON = {"trolley": "forward", "bridge": "bridge_forward"}


@pytest.fixture(scope="module", params=["modbus", "opcua"])
def rig(request, tmp_path_factory) -> Iterator[DemoRig]:
    workdir: Path = tmp_path_factory.mktemp(f"hil-2axis-{request.param}")
    with DemoRig(request.param, workdir, rig="lab-rig-2axis") as rig:
        assert rig.service.profile.axis_names == ("trolley", "bridge")
        yield rig


@pytest.fixture(autouse=True)
def back_to_rest(rig: DemoRig) -> Iterator[None]:
    yield
    running = rig.service.snapshot().process.running
    if running and rig.sim.process and rig.sim.process.poll() is None:
        for button in BUTTON.values():
            rig.sim.operate(f"release_{button}")
        rig.sim.operate("bridge_drive_fault_clear")
        recover(rig)


def axis_state(rig: DemoRig, axis: AxisName) -> GatewayState:
    return rig.service.snapshot().supervisor.axes[axis].state


def all_idle(rig: DemoRig) -> bool:
    axes = rig.service.snapshot().supervisor.axes
    return bool(axes) and all(a.state is GatewayState.IDLE for a in axes.values())


def move(rig: DemoRig, axes: tuple[AxisName, ...]) -> dict[AxisName, list[TransitionSwing]]:
    """Press the axes' forward buttons together, cruise, release, settle; the transitions
    each plane recorded."""
    wait_until(lambda: all_idle(rig), 30, "gateway idle")
    time.sleep(0.1)  # buttons released for a few cycles first, as an operator's would be
    started = float(rig.sim.state()["time_s"])
    for axis in axes:
        rig.sim.operate(f"press_{BUTTON[axis]}")
    try:
        for axis in axes:
            wait_until(lambda a=axis: axis_state(rig, a) is GatewayState.CRUISING, 15, axis)
    except AssertionError as error:
        raise AssertionError(f"{error} ({describe(rig)})") from None
    time.sleep(CRUISE_S)
    for axis in axes:
        rig.sim.operate(f"release_{BUTTON[axis]}")
    wait_until(lambda: all_idle(rig), 15, "at rest")
    time.sleep(SETTLE_S)
    recording_labels = [(started, "erl")]
    swings: dict[AxisName, list[TransitionSwing]] = {}
    for axis in axes:
        rows = measure_recorded(rig, recording_labels, SETTLE_S, axis)
        swings[axis] = [row for row in rows if row.start_s >= started]
    return swings


def assert_calm(rig: DemoRig, seq: int, swings: dict[AxisName, list[TransitionSwing]]) -> None:
    for axis, rows in swings.items():
        assert [r.kind for r in rows] == ["accelerate", "decelerate"], (axis, rows)
        bound, why = calm_bound(rig, seq, rows, axis)
        for row in rows:
            assert row.residual_dmp_deg <= bound, (axis, why, row)


def untouched(rig: DemoRig, axis: AxisName, since_s: float) -> tuple[float, float]:
    """The largest swing ``axis``'s plane recorded in the 3 s before ``since_s`` and after
    it. An axis that did not move leaves its plane as it was: the planes are decoupled and
    the model has no damping, so what an earlier move left there keeps swinging, unchanged."""
    recording = load_recording(rig.record)
    t, swing = recording["t_s"], plane_swing_deg(recording, axis)
    before = (t >= since_s - 3.0) & (t < since_s)
    return float(swing[before].max()), float(swing[t >= since_s].max())


@pytest.mark.parametrize(("axis", "other"), [("bridge", "trolley"), ("trolley", "bridge")])
@rerun_after_host_stalls
def test_one_axis_alone_is_calm_and_leaves_the_other_plane_as_it_was(
    rig: DemoRig, axis: AxisName, other: AxisName
) -> None:
    seq = rig.service.telemetry.next_seq()
    since = float(rig.sim.state()["time_s"])
    swings = move(rig, (axis,))
    assert_calm(rig, seq, swings)
    before, after = untouched(rig, other, since)
    assert after <= before + 1e-4, (before, after)


@rerun_after_host_stalls
def test_a_diagonal_move_is_calm_in_both_planes(rig: DemoRig) -> None:
    seq = rig.service.telemetry.next_seq()
    swings = move(rig, ("trolley", "bridge"))
    assert_calm(rig, seq, swings)


def test_a_fault_on_the_bridge_stops_both_axes(rig: DemoRig) -> None:
    wait_until(lambda: all_idle(rig), 30, "gateway idle")
    time.sleep(0.1)
    rig.sim.operate("press_forward")
    rig.sim.operate("press_bridge_forward")
    for axis in ("trolley", "bridge"):
        wait_until(lambda a=axis: axis_state(rig, a) is GatewayState.CRUISING, 15, axis)
    rig.sim.operate("bridge_drive_fault")
    wait_until(lambda: fault(rig) is FaultCode.DRIVE_FAULT, 1, "drive fault")
    status = rig.service.snapshot().supervisor
    assert status.fault_axis == "bridge" and "(bridge)" in status.fault_text
    assert {a.state for a in status.axes.values()} == {GatewayState.FAULT}
    inputs = lambda: rig.sim.state()["inputs"]  # noqa: E731
    wait_until(lambda: inputs()["trolley_speed_mps"] == 0.0, 5, "trolley stopped")
    wait_until(lambda: inputs()["bridge_speed_mps"] == 0.0, 5, "bridge stopped")
    telemetry = rig.service.telemetry.latest(5)
    assert all(s.bridge_fault_code == FaultCode.DRIVE_FAULT for s in telemetry[-2:])
    assert all(s.fault_code == 0 for s in telemetry[-2:]), "the trolley's own code stays 0"
