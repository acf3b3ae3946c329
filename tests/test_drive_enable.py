"""A start that waits for the drive's "operation enabled", cycle by cycle, without I/O.

The SINAMICS template's map carries drive_enabled (ZSW1 bit 2): a start sets run with
setpoint 0, the shaped profile's time zero is the first cycle the drive reports it, a
release or stop meanwhile gives the start up, no answer in drive_enable_timeout_s latches
fault 7 and leaving it mid-move fault 8. The lab rig's map does not carry it: no wait.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.profiles import ControlConfig, load_profile
from gateway.shaping.registry import make_shaper
from tests.drive_support import SINAMICS, template_copy
from tests.sim_support import LAB_RIG_MODBUS
from tests.supervisor_bench import DT, SupervisorBench


class Bench(SupervisorBench):
    """A template's supervisor whose drive is not yet enabled."""

    def __init__(self, profile_path: Path) -> None:
        super().__init__(load_profile(profile_path), drive_enabled=False)


@pytest.fixture
def sinamics(tmp_path: Path) -> Bench:
    return Bench(template_copy(SINAMICS, tmp_path, 502))


def test_the_profile_starts_at_the_first_enabled_cycle(sinamics: Bench) -> None:
    bench = sinamics
    out = bench.run(0.3, forward=True)
    assert out.run and out.frequency_setpoint_hz == 0.0 and out.planned_speed_mps == 0.0
    assert bench.sup.status.state is GatewayState.ACCELERATING
    enabled_at = bench.t
    bench.run(1.5, drive_enabled=True)
    crane, tables = bench.profile.crane, {"erl": bench.profile.erl}
    shape = make_shaper("erl", crane, **tables).transition(1.0)
    for t, out in bench.outputs:
        if t >= enabled_at:
            expected = crane.v_max * shape.value(t - enabled_at)
            assert out.planned_speed_mps == pytest.approx(expected, abs=1e-9)
    assert bench.sup.trolley.drive_gate.waited_s == pytest.approx(0.3)


def test_a_release_while_waiting_gives_the_start_up(sinamics: Bench) -> None:
    bench = sinamics
    bench.run(0.2, forward=True)
    out = bench.run(0.04, forward=False)
    assert not out.run and bench.sup.status.state is GatewayState.IDLE
    assert bench.sup.fault is FaultCode.NONE
    bench.run(0.1, drive_enabled=True)  # enabled after the release: nothing moves
    assert bench.outputs[-1][1].planned_speed_mps == 0.0
    out = bench.run(0.1, forward=True)
    assert out.run and out.planned_speed_mps > 0.0  # a new press, the drive still enabled


def test_a_stop_while_waiting_needs_a_fresh_press(sinamics: Bench) -> None:
    bench = sinamics
    bench.run(0.2, forward=True)
    bench.sup.request_stop()
    out = bench.run(0.5)
    assert not out.run and bench.sup.status.state is GatewayState.IDLE
    out = bench.run(0.2, forward=False)
    out = bench.run(0.1, forward=True)
    assert out.run


def test_no_enable_within_the_timeout_latches_fault_7_until_reset(sinamics: Bench) -> None:
    bench = sinamics
    timeout = bench.profile.control.drive_enable_timeout_s
    bench.run(timeout - DT, forward=True)
    assert bench.sup.fault is FaultCode.NONE
    out = bench.run(2 * DT)
    assert bench.sup.fault is FaultCode.DRIVE_ENABLE_TIMEOUT and not out.run
    assert out.fault_code == 7
    bench.run(0.1, forward=False)
    bench.sup.request_reset()
    out = bench.run(0.1)
    assert bench.sup.fault is FaultCode.NONE and out.fault_reset


def test_leaving_operation_enabled_mid_move_latches_fault_8(sinamics: Bench) -> None:
    bench = sinamics
    bench.run(0.1, forward=True)
    bench.run(3.0, drive_enabled=True)
    assert bench.sup.status.state is GatewayState.CRUISING
    out = bench.run(DT, drive_enabled=False)
    assert bench.sup.fault is FaultCode.DRIVE_DISABLED and not out.run


def test_a_map_without_drive_enabled_starts_at_once() -> None:
    bench = Bench(LAB_RIG_MODBUS)  # drive_enabled False in the inputs, but not in the map
    out = bench.run(DT, forward=True)
    assert out.run and not bench.sup.trolley.drive_gate.waiting
    out = bench.run(0.2)
    assert out.planned_speed_mps > 0.0


@pytest.mark.parametrize(
    ("value", "cycle_s", "problem"),
    [(0.05, 0.02, "greater than or equal to 0.1"), (0.3, 0.2, "at least 2 * cycle_s")],
)
def test_the_timeout_is_bounded_and_checked_against_the_cycle(
    value: float, cycle_s: float, problem: str
) -> None:
    with pytest.raises(ValueError, match="drive_enable_timeout_s") as refused:
        ControlConfig(
            drive_enable_timeout_s=value,
            cycle_s=cycle_s,
            request_timeout_s=0.01,
            plc_heartbeat_timeout_s=0.5,
            link_loss_s=0.4,
            plc_watchdog_s=0.5,
        )
    assert problem in str(refused.value)


def test_a_positioning_move_also_waits_for_the_drive_and_still_ends_on_target(
    tmp_path: Path,
) -> None:
    """The go-to-target start goes through the same gate: run with setpoint 0 until the
    drive reports "operation enabled", then the planned move from that cycle on, so the
    distance the setpoints integrate to is still the distance asked."""
    path = template_copy(SINAMICS, tmp_path, 502)
    path.write_text(
        path.read_text(encoding="utf-8")
        + "\n[positioning]\ntravel_min_m = 0.0\ntravel_max_m = 4.0\ntolerance_m = 0.005\n",
        encoding="utf-8",
    )
    bench = Bench(path)
    bench.run(0.1, trolley_position_m=1.0, target_position_m=1.6)
    out = bench.run(0.4, go_to_target=True)
    assert out.run and out.planned_speed_mps == 0.0 and bench.sup.status.positioning
    assert bench.sup.status.state is GatewayState.ACCELERATING
    enabled_from = len(bench.outputs)
    bench.run(15.0, drive_enabled=True)
    assert bench.sup.status.state is GatewayState.IDLE and bench.sup.fault is FaultCode.NONE
    travelled = sum(out.planned_speed_mps * DT for _, out in bench.outputs[enabled_from:])
    assert travelled == pytest.approx(0.6, abs=0.005)
    assert bench.sup.trolley.drive_gate.waited_s == pytest.approx(0.4, abs=DT)
