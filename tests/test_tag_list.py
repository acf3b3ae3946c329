"""The tag list: every map entry as one row, numbered as the profile numbers it."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.plc.maps import ModbusMap
from gateway.plc.tag_list import Tag, tag_list, unit_of
from gateway.profiles import load_profile

ROOT = Path(__file__).resolve().parent.parent
FOREIGN = ROOT / "tests" / "profiles" / "warehouse-foreign-modbus.toml"


def _tags(path: Path) -> dict[tuple[str, str], Tag]:
    plc = load_profile(path).plc
    assert plc is not None
    return {(tag.direction, tag.signal): tag for tag in tag_list(plc.link_map)}


def test_the_foreign_map_lists_every_entry_numbered_as_its_documentation() -> None:
    plc = load_profile(FOREIGN).plc
    assert plc is not None and isinstance(plc.link_map, ModbusMap)
    tags = tag_list(plc.link_map)
    entries = sum(len(block.entries) for _, block in plc.link_map.all_blocks())
    assert len(tags) == entries == 32
    assert [t.direction for t in tags] == ["input"] * 17 + ["output"] * 10 + ["sensor"] * 5
    by_key = {(t.direction, t.signal): t for t in tags}

    rope = by_key[("input", "rope_length_m")]
    assert (rope.table, rope.address, rope.wire_address, rope.type) == ("input", "1", 0, "int16")
    assert (rope.raw, rope.value, rope.unit, rope.axis) == ((0, 27648), (0.0, 7.0), "m", None)
    assert rope.scale == pytest.approx(7.0 / 27648) and rope.offset == 0.0

    position = by_key[("input", "trolley_position_m")]
    assert (position.table, position.address, position.wire_address) == ("input", "30003", 2)
    assert (position.order, position.axis, position.unit) == ("CDAB", "trolley", "m")

    target = by_key[("input", "target_position_m")]
    assert (target.address, target.wire_address, target.scale, target.offset) == (
        "9",
        8,
        0.001,
        -5.0,
    )
    button = by_key[("input", "forward")]
    assert (button.table, button.address, button.wire_address, button.type) == (
        "discrete",
        "1",
        0,
        "bool",
    )
    assert button.unit is None and button.order is None

    setpoint = by_key[("output", "frequency_setpoint_hz")]
    assert (setpoint.table, setpoint.address, setpoint.wire_address) == ("holding", "40001", 0)
    assert (setpoint.unit, setpoint.order) == ("Hz", "CDAB")
    assert by_key[("output", "reverse")].table == "coil"
    assert by_key[("sensor", "hook_x_m")].order == "ABCD"  # the entry's own order wins


def test_a_zero_based_two_axis_map_names_each_axis_and_its_bits() -> None:
    tags = _tags(ROOT / "plc_profiles" / "lab-rig-2axis-modbus.toml")
    forward = tags[("input", "bridge_forward")]
    assert (forward.axis, forward.address, forward.wire_address) == ("bridge", "40", 40)
    assert (forward.type, forward.bit, forward.table) == ("bit", 0, "holding")
    assert tags[("input", "estop_ok")].axis is None
    assert tags[("output", "frequency_setpoint_hz")].scale == 0.01


def test_opc_ua_tags_carry_the_full_node_id() -> None:
    tags = _tags(ROOT / "plc_profiles" / "lab-rig-opcua.toml")
    rope = tags[("input", "rope_length_m")]
    assert rope.table == "node" and rope.wire_address is None
    assert rope.address == "nsu=urn:crane-gateway:softplc;s=Crane.Hoist.RopeLength"
    assert (rope.type, rope.unit) == ("Double", "m")
    assert tags[("input", "forward")].unit is None


def test_units_follow_the_signal_names() -> None:
    assert [unit_of(n, "float32") for n in ("a_mps", "b_hz", "c_rad", "d_m", "e_s", "f")] == [
        "m/s",
        "Hz",
        "rad",
        "m",
        "s",
        None,
    ]
