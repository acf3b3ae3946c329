"""The supervisor's rules, cycle by cycle, without any I/O."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.control.supervisor import JUMP_HOLD_OFF_S, RESET_PULSE_S, Supervisor
from gateway.profiles import load_profile
from gateway.shaping.plan import Command, plan_commands
from gateway.shaping.registry import make_shaper
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.image_support import as_map, inputs
from tests.supervisor_bench import DT, SupervisorBench

PROFILE_DIR = Path(__file__).resolve().parents[1] / "plc_profiles"
PROFILE = load_profile(PROFILE_DIR / "lab-rig-modbus.toml")


class Bench(SupervisorBench):
    """The lab rig's supervisor on the bench, plus a silent PLC and the state."""

    def __init__(self, **overrides: object) -> None:
        super().__init__(PROFILE, **overrides)

    def silent(self, cycles: int):
        out = None
        for _ in range(cycles):
            out = as_map(self.sup.step(self.t, None))
            self.t += DT
        return out

    @property
    def state(self) -> GatewayState:
        return self.sup.status.state


def test_a_button_held_since_start_up_does_not_start_a_move() -> None:
    sup = Supervisor(PROFILE)
    base = dict(estop_ok=True, drive_ready=True, remote_enable=True, rope_length_m=1.0)
    for k in range(50):
        out = as_map(sup.step(k * DT, inputs(plc_heartbeat=k, forward=True, **base)))
    assert out.planned_speed_mps == 0.0 and not out.run


def test_press_hold_release_follows_the_offline_plan() -> None:
    bench = Bench()
    bench.run(0.1)
    t_press = bench.t
    bench.run(4.0, forward=True)
    assert bench.state is GatewayState.CRUISING
    t_release = bench.t
    bench.run(4.0, forward=False)
    assert bench.state is GatewayState.IDLE
    shaper = make_shaper("erl", PROFILE.crane, erl=PROFILE.erl)
    plan = plan_commands(
        shaper, [Command(t_press, PROFILE.crane.v_max), Command(t_release, 0.0)], 1.0, DT, 9.0
    )
    t = np.array([t for t, _ in bench.outputs])
    v = np.array([o.planned_speed_mps for _, o in bench.outputs])
    expected = np.interp(t, plan.t, plan.v)
    assert np.max(np.abs(v - expected)) < 1e-9
    hz = np.array([o.frequency_setpoint_hz for _, o in bench.outputs])
    assert np.allclose(hz, v * PROFILE.inverter.hz_per_mps)
    assert all(o.run for tt, o in bench.outputs if t_press < tt < t_release)


def test_reverse_sets_the_reverse_bit_and_direction_changes_only_from_rest() -> None:
    bench = Bench()
    bench.run(0.1)
    out = bench.run(3.0, reverse=True)
    assert out.reverse and out.run and out.planned_speed_mps < 0
    out = bench.run(0.1, reverse=False, forward=True)  # forward while moving in reverse
    assert bench.state is GatewayState.DECELERATING and out.reverse
    out = bench.run(3.5)
    assert bench.state is GatewayState.ACCELERATING or bench.state is GatewayState.CRUISING
    assert not out.reverse and out.planned_speed_mps > 0  # only after coming to rest


def test_both_buttons_stop_and_report() -> None:
    bench = Bench()
    bench.run(3.0, forward=True)
    out = bench.run(0.1, reverse=True)
    assert bench.state is GatewayState.STOPPING
    assert out.fault_code == FaultCode.BOTH_BUTTONS
    bench.run(4.0)
    assert bench.state is GatewayState.IDLE
    out = bench.run(2.0, reverse=False)  # forward still held: no restart without a fresh press
    assert out.planned_speed_mps == 0.0


def test_software_stop_decelerates_with_the_shaped_profile() -> None:
    bench = Bench()
    bench.run(3.0, forward=True)
    bench.sup.request_stop()
    out = bench.run(0.1)
    assert bench.state is GatewayState.STOPPING and 0 < out.planned_speed_mps < 0.176
    speeds = [o.planned_speed_mps for _, o in bench.outputs[-5:]]
    assert all(b <= a for a, b in itertools.pairwise(speeds))
    assert max(a - b for a, b in itertools.pairwise(speeds)) < 0.15 * DT + 1e-12
    bench.run(3.0)
    assert bench.state is GatewayState.IDLE


