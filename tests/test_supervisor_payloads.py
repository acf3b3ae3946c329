"""Payload selection and hoisting-aware planning in the supervisor, cycle by cycle."""

from __future__ import annotations

import pytest

from gateway.codes import FaultCode
from gateway.control.supervisor import Supervisor
from gateway.plc.signals import PlcOutputs
from gateway.profiles import Profile
from gateway.shaping.registry import make_shaper
from tests.image_support import as_map, followed, inputs
from tests.test_supervisor import DT, PROFILE

HEALTHY = dict(estop_ok=True, drive_ready=True, remote_enable=True, rope_length_m=1.0)


class Cycles:
    def __init__(self, profile: Profile = PROFILE, payload_from_plc: bool = True) -> None:
        self.sup = Supervisor(profile, payload_from_plc=payload_from_plc)
        self.t = 0.0
        self.count = 0
        self.inputs: dict[str, object] = dict(HEALTHY)
        self.written: PlcOutputs | None = None
        self.run(0.1)

    def run(self, seconds: float, **changes: object):
        self.inputs |= changes
        out = None
        for _ in range(round(seconds / DT)):
            self.count += 1
            axes = self.sup.profile.axis_names
            fields = followed(axes, self.written) | self.inputs
            image = inputs(axes, plc_heartbeat=self.count, **fields)
            self.written = self.sup.step(self.t, image)
            out = as_map(self.written)
            self.t += DT
        return out


def first_setpoints(cycles: Cycles, seconds: float) -> list[float]:
    start = cycles.t
    speeds = []
    for _ in range(round(seconds / DT)):
        out = cycles.run(DT, forward=True)
        speeds.append(out.planned_speed_mps)
    assert cycles.t - start == pytest.approx(seconds)
    return speeds


def expected_setpoints(payload_id: int, start: float, seconds: float) -> list[float]:
    """What the payload's own shaper gives for a press at ``start`` (cycle times)."""
    payload = PROFILE.payload(payload_id)
    assert payload is not None
    shape = make_shaper("erl", payload.crane, **payload.tables).transition(1.0)
    return [
        payload.crane.v_max * shape.value(start + k * DT - start)
        for k in range(round(seconds / DT))
    ]


def test_the_plc_selects_payload_1_and_the_move_is_planned_with_its_own_table() -> None:
    cycles = Cycles()
    cycles.run(0.1, payload_id=1)
    assert cycles.sup.status.payload_id == 1 and cycles.sup.status.payload_name == "short beam"
    speeds = first_setpoints(cycles, 1.0)
    assert speeds == pytest.approx(expected_setpoints(1, 0.0, 1.0), abs=1e-12)
    assert speeds != pytest.approx(expected_setpoints(0, 0.0, 1.0), abs=1e-4)


def test_a_payload_change_during_a_move_waits_for_rest() -> None:
    cycles = Cycles()
    cycles.run(1.0, forward=True)
    cycles.run(0.2, payload_id=1)
    assert cycles.sup.status.payload_id == 0 and cycles.sup.status.payload_requested == 1
    cycles.run(5.0, forward=False)
    assert not cycles.sup.moving and cycles.sup.status.payload_id == 1


def test_an_unknown_payload_refuses_starts_with_its_own_code() -> None:
    cycles = Cycles()
    out = cycles.run(0.2, payload_id=7)
    out = cycles.run(0.5, forward=True)
    assert out.fault_code == FaultCode.PAYLOAD_UNKNOWN and not out.run
    assert cycles.sup.status.refusal is FaultCode.PAYLOAD_UNKNOWN
    cycles.run(0.1, forward=False, payload_id=0)
    assert cycles.run(0.5, forward=True).run


def test_a_payload_without_a_table_refuses_starts_with_its_own_code() -> None:
    recipe = PROFILE.payloads[0].model_copy(update={"erl": None})
    profile = PROFILE.model_copy(update={"payloads": (recipe,)})
    cycles = Cycles(profile)
    cycles.run(0.2, payload_id=1)
    out = cycles.run(0.5, forward=True)
    assert out.fault_code == FaultCode.PAYLOAD_NO_TABLE and not out.run
    assert "no solved table" in cycles.sup.status.refusal_text


def test_rest_selects_the_payload_where_the_plc_map_has_none() -> None:
    cycles = Cycles(payload_from_plc=False)
    cycles.sup.request_payload(1)
    cycles.run(0.1, payload_id=0)  # what an unmapped signal reads: ignored
    assert cycles.sup.status.payload_id == 1


@pytest.mark.parametrize("hoist_speed", [0.05, -0.08])
def test_with_hoisting_allowed_a_transition_is_planned_for_its_middle(hoist_speed: float) -> None:
    control = PROFILE.control.model_copy(update={"hoist_inhibit_during_transition": False})
    cycles = Cycles(PROFILE.model_copy(update={"control": control}))
    length = 1.0
    for _ in range(40):  # the encoder sees the hoist move, 1 mm resolution
        length += hoist_speed * DT
        cycles.run(DT, rope_length_m=round(length, 3))
    duration = cycles.sup.trolley.shaper.transition(length).duration
    cycles.run(DT, forward=True, rope_length_m=round(length + hoist_speed * DT, 3))
    predicted = length + hoist_speed * DT + 0.5 * duration * hoist_speed
    assert cycles.sup.trolley.rope_used == pytest.approx(predicted, abs=0.005)
    assert abs(cycles.sup.trolley.rope_used - length) > 0.04  # not the start length


def test_with_hoisting_inhibited_a_transition_is_planned_for_its_start() -> None:
    cycles = Cycles()
    cycles.run(0.5, rope_length_m=1.0)
    cycles.run(DT, forward=True, rope_length_m=1.0)
    assert cycles.sup.trolley.rope_used == 1.0
