"""PLC logic in the composed soft-PLC: watchdog, e-stop, drive fault, remote enable, hoist.

Stepping mode throughout: a scripted gateway writes the output block every 20 ms while the
soft-PLC steps at 1 ms, so every time below is exact to the millisecond.
"""

from __future__ import annotations

import itertools

import pytest

from sim_plant.config import DriveConfig, SimConfig
from sim_plant.scenario import parse_scenario
from sim_plant.softplc import SoftPlc
from tests.sim_support import CRUISE_HZ, Sample, ScriptedGateway, lab_rig, moving_sim

DRIVE = DriveConfig()
HZ_PER_MPS = DRIVE.hz_per_mps
CRUISE_MPS = CRUISE_HZ / HZ_PER_MPS


def _max_deceleration(samples: list[Sample]) -> float:
    return max((a.speed - b.speed) / (b.t - a.t) for a, b in itertools.pairwise(samples))


def _restart_needs_run_cycled(gateway: ScriptedGateway) -> None:
    """Run still high after a reset: nothing moves until run has been low once."""
    gateway.advance(0.5)
    assert abs(gateway.sim.image.inputs.axes["trolley"].speed_mps) < 1e-6
    gateway.run = False
    gateway.advance(0.06)
    gateway.run = True
    gateway.advance(0.3)
    assert gateway.sim.image.inputs.axes["trolley"].speed_mps > 0.01


def test_watchdog_stops_the_trolley_with_the_drive_ramp_and_latches() -> None:
    sim, gateway = moving_sim()
    assert sim.image.inputs.axes["trolley"].speed_mps == pytest.approx(CRUISE_MPS, abs=1e-6)
    silent_from = sim.time_s
    last_change = silent_from - 0.020  # the last write that changed the heartbeat
    gateway.alive = False
    gateway.advance(3.0)

    tripped_at = next(s.t for s in gateway.trace if s.drive_fault)
    assert tripped_at == pytest.approx(last_change + 0.200, abs=0.0011)
    # Nothing changes before the trip (plus the drive's dead time).
    assert all(
        s.output_hz == pytest.approx(CRUISE_HZ)
        for s in gateway.between(silent_from, tripped_at + DRIVE.dead_time_s - 0.001)
    )
    ramp_s = CRUISE_HZ / DRIVE.ramp_hz_per_s
    settle = 5 * DRIVE.speed_lag_s
    stopped_by = last_change + 0.200 + DRIVE.dead_time_s + ramp_s + settle
    assert all(abs(s.speed) < 1e-3 for s in gateway.between(stopped_by, sim.time_s))
    assert gateway.at(stopped_by - settle).speed > 0.001  # not sooner
    # The normal ramp (0.30 m/s^2), not the emergency ramp.
    decel = _max_deceleration(gateway.between(tripped_at, sim.time_s))
    assert decel == pytest.approx(DRIVE.ramp_hz_per_s / HZ_PER_MPS, rel=0.02)

    # Latched: a live heartbeat again does not clear it, nor does it move the trolley.
    gateway.alive = True
    gateway.advance(1.0)
    assert (
        sim.image.inputs.axes["trolley"].drive_fault
        and not sim.image.inputs.axes["trolley"].drive_ready
    )
    assert abs(sim.image.inputs.axes["trolley"].speed_mps) < 1e-6
    gateway.pulse_reset()
    assert (
        not sim.image.inputs.axes["trolley"].drive_fault
        and sim.image.inputs.axes["trolley"].drive_ready
    )
    _restart_needs_run_cycled(gateway)


def test_no_trip_before_the_first_heartbeat_change() -> None:
    sim = SoftPlc(lab_rig())
    gateway = ScriptedGateway(sim, alive=False, run=True, setpoint_hz=CRUISE_HZ)
    gateway.advance(1.0)
    assert not sim.image.inputs.axes["trolley"].drive_fault
    assert not sim.plc.gateway_live
    assert abs(sim.image.inputs.axes["trolley"].speed_mps) < 1e-6  # no gateway, no motion


def test_a_held_reset_bit_does_not_acknowledge_a_later_trip() -> None:
    sim, gateway = moving_sim()
    gateway.fault_reset = True
    gateway.alive = False
    gateway.advance(0.5)
    assert sim.image.inputs.axes["trolley"].drive_fault
    gateway.alive = True
    gateway.advance(0.5)
    assert sim.image.inputs.axes["trolley"].drive_fault  # no rising edge yet
    gateway.fault_reset = False
    gateway.advance(0.04)
    assert sim.image.inputs.axes["trolley"].drive_fault
    gateway.pulse_reset()
    assert not sim.image.inputs.axes["trolley"].drive_fault


ESTOP_SCENARIO = """\
name = "e-stop mid-move"
[[action]]
t = 2.0
do = "estop"
[[action]]
t = 3.0
do = "estop_release"
[[action]]
t = 4.0
do = "reset"
"""