@pytest.mark.parametrize(
    ("rope", "code"),
    [
        (0.0, FaultCode.ROPE_IMPLAUSIBLE),
        (65.535, FaultCode.ROPE_IMPLAUSIBLE),
        (math.nan, FaultCode.ROPE_IMPLAUSIBLE),
        (1.35, FaultCode.ROPE_OUT_OF_TABLE),
        (0.2, FaultCode.ROPE_OUT_OF_TABLE),
    ],
)
def test_impossible_rope_lengths_refuse_a_start(rope: float, code: FaultCode) -> None:
    bench = Bench(rope_length_m=rope)
    out = bench.run(1.0, forward=True)
    assert out.planned_speed_mps == 0.0 and not out.run
    assert out.fault_code == code and bench.state is GatewayState.IDLE


def test_a_rope_length_jump_refuses_a_start_for_a_while() -> None:
    bench = Bench()
    bench.run(0.2)
    out = bench.run(0.1, rope_length_m=1.2, forward=True)  # 0.2 m in 20 ms: encoder glitch
    assert out.fault_code == FaultCode.ROPE_JUMP and out.planned_speed_mps == 0.0
    out = bench.run(1.0)  # steady again: the start goes ahead
    assert out.planned_speed_mps > 0.0


def test_transition_uses_the_rope_length_at_its_start() -> None:
    bench = Bench()
    bench.run(3.0, forward=True)
    used = bench.sup.status.rope_length_used_m
    bench.run(0.5, rope_length_m=1.1)  # hoisting slowly during the cruise (0.2 m/s)
    assert bench.sup.status.rope_length_used_m == used == 1.0


@pytest.mark.parametrize(
    ("change", "code"),
    [
        ({"estop_ok": False}, FaultCode.ESTOP),
        ({"drive_fault": True}, FaultCode.DRIVE_FAULT),
        ({"drive_ready": False}, FaultCode.DRIVE_NOT_READY),
    ],
)
def test_faults_latch_zero_the_setpoint_and_need_reset_and_a_fresh_press(change, code) -> None:
    bench = Bench()
    bench.run(3.0, forward=True)
    out = bench.run(0.02, **change)
    assert out.planned_speed_mps == 0.0 and not out.run and out.fault_code == code
    assert bench.state is GatewayState.FAULT
    restore = {k: not v for k, v in change.items()}
    out = bench.run(1.0, **restore)
    assert bench.state is GatewayState.FAULT  # cause gone, still latched
    bench.sup.request_reset()
    out = bench.run(0.1)
    assert out.fault_reset and bench.state is GatewayState.IDLE
    out = bench.run(RESET_PULSE_S)
    assert not out.fault_reset
    assert out.planned_speed_mps == 0.0  # forward still held: needs a fresh press
    bench.run(0.1, forward=False)
    out = bench.run(1.0, forward=True)
    assert out.planned_speed_mps > 0.0


def test_reset_is_refused_while_the_cause_persists() -> None:
    bench = Bench()
    bench.run(0.5, estop_ok=False)
    bench.sup.request_reset()
    bench.run(0.5)
    assert bench.state is GatewayState.FAULT and bench.sup.fault is FaultCode.ESTOP


def test_stale_plc_heartbeat_is_a_fault() -> None:
    bench = Bench()
    bench.run(1.0, forward=True)
    for _ in range(round(0.3 / DT)):  # the PLC keeps answering but its heartbeat froze
        bench.sup.step(bench.t, inputs(plc_heartbeat=bench.heartbeat, **bench.inputs))
        bench.t += DT
    assert bench.sup.fault is FaultCode.PLC_HEARTBEAT


def test_a_link_not_yet_up_is_reported_not_latched() -> None:
    sup = Supervisor(PROFILE)
    for k in range(5):
        out = as_map(sup.step(k * DT, None))
    assert sup.status.state is GatewayState.DISABLED and out.fault_code == FaultCode.LINK_LOST
    base = dict(estop_ok=True, drive_ready=True, remote_enable=True, rope_length_m=1.0)
    out = as_map(sup.step(5 * DT, inputs(plc_heartbeat=1, **base)))
    assert sup.status.state is GatewayState.IDLE and out.fault_code == 0


def test_link_loss_latches() -> None:
    bench = Bench()
    bench.run(2.0, forward=True)
    out = bench.silent(1)
    assert bench.state is GatewayState.FAULT and out.planned_speed_mps == 0.0
    bench.run(1.0)
    assert bench.sup.fault is FaultCode.LINK_LOST


