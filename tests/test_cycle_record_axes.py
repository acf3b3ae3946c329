"""The record carries every axis: ``decode(...).status`` is the supervisor's status, field
for field, on a one-axis and on a two-axis crane, and the sample's bridge fields survive.

Statuses come from a real supervisor driven through moves and faults on both lab profiles,
and from hypothesis over every field an axis's status has (the top level being the
trolley's, as ``SupervisorStatus`` defines it).
"""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.codes import FaultCode, GatewayState
from gateway.control.cycle_record import RecordWriter, decode
from gateway.control.supervisor import AxisStatus, Supervisor, SupervisorStatus
from gateway.control.telemetry import Sample
from gateway.plc.link import LinkState
from gateway.plc.signal_names import AxisName
from gateway.plc.signals import PlcInputs
from gateway.profiles import load_profile
from tests.test_cycle_record import COUNTERS, LINK, SAMPLE, ring
from tests.test_supervisor_axes import BRIDGE_HEALTHY, DT, HEALTHY, ROOT, two_axis

CONTROLS = {"bypass", "speed_reference", "positioning", "target_position_m"}
ONE_AXIS = ROOT / "plc_profiles" / "lab-rig-modbus.toml"


def round_trip(status: SupervisorStatus, sample: Sample = SAMPLE) -> tuple[Sample, Any]:
    """Through one record; the sample's PLC-side controls are the status's, as the cycle
    writes them (the record carries them once)."""
    sample = sample.model_copy(update={name: getattr(status, name) for name in CONTROLS})
    writer, reader, _ = ring()
    RecordWriter(writer).write(sample.t, sample, status, LinkState.CONNECTED, LINK, COUNTERS)
    [(seq, payload)], _next = reader.read_since(0)
    record = decode(seq, payload)
    return record.sample, record.status


def drive(sup: Supervisor, steps: list[tuple[float, dict[str, object]]]) -> list[SupervisorStatus]:
    """Run ``sup`` through ``steps`` (seconds, input changes), every status on the way."""
    inputs: dict[str, object] = dict(HEALTHY) | BRIDGE_HEALTHY
    statuses, t, heartbeat = [], 0.0, 0
    for seconds, changes in steps:
        inputs |= changes
        for _ in range(round(seconds / DT)):
            heartbeat += 1
            sup.step(t, PlcInputs(plc_heartbeat=heartbeat, **inputs))  # type: ignore[arg-type]
            statuses.append(sup.status)
            t += DT
    return statuses


MOVES: list[tuple[float, dict[str, object]]] = [
    (0.1, {}),
    (0.2, {"rope_length_m": 0.0, "bridge_forward": True}),  # a shared refusal
    (0.1, {"rope_length_m": 1.0, "bridge_forward": False}),
    (1.0, {"bridge_forward": True}),
    (1.0, {"reverse": True}),
    (0.5, {"bridge_forward": False}),
    (0.2, {"bridge_drive_fault": True}),  # latched, from the bridge
    (0.2, {"bridge_drive_fault": False, "reverse": False}),
]


def test_a_two_axis_supervisors_every_status_survives_the_record() -> None:
    statuses = drive(Supervisor(two_axis(), rope_full_scale_m=65.535), MOVES)
    assert {s.axes["bridge"].state for s in statuses} >= {
        GatewayState.ACCELERATING,
        GatewayState.FAULT,
    }
    assert any(s.fault_axis == "bridge" for s in statuses)
    assert any(s.axes["bridge"].refusal is not FaultCode.NONE for s in statuses)
    for status in statuses:
        assert set(status.axes) == {"trolley", "bridge"}
        assert round_trip(status)[1] == status


def test_a_one_axis_supervisors_every_status_survives_the_record() -> None:
    one = [(s, {k: v for k, v in c.items() if not k.startswith("bridge")}) for s, c in MOVES]
    one.insert(2, (1.0, {"drive_fault": True}))
    statuses = drive(Supervisor(load_profile(ONE_AXIS), rope_full_scale_m=65.535), one)
    assert any(s.fault is FaultCode.DRIVE_FAULT for s in statuses)
    for status in statuses:
        assert set(status.axes) == {"trolley"}
        assert round_trip(status)[1] == status