def test_estop_from_a_scenario_quick_stops_and_stays_latched_until_operator_reset() -> None:
    scenario = parse_scenario(ESTOP_SCENARIO, "estop.toml", lab_rig())
    sim, gateway = moving_sim(scenario=scenario)
    gateway.advance(2.0 - sim.time_s)
    assert sim.image.inputs.estop_ok
    gateway.advance(0.5)
    assert not sim.image.inputs.estop_ok and not sim.image.inputs.axes["trolley"].drive_ready
    moving = gateway.between(2.0, 2.5)
    assert _max_deceleration(moving) == pytest.approx(
        DRIVE.emergency_ramp_hz_per_s / HZ_PER_MPS, rel=0.02
    )
    stop_time = CRUISE_HZ / DRIVE.emergency_ramp_hz_per_s + 5 * DRIVE.speed_lag_s
    assert all(abs(s.speed) < 1e-3 for s in gateway.between(2.0 + stop_time, 2.5))
    assert sim.plc.hoist_target_m is None

    gateway.advance(0.7)  # released at 3.0: still latched
    assert not sim.image.inputs.estop_ok
    gateway.pulse_reset()  # the gateway cannot reset an e-stop
    assert not sim.image.inputs.estop_ok
    gateway.advance(4.0 + 0.002 - sim.time_s)  # operator reset at 4.0
    assert sim.image.inputs.estop_ok and sim.image.inputs.axes["trolley"].drive_ready
    assert not sim.image.inputs.axes["trolley"].drive_fault
    _restart_needs_run_cycled(gateway)


def test_estop_reset_while_still_pressed_does_nothing() -> None:
    text = '[[action]]\nt = 0.1\ndo = "estop"\n[[action]]\nt = 0.5\ndo = "reset"\n'
    sim = SoftPlc(lab_rig(), scenario=parse_scenario(text, "s.toml"))
    sim.step(1.0)
    assert not sim.image.inputs.estop_ok


DRIVE_FAULT_SCENARIO = """\
[[action]]
t = 2.0
do = "drive_fault"
[[action]]
t = 3.0
do = "drive_fault_clear"
"""


def test_drive_fault_from_a_scenario_stops_latches_and_needs_cause_gone_and_reset() -> None:
    scenario = parse_scenario(DRIVE_FAULT_SCENARIO, "fault.toml")
    sim, gateway = moving_sim(scenario=scenario)
    gateway.advance(2.0 - sim.time_s)
    gateway.advance(0.5)
    inputs = sim.image.inputs
    assert (
        inputs.axes["trolley"].drive_fault
        and not inputs.axes["trolley"].drive_ready
        and inputs.estop_ok
    )
    assert _max_deceleration(gateway.between(2.0, 2.5)) == pytest.approx(
        DRIVE.emergency_ramp_hz_per_s / HZ_PER_MPS, rel=0.02
    )
    assert inputs.axes["trolley"].speed_mps == pytest.approx(0.0, abs=1e-3)
    gateway.pulse_reset()  # cause still present at 2.5 s
    assert sim.image.inputs.axes["trolley"].drive_fault
    gateway.advance(3.1 - sim.time_s)
    assert sim.image.inputs.axes["trolley"].drive_fault  # cause gone, still latched
    gateway.pulse_reset()
    assert (
        not sim.image.inputs.axes["trolley"].drive_fault
        and sim.image.inputs.axes["trolley"].drive_ready
    )
    _restart_needs_run_cycled(gateway)


def test_remote_disable_ramps_down_normally_and_reenable_needs_run_cycled() -> None:
    sim, gateway = moving_sim()
    sim.panel.remote_enable = False
    start = sim.time_s
    gateway.advance(1.2)
    assert not sim.image.inputs.remote_enable
    assert sim.image.inputs.axes["trolley"].speed_mps == pytest.approx(0.0, abs=1e-3)
    assert _max_deceleration(gateway.between(start, sim.time_s)) == pytest.approx(
        DRIVE.ramp_hz_per_s / HZ_PER_MPS, rel=0.02
    )
    assert not sim.image.inputs.axes["trolley"].drive_fault
    sim.panel.remote_enable = True
    _restart_needs_run_cycled(gateway)


def test_plc_heartbeat_counts_every_period() -> None:
    sim = SoftPlc(lab_rig(), SimConfig())
    sim.step(1.0)
    assert sim.image.inputs.plc_heartbeat == 20  # every 50 ms


def test_hoist_waits_while_inhibited_then_moves_at_hoist_speed() -> None:
    text = '[[action]]\nt = 0.1\ndo = "hoist"\nlength_m = 0.6\n'
    sim = SoftPlc(lab_rig(), scenario=parse_scenario(text, "hoist.toml", lab_rig()))
    speed, accel = sim.config.hoist_speed_mps, sim.config.hoist_accel_mps2
    ramp_m = speed**2 / (2 * accel)  # what the ramp to speed loses against full speed
    gateway = ScriptedGateway(sim, hoist_inhibit=True)
    gateway.advance(1.0)
    assert sim.plant.rope_length_m == 1.0 and not sim.image.inputs.hoist_moving
    gateway.hoist_inhibit = False
    gateway.advance(2.0)
    assert sim.image.inputs.hoist_moving
    assert sim.image.inputs.rope_length_m == pytest.approx(1.0 - 2.0 * speed + ramp_m, abs=0.0015)
    # 0.4 m at full speed plus one ramp's time (speed / accel) in all.
    gateway.advance(0.4 / speed + speed / accel - 2.0 + 0.01)
    assert sim.plant.rope_length_m == pytest.approx(0.6)
    assert sim.image.inputs.rope_length_m == pytest.approx(0.6)
    assert not sim.image.inputs.hoist_moving and sim.plc.hoist_target_m is None


def test_estop_cancels_a_hoist_move() -> None:
    text = '[[action]]\nt = 0.0\ndo = "hoist"\nlength_m = 0.6\n[[action]]\nt = 1.0\ndo = "estop"\n'
    sim = SoftPlc(lab_rig(), scenario=parse_scenario(text, "hoist.toml"))
    sim.step(3.0)
    assert sim.plant.rope_length_m == pytest.approx(0.9, abs=0.001)
    assert sim.plc.hoist_target_m is None