def test_no_motion_without_remote_enable_and_a_lost_enable_stops_smoothly() -> None:
    bench = Bench(remote_enable=False)
    out = bench.run(1.0, forward=True)
    assert out.planned_speed_mps == 0.0 and out.fault_code == FaultCode.NOT_ENABLED
    assert bench.state is GatewayState.DISABLED
    bench.run(0.1, forward=False, remote_enable=True)
    bench.run(3.0, forward=True)
    bench.run(0.1, remote_enable=False)
    assert bench.state is GatewayState.STOPPING
    bench.run(3.0)
    assert bench.state is GatewayState.DISABLED


def test_heartbeat_counts_every_cycle_and_wraps() -> None:
    bench = Bench()
    bench.sup.heartbeat = 0xFFFE
    first = bench.run(0.02).heartbeat
    second = bench.run(0.02).heartbeat
    assert (first, second) == (0xFFFF, 0)


def test_hoist_inhibit_only_during_transitions() -> None:
    bench = Bench()
    assert bench.run(0.5, forward=True).hoist_inhibit
    assert not bench.run(3.0).hoist_inhibit  # cruising


def test_a_table_solved_for_another_crane_is_refused_and_the_old_one_kept() -> None:
    from gateway.profiles import ProfileError

    slow_drive = PROFILE.model_copy(
        update={"crane": PROFILE.crane.model_copy(update={"a_max": 0.05})}
    )
    bench = Bench()
    with pytest.raises(ProfileError, match=r"^erl: .*a_max was 0.15 .* now 0.05; solve again"):
        bench.sup.reconfigure(slow_drive)
    assert bench.sup.profile is PROFILE
    bench.run(0.5, forward=True)
    assert bench.sup.fault is FaultCode.NONE and bench.sup.moving


def test_an_uncontrollable_profile_is_refused_before_it_is_saved() -> None:
    from gateway.control.payload_plans import plan_profile
    from gateway.profiles import ProfileError

    slow_drive = PROFILE.model_copy(
        update={"crane": PROFILE.crane.model_copy(update={"a_max": 0.05})}
    )
    with pytest.raises(ProfileError, match=r"erl: .*a_max"):
        plan_profile(slow_drive)
    no_table = PROFILE.model_copy(
        update={
            "erl_paper": None,
            "shaping": PROFILE.shaping.model_copy(update={"method": "erl-paper"}),
        }
    )
    with pytest.raises(ProfileError, match="erl solve"):
        plan_profile(no_table)
    assert set(plan_profile(PROFILE).plans) == set(PROFILE.axis_names)


def cruise(bench: Bench) -> float:
    """Press and cruise at 1.0 m; returns when the press was."""
    bench.run(0.1)
    t_press = bench.t
    bench.run(3.0, forward=True)
    assert bench.state is GatewayState.CRUISING
    return t_press


def implausible(bench: Bench, bad: float | str, seconds: float):
    """Feed a bad rope reading (``"jumping"``: 1.0 and 1.3 m in turn) for ``seconds``."""
    out = None
    for k in range(round(seconds / DT)):
        reading = (1.3 if k % 2 == 0 else 1.0) if bad == "jumping" else bad
        out = bench.run(DT, rope_length_m=reading)
        assert out.run and out.fault_code == FaultCode.ROPE_IMPLAUSIBLE_MOVING, (k, out)
    return out


BAD_READINGS = [0.0, 65.535, math.nan, "jumping"]


@pytest.mark.parametrize("bad", BAD_READINGS)
def test_an_implausible_rope_during_a_move_is_reported_until_it_is_plausible_again(bad) -> None:
    bench = Bench()
    cruise(bench)
    out = implausible(bench, bad, 0.3)
    assert out.planned_speed_mps == PROFILE.crane.v_max  # the move goes on
    assert bench.sup.status.refusal_text.startswith("rope length implausible during a move")
    out = bench.run(DT, rope_length_m=1.0)
    if bad == "jumping":  # a jumping encoder is trusted again after a steady hold-off
        assert out.fault_code == FaultCode.ROPE_IMPLAUSIBLE_MOVING
        out = bench.run(0.5)
    assert out.fault_code == FaultCode.NONE and bench.state is GatewayState.CRUISING