def short_text(max_bytes: int) -> st.SearchStrategy[str]:
    return st.text(max_size=max_bytes // 4)  # a character is at most 4 utf-8 bytes


numbers = st.floats(allow_nan=False, allow_infinity=False, width=64)
maybe_number = st.none() | numbers


def axis_status() -> st.SearchStrategy[AxisStatus]:
    return st.builds(
        AxisStatus,
        state=st.sampled_from(GatewayState),
        fault=st.sampled_from(FaultCode),
        refusal=st.sampled_from(FaultCode),
        refusal_text=short_text(128),
        direction=st.sampled_from((-1, 0, 1)),
        setpoint_mps=numbers,
        target_mps=numbers,
        rope_length_used_m=maybe_number,
        method=short_text(64),
        bypass=st.booleans(),
        speed_reference=numbers,
        positioning=st.booleans(),
        target_position_m=maybe_number,
        v_max_mps=numbers,
    )


@st.composite
def statuses(draw: st.DrawFn) -> SupervisorStatus:
    names: tuple[AxisName, ...] = draw(st.sampled_from((("trolley",), ("trolley", "bridge"))))
    fault_axis = draw(st.sampled_from((None, *names)))
    axes = {name: draw(axis_status()) for name in names}
    trolley = axes["trolley"]
    fault = draw(st.sampled_from(FaultCode))
    return SupervisorStatus(
        state=trolley.state,
        fault=fault,
        fault_text=draw(short_text(384)),
        fault_axis=fault_axis,
        refusal=trolley.refusal,
        refusal_text=trolley.refusal_text,
        direction=trolley.direction,
        setpoint_mps=trolley.setpoint_mps,
        target_mps=trolley.target_mps,
        rope_length_m=draw(maybe_number),
        rope_length_used_m=trolley.rope_length_used_m,
        method=trolley.method,
        plc_heartbeat_age_s=draw(numbers),
        payload_id=draw(st.integers(0, 255)),
        payload_name=draw(short_text(128)),
        payload_requested=draw(st.integers(0, 255)),
        bypass=trolley.bypass,
        speed_reference=trolley.speed_reference,
        positioning=trolley.positioning,
        target_position_m=trolley.target_position_m,
        axes=axes,
    )


@st.composite
def samples(draw: st.DrawFn) -> Sample:
    two = draw(st.booleans())
    bridge: dict[str, Any] = {}
    if two:
        bridge = {
            "bridge_state": draw(st.sampled_from(GatewayState)).value,
            "bridge_fault_code": draw(st.sampled_from(FaultCode)).value,
            "bridge_setpoint_mps": draw(numbers),
            "bridge_frequency_setpoint_hz": draw(numbers),
            **{
                name: draw(maybe_number)
                for name in (
                    "bridge_speed_mps",
                    "bridge_theta1_deg",
                    "bridge_theta2_deg",
                    "bridge_dmp_deg",
                )
            },
        }
    return SAMPLE.model_copy(update={"trolley_speed_mps": draw(maybe_number), **bridge})


@settings(max_examples=300, deadline=None)
@given(statuses(), samples())
def test_any_status_and_sample_survive_the_record(status: SupervisorStatus, sample: Sample) -> None:
    decoded_sample, decoded_status = round_trip(status, sample)
    assert decoded_status == status
    assert decoded_sample.model_dump(exclude=CONTROLS) == sample.model_dump(exclude=CONTROLS)


def test_a_one_axis_sample_keeps_its_bridge_fields_null() -> None:
    decoded, _ = round_trip(Supervisor(load_profile(ONE_AXIS)).status, SAMPLE)
    bridge = {name: value for name, value in decoded.model_dump().items() if "bridge" in name}
    assert len(bridge) == 8 and set(bridge.values()) == {None}
