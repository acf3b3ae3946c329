"""Hardware-in-the-loop on the two-axis lab rig: bridge and trolley over real loopback sockets.

The soft-PLC (`crane-sim`, its own process) simulates one plane per axis; the gateway's
cycle shapes each axis on its own plane's table. Swing is measured by the simulator's
recording in each plane, never by the gateway: a diagonal move with both axes at once must
leave at most CALM_DEG in each plane. One run per transport, over the wire and in wall-clock
time; each axis alone (the other plane left as it was) and a fault on one axis stopping
both are tested in virtual time: tests/test_virtual_two_axes.py.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.codes import GatewayState
from gateway.demo.runner import DemoRig
from gateway.demo.swing_report import TransitionSwing
from gateway.plc.signal_names import AxisName
from tests.hil_support import (
    calm_bound,
    describe,
    measure_recorded,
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


@rerun_after_host_stalls
def test_a_diagonal_move_is_calm_in_both_planes(rig: DemoRig) -> None:
    seq = rig.service.telemetry.next_seq()
    swings = move(rig, ("trolley", "bridge"))
    assert_calm(rig, seq, swings)