@pytest.mark.parametrize("bad", BAD_READINGS)
def test_a_stop_during_an_implausible_rope_is_shaped_for_the_last_good_length(bad) -> None:
    bench = Bench()
    t_press = cruise(bench)
    implausible(bench, bad, 0.2)
    t_release = bench.t
    bench.inputs["forward"] = False
    implausible(bench, bad, 2.0)  # the whole deceleration on a bad reading
    bench.run(2.0, rope_length_m=1.0)
    assert bench.state is GatewayState.IDLE and bench.sup.fault is FaultCode.NONE
    shaper = make_shaper("erl", PROFILE.crane, erl=PROFILE.erl)
    plan = plan_commands(
        shaper, [Command(t_press, PROFILE.crane.v_max), Command(t_release, 0.0)], 1.0, DT, 9.0
    )
    t = np.array([t for t, _ in bench.outputs])
    v = np.array([o.planned_speed_mps for _, o in bench.outputs])
    assert np.max(np.abs(v - np.interp(t, plan.t, plan.v))) < 1e-9


def test_a_rope_reading_that_steps_out_of_the_table_is_reported_for_as_long_as_it_stays(
    pytestconfig: pytest.Config,
) -> None:
    """+2 m and staying there: a jump first, then a reading outside the table (the jump's
    hold-off over); the move goes on with the last good length and keeps saying so."""
    bench = Bench()
    cruise(bench)
    stepped = 1.0 + 2.0
    assert stepped > PROFILE.crane.l1_max
    out = implausible(bench, stepped, 5 * JUMP_HOLD_OFF_S)
    assert out.planned_speed_mps == PROFILE.crane.v_max
    out = bench.run(JUMP_HOLD_OFF_S + 0.1, rope_length_m=1.0)  # back: a jump, then trusted
    assert out.fault_code == FaultCode.NONE and bench.state is GatewayState.CRUISING
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row(
            case="7: rope +2 m above l1_max during a move, held",
            transport="virtual",
            expected=FaultCode.ROPE_IMPLAUSIBLE_MOVING.name,
            observed=f"{FaultCode.ROPE_IMPLAUSIBLE_MOVING.name} every cycle of 2.5 s, move on",
            time_to_fault_ms=None,
            bound_ms=None,
            safe_outputs=None,
            recovered=True,
        )
    )


def test_a_rope_reading_that_comes_back_elsewhere_is_a_jump() -> None:
    bench = Bench()
    bench.run(0.2)
    bench.run(0.04, rope_length_m=0.0)
    out = bench.run(0.1, rope_length_m=1.2, forward=True)  # back 0.2 m away after 40 ms
    assert out.fault_code == FaultCode.ROPE_JUMP and out.planned_speed_mps == 0.0


@pytest.mark.parametrize("mode", ["reverse_bit", "signed"])
def test_the_direction_is_applied_once_as_the_bit_or_as_the_sign(mode: str) -> None:
    inverter = PROFILE.inverter.model_copy(update={"direction": mode})
    bench = Bench()
    bench.sup.reconfigure(PROFILE.model_copy(update={"inverter": inverter}), 65.535)
    bench.run(0.1)
    out = bench.run(3.0, reverse=True)
    assert out.planned_speed_mps < 0 and out.run
    if mode == "signed":
        assert out.frequency_setpoint_hz < 0 and not out.reverse
    else:
        assert out.frequency_setpoint_hz > 0 and out.reverse
    bench.run(4.0, reverse=False)
    out = bench.run(3.0, forward=True)
    assert out.frequency_setpoint_hz > 0 and not out.reverse


def test_rope_full_scale_comes_from_either_map() -> None:
    from gateway.control.from_profile import rope_full_scale

    assert rope_full_scale(PROFILE) == pytest.approx(65.535)  # uint16, 1 mm
    opcua = load_profile(PROFILE_DIR / "lab-rig-opcua.toml")
    assert rope_full_scale(opcua) == math.inf  # a Double node has no stuck-at-max value
    assert opcua.plc is not None and opcua.plc.opcua is not None
    for node_type, expected in (("UInt16", 65.535), ("Int32", 2_147_483.647)):
        inputs = tuple(
            node.model_copy(update={"type": node_type, "scale": 0.001})
            if node.signal == "rope_length_m"
            else node
            for node in opcua.plc.opcua.inputs
        )
        plc = opcua.plc.model_copy(
            update={"opcua": opcua.plc.opcua.model_copy(update={"inputs": inputs})}
        )
        assert rope_full_scale(opcua.model_copy(update={"plc": plc})) == pytest.approx(expected)
