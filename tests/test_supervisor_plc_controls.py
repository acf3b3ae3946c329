"""The PLC-side controls, cycle by cycle without I/O: reset from the PLC, anti-sway bypass,
speed reference and positioning. The bench integrates the planned speed into the trolley
position (an ideal drive), so positioning is checked against where the trolley ends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.control.supervisor import RESET_PULSE_S
from tests.supervisor_bench import DT, SupervisorBench
from tests.test_supervisor import PROFILE

V_MAX = PROFILE.crane.v_max
A_MAX = PROFILE.crane.a_max


class Bench(SupervisorBench):
    """The lab rig's supervisor; the trolley follows the planned speed exactly."""

    def __init__(self, **overrides: object) -> None:
        super().__init__(PROFILE, follow=True, **overrides)

    @property
    def status(self):
        return self.sup.status


def test_a_rising_edge_of_the_plc_reset_resets_like_rest_and_needs_a_fresh_press() -> None:
    bench = Bench()
    bench.run(2.0, forward=True)
    bench.run(0.1, drive_fault=True)
    bench.run(0.5, drive_fault=False)
    assert bench.status.fault is FaultCode.DRIVE_FAULT
    out = bench.run(0.1, fault_reset_request=True)
    assert out.fault_reset and bench.status.state is GatewayState.IDLE
    assert not bench.run(RESET_PULSE_S).fault_reset  # request held: one edge, one pulse
    bench = Bench(fault_reset_request=True)  # held since start-up: no edge, nothing reset
    bench.run(0.5, estop_ok=False)
    bench.run(0.5, estop_ok=True)
    assert bench.status.fault is FaultCode.ESTOP
    bench.run(0.1, fault_reset_request=False)
    bench.run(0.1, forward=True, fault_reset_request=True)
    assert bench.status.fault is FaultCode.NONE
    assert bench.run(1.0).planned_speed_mps == 0.0  # forward held through the reset
    bench.run(0.1, forward=False)
    assert bench.run(0.5, forward=True).planned_speed_mps > 0.0


def test_bypass_is_a_plain_a_max_ramp_reported_and_switched_only_at_rest() -> None:
    bench = Bench()
    bench.run(1.0, forward=True)
    out = bench.run(0.5, anti_sway_bypass=True)  # during a move: waits
    assert out.anti_sway_active and not bench.status.bypass and bench.status.method == "erl"
    bench.run(4.0, forward=False)
    out = bench.run(0.1)
    assert bench.status.bypass and not out.anti_sway_active
    assert bench.status.method == "trapezoid"
    start = len(bench.speeds)
    bench.run(3.0, forward=True)
    accel = np.diff(bench.speeds[start:]) / DT
    assert np.max(accel) == pytest.approx(A_MAX, rel=1e-6)  # a ramp at a_max, no pauses
    ramp = bench.speeds[start:]
    assert sum(0 < v < V_MAX - 1e-9 for v in ramp) == math.floor(V_MAX / A_MAX / DT)
    bench.run(0.1, speed_reference=0.5)  # the reference still caps it, as a ramp
    out = bench.run(1.0)
    assert out.planned_speed_mps == pytest.approx(0.5 * V_MAX)
    bench.run(2.0, forward=False, anti_sway_bypass=False)
    bench.run(0.1)
    assert not bench.status.bypass and bench.run(0.02).anti_sway_active


def test_a_speed_reference_change_is_a_shaped_step_and_bad_values_are_refused() -> None:
    bench = Bench(speed_reference=0.5)
    out = bench.run(4.0, forward=True)
    assert out.planned_speed_mps == pytest.approx(0.5 * V_MAX)
    assert bench.status.speed_reference == 0.5
    out = bench.run(0.1, speed_reference=0.0)  # 0 = full speed
    assert bench.status.state is GatewayState.ACCELERATING
    out = bench.run(4.0)
    assert out.planned_speed_mps == pytest.approx(V_MAX) and bench.status.speed_reference == 1.0
    accel = np.diff(bench.speeds) / DT
    assert np.max(np.abs(accel)) <= A_MAX * (1 + 1e-9)
    for bad in (1.5, math.nan, -0.1):
        out = bench.run(0.5, speed_reference=bad)  # moving: reported, the last valid kept
        assert out.fault_code == FaultCode.SPEED_REFERENCE_INVALID
        assert out.planned_speed_mps == pytest.approx(V_MAX)
    bench.run(5.0, forward=False)
    bench.run(0.5, forward=True)
    assert bench.status.direction == 0 and bench.status.refusal is FaultCode.SPEED_REFERENCE_INVALID


@pytest.mark.parametrize("distance", [2.0, 0.3, -0.05])
def test_positioning_ends_on_the_target_at_rest(distance: float) -> None:
    bench = Bench()
    bench.run(0.1, speed_reference=1.0)
    bench.position = start = 1.0
    target = start + distance
    bench.run(0.1, target_position_m=target)
    bench.run(0.1, go_to_target=True)
    assert bench.status.positioning and bench.status.target_position_m == target
    bench.run(30.0)
    assert bench.status.state is GatewayState.IDLE and not bench.status.positioning
    assert bench.position == pytest.approx(target, abs=0.005)
    peak = max(abs(v) for v in bench.speeds)
    if abs(distance) < 1.0:  # too short to cruise: a lower peak, accel meets decel
        assert peak < 0.9 * V_MAX
    else:
        assert peak == pytest.approx(V_MAX)


def test_releasing_go_to_target_stops_with_the_shaped_profile_and_bad_targets_are_refused() -> None:
    bench = Bench(target_position_m=3.5, go_to_target=True)
    bench.run(2.0)
    assert bench.status.state is GatewayState.IDLE  # held since start-up: no edge
    bench.run(0.1, go_to_target=False)
    bench.run(2.0, go_to_target=True)
    bench.run(0.02, go_to_target=False)
    assert bench.status.state is GatewayState.STOPPING and not bench.status.positioning
    bench.run(5.0)
    assert bench.status.state is GatewayState.IDLE and bench.position < 3.0
    for bad in (4.2, -0.3, math.nan):
        bench.run(0.1, target_position_m=bad)
        out = bench.run(0.5, go_to_target=True)
        assert out.fault_code == FaultCode.TARGET_OUT_OF_TRAVEL and bench.status.direction == 0
        assert "travel" in bench.status.refusal_text
        bench.run(0.1, go_to_target=False)
