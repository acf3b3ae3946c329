"""The map-name parser: every signal of every kind, for the trolley and any other axis,
round-trips between its map name and its place in the process image, and a name that no
axis has is refused with the reason."""

from __future__ import annotations

import pytest

from gateway.plc.signal_names import (
    TROLLEY,
    Kind,
    SignalKey,
    axes_of,
    axis_fields,
    check_axis_name,
    crane_fields,
    inputs_from_signals,
    outputs_from_signals,
    parse,
    sensors_from_signals,
    signals_of_inputs,
    signals_of_outputs,
    signals_of_sensors,
    spell,
)

KINDS: tuple[Kind, ...] = ("inputs", "outputs", "sensors")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("axis", [TROLLEY, "bridge", "gantry2"])
def test_every_axis_signal_round_trips(kind: Kind, axis: str) -> None:
    for field in axis_fields(kind):
        name = spell(axis, field)
        assert parse(name, kind) == SignalKey(axis, field)


@pytest.mark.parametrize("kind", KINDS)
def test_the_cranes_own_signals_have_no_axis(kind: Kind) -> None:
    for field in crane_fields(kind):
        assert parse(field, kind) == SignalKey(None, field)


def test_the_trolley_keeps_its_one_axis_names() -> None:
    assert spell(TROLLEY, "forward") == "forward"
    assert spell(TROLLEY, "speed_mps") == "trolley_speed_mps"
    assert spell(TROLLEY, "position_m") == "trolley_position_m"
    assert spell("bridge", "speed_mps") == "bridge_speed_mps"
    assert parse("bridge_drive_ready", "inputs") == SignalKey("bridge", "drive_ready")
    assert parse("bridge_fault_reset", "outputs") == SignalKey("bridge", "fault_reset")


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("forward", "outputs"),  # an input's name among outputs
        ("trolley_forward", "inputs"),  # the trolley has one spelling
        ("speed_mps", "inputs"),  # the trolley's speed is trolley_speed_mps
        ("bridge_estop_ok", "inputs"),  # the e-stop is the crane's, not an axis's
        ("Bridge_forward", "inputs"),  # axis names are lower case
        ("my_axis_forward", "inputs"),  # no underscore in an axis name
        ("bridge_fault_reset_request", "inputs"),
    ],
)
def test_a_name_no_axis_has_is_refused(name: str, kind: Kind) -> None:
    with pytest.raises(ValueError, match=f"unknown signal '{name}'"):
        parse(name, kind)


@pytest.mark.parametrize("name", ["", "2nd", "a_b", "Bridge", "x-y"])
def test_an_axis_name_must_be_lower_case_letters_and_digits(name: str) -> None:
    with pytest.raises(ValueError, match="lower-case letters and digits"):
        check_axis_name(name)


def test_images_round_trip_through_map_names() -> None:
    values = {
        "estop_ok": True,
        "rope_length_m": 1.25,
        "forward": True,
        "trolley_speed_mps": 0.12,
        "bridge_reverse": True,
        "bridge_position_m": 3.5,
        "hoist2_speed_reference": 0.5,
    }
    image = inputs_from_signals(values)
    assert image.estop_ok and image.rope_length_m == 1.25
    assert set(image.axes) == {"trolley", "bridge", "hoist2"}
    assert image.axes["trolley"].forward and image.axes["trolley"].speed_mps == 0.12
    assert image.axes["bridge"].reverse and image.axes["bridge"].position_m == 3.5
    assert not image.axes["bridge"].forward  # what the map does not carry keeps its default
    assert image.axes["hoist2"].speed_reference == 0.5
    flat = signals_of_inputs(image)
    assert {name: flat[name] for name in values} == values
    outputs = outputs_from_signals({"heartbeat": 7, "run": True, "bridge_state": 3})
    assert signals_of_outputs(outputs)["bridge_state"] == 3 and outputs.axes["trolley"].run
    sensors = sensors_from_signals({"sim_time_s": 2.0, "bridge_theta1_rad": 0.01})
    assert signals_of_sensors(sensors)["bridge_theta1_rad"] == 0.01


def test_the_axes_of_a_map() -> None:
    names = ["estop_ok", "forward", "bridge_forward", "x1_reverse", "plc_heartbeat"]
    assert axes_of(names, "inputs") == {"trolley", "bridge", "x1"}
