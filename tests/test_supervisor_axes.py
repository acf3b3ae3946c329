"""The supervisor on a two-axis crane, rule by rule, without I/O.

The two-axis lab profile with a slower bridge and a closed-form method on it: each axis
follows its own buttons with its own limits, both move at once, a fault from either stops
both and names its axis on that axis's fault code only, the hoist is inhibited while either
is in transition, and a one-axis profile writes nothing to the bridge's signals.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.control.supervisor import Supervisor
from gateway.plc.signal_names import axis_fields, spell
from gateway.plc.signals import PlcOutputs
from gateway.profiles import Profile, load_profile
from tests.image_support import as_map, followed, inputs
from tests.supervisor_bench import DT, HEALTHY

ROOT = Path(__file__).resolve().parent.parent
TWO_AXIS = ROOT / "plc_profiles" / "lab-rig-2axis-modbus.toml"
BRIDGE_HEALTHY = dict(bridge_drive_ready=True)


def two_axis(bridge_method: str = "zv-zv", bridge_v_max: float = 0.12) -> Profile:
    profile = load_profile(TWO_AXIS)
    assert profile.bridge is not None
    shaping = profile.bridge.shaping.model_copy(update={"method": bridge_method})
    # Another v_max than the shipped table was solved for: without the table, which would
    # be refused as stale.
    changes = {"shaping": shaping, "v_max": bridge_v_max, "erl": None}
    bridge = profile.bridge.model_copy(update=changes)
    return profile.model_copy(update={"bridge": bridge})


class Bench:
    def __init__(self, profile: Profile) -> None:
        self.sup = Supervisor(profile, rope_full_scale_m=65.535)
        self.axes = profile.axis_names
        self.t = 0.0
        self.heartbeat = 0
        self.inputs: dict[str, Any] = HEALTHY | BRIDGE_HEALTHY
        self.outputs: list[SimpleNamespace] = []
        self.written: PlcOutputs | None = None
        self.run(0.04)

    def run(self, seconds: float, **changes: object) -> SimpleNamespace:
        self.inputs |= changes
        for _ in range(round(seconds / DT)):
            self.heartbeat += 1
            fields = followed(self.axes, self.written) | self.inputs
            image = inputs(self.axes, plc_heartbeat=self.heartbeat, **fields)
            self.written = self.sup.step(self.t, image)
            self.outputs.append(as_map(self.written))
            self.t += DT
        return self.outputs[-1]


def test_each_axis_cruises_at_its_own_speed_and_both_move_at_once() -> None:
    bench = Bench(two_axis())
    out = bench.run(0.5, bridge_forward=True)
    assert out.bridge_run and not out.run and out.bridge_state == GatewayState.ACCELERATING
    assert out.planned_speed_mps == 0.0 and out.frequency_setpoint_hz == 0.0
    out = bench.run(0.3, reverse=True)  # the trolley joins: a diagonal move
    assert out.run and out.reverse and out.bridge_run and not out.bridge_reverse
    out = bench.run(4.0)
    assert out.bridge_planned_speed_mps == pytest.approx(0.12)
    assert out.planned_speed_mps == pytest.approx(-0.176)
    hz_per_mps = 50.0 / 0.30
    assert out.bridge_frequency_setpoint_hz == pytest.approx(0.12 * hz_per_mps)
    assert out.state == out.bridge_state == GatewayState.CRUISING
    status = bench.sup.status
    assert status.axes["bridge"].method == "zv-zv" and status.axes["trolley"].method == "erl"
    assert status.axes["bridge"].direction == 1 and status.direction == -1
    out = bench.run(4.0, bridge_forward=False)  # one axis stops, the other goes on
    assert not out.bridge_run and out.bridge_planned_speed_mps == 0.0
    assert out.run and out.planned_speed_mps == pytest.approx(-0.176)


def test_the_hoist_is_inhibited_while_either_axis_is_in_transition() -> None:
    bench = Bench(two_axis())
    bench.run(0.04, bridge_forward=True)
    inhibits = []
    for _ in range(200):
        out = bench.run(DT)
        inhibits.append((out.hoist_inhibit, out.bridge_state))
    transition = [inhibit for inhibit, state in inhibits if state == GatewayState.ACCELERATING]
    cruise = [inhibit for inhibit, state in inhibits if state == GatewayState.CRUISING]
    assert transition and all(transition) and cruise and not any(cruise)


@pytest.mark.parametrize(
    ("fault_input", "code", "axis"),
    [
        ({"bridge_drive_fault": True}, FaultCode.DRIVE_FAULT, "bridge"),
        ({"drive_fault": True}, FaultCode.DRIVE_FAULT, "trolley"),
        ({"bridge_drive_ready": False}, FaultCode.DRIVE_NOT_READY, "bridge"),
        ({"estop_ok": False}, FaultCode.ESTOP, None),
    ],
)
def test_a_fault_stops_both_axes_and_names_its_axis(
    fault_input: dict[str, bool], code: FaultCode, axis: str | None
) -> None:
    bench = Bench(two_axis())
    bench.run(3.0, forward=True, bridge_reverse=True)
    out = bench.run(DT, **fault_input)
    assert not out.run and not out.bridge_run
    assert out.frequency_setpoint_hz == out.bridge_frequency_setpoint_hz == 0.0
    assert out.state == out.bridge_state == GatewayState.FAULT
    codes = {"trolley": out.fault_code, "bridge": out.bridge_fault_code}
    for name, written in codes.items():
        assert written == (int(code) if axis in (None, name) else 0), (name, codes)
    status = bench.sup.status
    assert status.fault is code and status.fault_axis == axis
    assert (f"({axis})" in status.fault_text) == (axis is not None)
    # The reset needs every cause gone and a fresh press on each axis
    bench.run(0.1, **{key: not value for key, value in fault_input.items()})
    bench.sup.request_reset()
    out = bench.run(0.1)
    assert bench.sup.fault is FaultCode.NONE and not out.run and not out.bridge_run
    out = bench.run(0.1, forward=False, bridge_reverse=False)
    out = bench.run(0.1, bridge_reverse=True)
    assert out.bridge_run and out.bridge_reverse and not out.run


def test_refusals_are_per_axis() -> None:
    bench = Bench(two_axis())
    out = bench.run(0.1, bridge_drive_ready=False, forward=True)
    assert out.run and out.fault_code == 0
    out = bench.run(0.1, bridge_forward=True)
    assert not out.bridge_run
    assert out.bridge_fault_code == FaultCode.DRIVE_NOT_READY_AT_START and out.fault_code == 0
    out = bench.run(0.1, bridge_forward=True, bridge_reverse=True)
    assert out.bridge_fault_code == FaultCode.BOTH_BUTTONS


def test_a_shared_refusal_holds_both_axes() -> None:
    bench = Bench(two_axis())
    out = bench.run(0.1, rope_length_m=0.0, forward=True, bridge_forward=True)
    assert not out.run and not out.bridge_run
    assert out.fault_code == out.bridge_fault_code == FaultCode.ROPE_IMPLAUSIBLE


def test_stop_decelerates_both_axes_with_their_profiles() -> None:
    bench = Bench(two_axis())
    bench.run(4.0, forward=True, bridge_forward=True)
    bench.sup.request_stop()
    out = bench.run(DT)
    assert out.state == out.bridge_state == GatewayState.STOPPING
    out = bench.run(4.0)
    assert not out.run and not out.bridge_run
    assert out.state == out.bridge_state == GatewayState.IDLE


def test_a_one_axis_profile_leaves_the_bridge_signals_at_their_defaults() -> None:
    profile = load_profile(ROOT / "plc_profiles" / "lab-rig-modbus.toml")
    assert profile.axis_names == ("trolley",)
    sup = Supervisor(profile)
    out = None
    for k in range(100):
        # a PLC that delivers the bridge's buttons all the same
        both = ("trolley", "bridge")
        speed = followed(("trolley",), out)
        image = inputs(
            both, plc_heartbeat=k, forward=k > 2, bridge_forward=True, **speed, **HEALTHY
        )
        out = sup.step(k * DT, image)
    assert out is not None
    assert out.axes["trolley"].run
    assert list(out.axes) == ["trolley"]  # no bridge signals written at all
    written = vars(as_map(out))
    assert not {spell("bridge", field) for field in axis_fields("outputs")} & set(written)
    assert list(sup.status.axes) == ["trolley"]
