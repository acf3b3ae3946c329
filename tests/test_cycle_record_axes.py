"""The record carries every axis: ``layout.decode(...).status`` is the supervisor's status,
field for field, on a one-, two- and three-axis crane, and every axis's sample survives.

Statuses come from a real supervisor driven through moves and faults on the lab profiles
and the three-axis test profile, and from hypothesis over every field an axis's status and
sample have (the top level being the trolley's, as ``crane_status`` and ``make_sample``
derive it).
"""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.codes import FaultCode, GatewayState
from gateway.control.cycle_record import RecordLayout, RecordWriter
from gateway.control.supervisor import AxisStatus, Supervisor, SupervisorStatus, crane_status
from gateway.control.telemetry import AxisSample, Sample, make_sample
from gateway.plc.link import LinkState
from gateway.plc.signal_names import AxisName
from gateway.profiles import load_profile
from tests.image_support import followed
from tests.image_support import inputs as image
from tests.test_cycle_record import COUNTERS, LINK, SAMPLE, TROLLEY_SAMPLE, ring
from tests.test_supervisor_axes import BRIDGE_HEALTHY, DT, HEALTHY, ROOT, two_axis

CONTROLS = {"bypass", "speed_reference", "positioning", "target_position_m"}
ONE_AXIS = ROOT / "plc_profiles" / "lab-rig-modbus.toml"
THREE_AXIS = ROOT / "tests" / "profiles" / "three-axis-modbus.toml"


def with_controls(sample: Sample, status: SupervisorStatus) -> Sample:
    """``sample`` with every axis's PLC-side controls its status's, as the cycle writes
    them (the record carries them once)."""
    axes = {
        name: axis.model_copy(
            update={control: getattr(status.axes[name], control) for control in CONTROLS}
        )
        for name, axis in sample.axes.items()
    }
    return make_sample(
        sample.seq, sample.t, sample.rope_length_m, sample.lateness_ms, sample.output_delay_ms, axes
    )


def round_trip(status: SupervisorStatus, sample: Sample | None = None) -> tuple[Sample, Any]:
    """Through one record of the status's axes (``sample``: the trolley's SAMPLE on each)."""
    names = tuple(status.axes)
    if sample is None:
        sample = SAMPLE.model_copy(update={"axes": dict.fromkeys(names, TROLLEY_SAMPLE)})
    sample = with_controls(sample, status)
    layout = RecordLayout(names)
    writer, reader, _ = ring(layout=layout)
    records = RecordWriter(writer, layout)
    records.write(sample.t, sample, status, LinkState.CONNECTED, LINK, COUNTERS)
    [(seq, payload)], _next = reader.read_since(0)
    record = layout.decode(seq, payload)
    return record.sample, record.status


def drive(sup: Supervisor, steps: list[tuple[float, dict[str, object]]]) -> list[SupervisorStatus]:
    """Run ``sup`` through ``steps`` (seconds, input changes), every status on the way;
    the drives follow the plan (``followed``)."""
    axes = sup.profile.axis_names
    inputs: dict[str, Any] = dict(HEALTHY) | BRIDGE_HEALTHY
    inputs |= {f"{axis}_drive_ready": True for axis in axes if axis != "trolley"}
    statuses, t, heartbeat = [], 0.0, 0
    written = None
    for seconds, changes in steps:
        inputs |= changes
        for _ in range(round(seconds / DT)):
            heartbeat += 1
            fields = followed(axes, written) | inputs
            written = sup.step(t, image(axes, plc_heartbeat=heartbeat, **fields))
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


def test_a_three_axis_supervisors_every_status_survives_the_record() -> None:
    """A further axis is a further block: the gantry's moves and fault come back as its own."""
    gantry = [(0.1, {}), (0.5, {"gantry_forward": True}), (0.2, {"gantry_drive_fault": True})]
    statuses = drive(Supervisor(load_profile(THREE_AXIS), rope_full_scale_m=65.535), gantry)
    assert {s.axes["gantry"].state for s in statuses} >= {
        GatewayState.ACCELERATING,
        GatewayState.FAULT,
    }
    assert any(s.fault_axis == "gantry" for s in statuses)
    for status in statuses:
        assert list(status.axes) == ["trolley", "bridge", "gantry"]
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


AXIS_LISTS: tuple[tuple[AxisName, ...], ...] = (
    ("trolley",),
    ("trolley", "bridge"),
    ("trolley", "bridge", "gantry"),
)


@st.composite
def statuses(draw: st.DrawFn, names: tuple[AxisName, ...]) -> SupervisorStatus:
    fault_axis = draw(st.sampled_from((None, *names)))
    axes = {name: draw(axis_status()) for name in names}
    return crane_status(
        axes,
        fault=draw(st.sampled_from(FaultCode)),
        fault_text=draw(short_text(384)),
        fault_axis=fault_axis,
        rope_length_m=draw(maybe_number),
        plc_heartbeat_age_s=draw(numbers),
        payload_id=draw(st.integers(0, 255)),
        payload_name=draw(short_text(128)),
        payload_requested=draw(st.integers(0, 255)),
    )


def axis_sample() -> st.SearchStrategy[AxisSample]:
    return st.builds(
        AxisSample,
        state=st.sampled_from(GatewayState).map(int),
        fault_code=st.sampled_from(FaultCode).map(int),
        setpoint_mps=numbers,
        speed_mps=maybe_number,
        frequency_setpoint_hz=numbers,
        theta1_deg=maybe_number,
        theta2_deg=maybe_number,
        dmp_deg=maybe_number,
    )


@st.composite
def samples(draw: st.DrawFn, names: tuple[AxisName, ...]) -> Sample:
    return make_sample(
        seq=0,
        t=draw(numbers),
        rope_length_m=draw(maybe_number),
        lateness_ms=draw(numbers),
        output_delay_ms=draw(numbers),
        axes={name: draw(axis_sample()) for name in names},
    )


@st.composite
def records(draw: st.DrawFn) -> tuple[SupervisorStatus, Sample]:
    names = draw(st.sampled_from(AXIS_LISTS))
    return draw(statuses(names)), draw(samples(names))


@settings(max_examples=300, deadline=None)
@given(records())
def test_any_status_and_sample_survive_the_record(record: tuple[SupervisorStatus, Sample]) -> None:
    status, sample = record
    decoded_sample, decoded_status = round_trip(status, sample)
    assert decoded_status == status
    assert decoded_sample == with_controls(sample, status)


def test_a_one_axis_sample_has_the_trolley_alone() -> None:
    decoded, _ = round_trip(Supervisor(load_profile(ONE_AXIS)).status)
    assert list(decoded.axes) == ["trolley"]
    assert decoded.trolley_speed_mps == decoded.axes["trolley"].speed_mps
    assert not [name for name in decoded.model_dump() if "bridge" in name]
