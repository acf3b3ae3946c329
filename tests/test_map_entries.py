"""Map entries as integrators write them: tables, types, byte orders, scaling, address forms.

Each case states the words or bits a PLC would hold and checks both directions of the codec
against them, so a swapped byte or an off-by-one address cannot hide behind a round trip.
The derived requests (``gateway.plc.modbus_requests``) are checked against the fewest a
Modbus client needs, and the warehouse profile's rope reading beyond its 4-20 mA range
against the supervisor's rope-implausible fault.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from gateway.codes import FaultCode
from gateway.control.from_profile import rope_full_scale
from gateway.control.supervisor import Supervisor
from gateway.plc.maps import ModbusMap, NodeEntry, RegisterEntry
from gateway.plc.modbus_requests import (
    Request,
    input_reads,
    output_writes,
    requests_per_cycle,
    sensor_reads,
)
from gateway.plc.opcua_codec import to_variant
from gateway.plc.register_codec import decode, encode, full_scale
from gateway.profiles import ProfileError, load_profile, parse_profile
from tests.image_support import as_map, inputs

WAREHOUSE = Path(__file__).resolve().parent / "profiles" / "warehouse-foreign-modbus.toml"
LAB_RIG = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"


def entry(**fields: Any) -> RegisterEntry:
    return RegisterEntry.model_validate({"signal": "rope_length_m", "address": 0, **fields})


def words_of(one: RegisterEntry, value: float, order: str = "ABCD") -> list[int]:
    data = encode((one,), one.table, one.at, one.width, {"rope_length_m": value}, order)  # type: ignore[arg-type]
    return [int(word) for word in data]


def value_of(one: RegisterEntry, data: list[int], order: str = "ABCD") -> float | int | bool:
    return decode((one,), one.at, data, order)["rope_length_m"]  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kind", "value", "orders"),
    [
        (
            "uint32",
            0x11223344,
            {
                "ABCD": [0x1122, 0x3344],
                "CDAB": [0x3344, 0x1122],
                "BADC": [0x2211, 0x4433],
                "DCBA": [0x4433, 0x2211],
            },
        ),
        (
            "int32",
            -2,
            {
                "ABCD": [0xFFFF, 0xFFFE],
                "CDAB": [0xFFFE, 0xFFFF],
                "BADC": [0xFFFF, 0xFEFF],
                "DCBA": [0xFEFF, 0xFFFF],
            },
        ),
        (
            "float32",
            1.5,  # 0x3FC00000
            {
                "ABCD": [0x3FC0, 0x0000],
                "CDAB": [0x0000, 0x3FC0],
                "BADC": [0xC03F, 0x0000],
                "DCBA": [0x0000, 0xC03F],
            },
        ),
        (
            "uint64",
            0x1122334455667788,
            {
                "ABCD": [0x1122, 0x3344, 0x5566, 0x7788],
                "CDAB": [0x7788, 0x5566, 0x3344, 0x1122],
                "BADC": [0x2211, 0x4433, 0x6655, 0x8877],
                "DCBA": [0x8877, 0x6655, 0x4433, 0x2211],
            },
        ),
        ("int64", -1, dict.fromkeys(("ABCD", "CDAB", "BADC", "DCBA"), [0xFFFF] * 4)),
        (
            "float64",
            -2.0,  # 0xC000000000000000
            {
                "ABCD": [0xC000, 0, 0, 0],
                "CDAB": [0, 0, 0, 0xC000],
                "BADC": [0x00C0, 0, 0, 0],
                "DCBA": [0, 0, 0, 0x00C0],
            },
        ),
    ],
)
def test_every_wide_type_in_every_byte_order(
    kind: str, value: float, orders: dict[str, list[int]]
) -> None:
    for order, words in orders.items():
        by_entry = entry(type=kind, order=order)
        assert words_of(by_entry, value, "ABCD") == words, (kind, order)  # the entry's own
        assert value_of(by_entry, words, "ABCD") == value
        by_map = entry(type=kind)
        assert words_of(by_map, value, order) == words  # the map's word_order
        assert value_of(by_map, words, order) == value


@pytest.mark.parametrize(
    ("kind", "value", "word"),
    [("uint16", 65535, 0xFFFF), ("int16", -32768, 0x8000), ("int16", -1, 0xFFFF)],
)
def test_one_word_types(kind: str, value: int, word: int) -> None:
    one = entry(type=kind)
    assert words_of(one, value) == [word]
    assert value_of(one, [word]) == value


def test_order_is_for_wide_types_only() -> None:
    with pytest.raises(ValidationError, match="'rope_length_m': 'order' is for 32- and 64-bit"):
        entry(type="int16", order="CDAB")


def test_scale_and_offset() -> None:
    one = entry(type="int16", scale=0.01, offset=-5.0)
    assert value_of(one, [1000]) == pytest.approx(5.0)
    assert value_of(one, [0xFFFF]) == pytest.approx(-5.01)
    assert words_of(one, -4.0) == [100]


def test_raw_and_value_read_a_4_20_ma_card_and_never_clamp() -> None:
    """Siemens counts: 0 at 4 mA, 27 648 at 20 mA, for 0..7 m; over- and underrange
    counts (a broken wire reads negative) decode as NaN, an implausible reading."""
    one = entry(type="int16", raw=[0, 27648], value=[0.0, 7.0])
    assert value_of(one, [0]) == 0.0
    assert value_of(one, [27648]) == pytest.approx(7.0)
    assert value_of(one, [13824]) == pytest.approx(3.5)
    assert math.isnan(value_of(one, [27649]))
    assert math.isnan(value_of(one, [0xFFFF]))  # -1 counts
    assert words_of(one, 3.5) == [13824]
    with pytest.raises(
        ValueError,
        match=r"'rope_length_m': 7.5 is 29623 in register units, outside raw range \[0, 27648\]",
    ):
        words_of(one, 7.5)
    assert full_scale(one) == math.inf  # every raw value beyond the range is NaN already


def test_raw_value_against_a_falling_line_and_a_float_raw() -> None:
    falling = entry(type="uint16", raw=[0, 32000], value=[10.0, 0.0])
    assert value_of(falling, [8000]) == pytest.approx(7.5)
    assert words_of(falling, 2.5) == [24000]
    floats = entry(type="float32", raw=[4.0, 20.0], value=[0.0, 8.0])  # mA as a float
    assert value_of(floats, words_of(floats, 6.0)) == pytest.approx(6.0)
    assert math.isnan(value_of(floats, [0x4000, 0]))  # 2.0 mA: below the range
    with pytest.raises(ValueError, match="outside"):
        words_of(floats, 9.0)


@pytest.mark.parametrize(
    ("fields", "words"),
    [
        ({"type": "uint16", "raw": [0, 10]}, "'raw' and 'value' go together"),
        ({"type": "uint16", "raw": [0, 10], "value": [0, 1], "scale": 0.1}, "not both"),
        ({"type": "uint16", "raw": [10, 0], "value": [0, 1]}, "lo must be below hi"),
        ({"type": "uint16", "raw": [0, 10], "value": [1, 1]}, "lo and hi must differ"),
        ({"type": "bit", "bit": 0, "scale": 0.1}, "a 'bit' entry is not scaled"),
        ({"table": "coil", "type": "uint16"}, "coils and discrete inputs hold type 'bool'"),
        ({"type": "bool"}, "coils and discrete inputs hold type 'bool'"),
        ({"address": "40001", "table": "input"}, "is a holding register, but table = 'input'"),
        ({"address": "50001"}, "a reference is five or six digits with the table first"),
        ({"address": 65535, "type": "uint32"}, "address 65535 is outside 0..65534"),
    ],
)
def test_a_malformed_entry_is_refused_naming_it(fields: dict[str, Any], words: str) -> None:
    with pytest.raises(ValidationError) as error:
        entry(**fields)
    assert words in str(error.value)


@pytest.mark.parametrize(
    ("address", "table", "at"),
    [
        ("00001", "coil", 0),
        ("10016", "discrete", 15),
        ("30001", "input", 0),
        ("40001", "holding", 0),
        ("465536", "holding", 65535),
        ("300100", "input", 99),
    ],
)
def test_a_reference_names_its_table_and_counts_from_1(address: str, table: str, at: int) -> None:
    one = RegisterEntry.model_validate(
        {"signal": "forward", "address": address}
        | ({"type": "uint16"} if table in ("input", "holding") else {})
    )
    assert (one.table, one.at) == (table, at)


def _map(base: int, entries: list[dict[str, Any]], **fields: Any) -> ModbusMap:
    return ModbusMap.model_validate(
        {"address_base": base, "inputs": {"entries": entries}, "outputs": {"entries": []}} | fields
    )


def test_address_base_1_numbers_every_table_from_1() -> None:
    modbus = _map(
        1,
        [
            {"signal": "forward", "table": "discrete", "address": 1},
            {"signal": "rope_length_m", "table": "input", "address": 1, "scale": 0.001},
            {"signal": "plc_heartbeat", "address": 1},
        ],
    )
    assert [(e.table, e.at) for e in modbus.inputs.entries] == [
        ("discrete", 0),
        ("input", 0),
        ("holding", 0),
    ]
    with pytest.raises(ValidationError, match=r"address 0 is outside 1\.\.65536"):
        _map(1, [{"signal": "plc_heartbeat", "address": 0}])
    dumped = modbus.model_dump()
    assert ModbusMap.model_validate(dumped) == modbus  # numbered the same when read back


def test_outputs_only_in_writable_tables() -> None:
    with pytest.raises(ValidationError, match="'run' is an output in the discrete inputs"):
        ModbusMap.model_validate(
            {
                "inputs": {"entries": []},
                "outputs": {"entries": [{"signal": "run", "table": "discrete", "address": 0}]},
            }
        )


def test_entries_of_two_blocks_on_one_address_are_refused() -> None:
    with pytest.raises(
        ValidationError, match=r"'heartbeat' overlaps 'plc_heartbeat' \(register 5\)"
    ):
        ModbusMap.model_validate(
            {
                "inputs": {"entries": [{"signal": "plc_heartbeat", "address": 5}]},
                "outputs": {"entries": [{"signal": "heartbeat", "address": 5}]},
            }
        )
    ModbusMap.model_validate(  # the same number in another table is another address
        {
            "inputs": {"entries": [{"signal": "plc_heartbeat", "table": "input", "address": 5}]},
            "outputs": {"entries": [{"signal": "heartbeat", "address": 5}]},
        }
    )


def _spans(requests: tuple[Request, ...]) -> list[tuple[str, int, int]]:
    return [(r.table, r.start, r.count) for r in requests]


def test_reads_merge_gaps_up_to_max_gap_and_split_at_the_protocol_limits() -> None:
    entries = [
        {"signal": "plc_heartbeat", "address": 0},
        {"signal": "drive_frequency_hz", "address": 3, "type": "int16", "scale": 0.01},
        {"signal": "trolley_speed_mps", "address": 200, "type": "int16", "scale": 0.001},
    ]
    assert _spans(input_reads(_map(0, entries, max_gap=2))) == [
        ("holding", 0, 4),  # the gap of 2 (registers 1, 2) read with them
        ("holding", 200, 1),
    ]
    assert _spans(input_reads(_map(0, entries, max_gap=0))) == [
        ("holding", 0, 1),
        ("holding", 3, 1),
        ("holding", 200, 1),
    ]
    far = [{"signal": "plc_heartbeat", "address": 0}, {"signal": "speed_reference", "address": 124}]
    assert _spans(input_reads(_map(0, far, max_gap=124))) == [("holding", 0, 125)]
    further = [far[0], {"signal": "speed_reference", "address": 125}]
    assert len(input_reads(_map(0, further, max_gap=124))) == 2  # 126 registers: two reads
    coils = [{"table": "coil", "address": 100 * k, "constant": 0} for k in range(25)]
    assert _spans(input_reads(_map(0, coils, max_gap=124))) == [
        ("coil", 0, 1901),  # the next coil, 2000, would make it 2 001 bits: beyond one read
        ("coil", 2000, 401),
    ]


def test_the_warehouse_map_costs_its_requests() -> None:
    modbus = load_profile(WAREHOUSE).plc.modbus
    assert modbus is not None
    assert _spans(input_reads(modbus)) == [("discrete", 0, 13), ("input", 0, 10)]
    assert _spans(output_writes(modbus)) == [("holding", 0, 6), ("coil", 0, 5)]  # heartbeat first
    assert _spans(sensor_reads(modbus)) == [("input", 100, 10)]
    assert requests_per_cycle(modbus) == 2 + 5 + 6  # write = "single": FC5 / FC6 each
    multiple = modbus.model_copy(update={"write": "multiple"})
    assert requests_per_cycle(multiple) == 4


def test_todays_maps_keep_their_blocks() -> None:
    modbus = load_profile(LAB_RIG).plc.modbus
    assert modbus is not None
    assert [(r.what, r.start, r.count) for r in input_reads(modbus)] == [("read inputs", 0, 10)]
    assert [(r.what, r.start, r.count) for r in output_writes(modbus)] == [("write outputs", 10, 8)]


def test_too_many_requests_for_the_link_loss_time_are_refused() -> None:
    data = tomllib.loads(WAREHOUSE.read_text(encoding="utf-8"))
    data["control"]["request_timeout_s"] = 0.012  # 13 requests: 0.156 s
    with pytest.raises(ProfileError, match="the map costs 13 requests a cycle"):
        parse_profile(data)
    data["plc"]["modbus"]["write"] = "multiple"  # 4 requests: 0.048 s
    parse_profile(data)


def test_a_rope_reading_beyond_its_4_20_ma_range_is_the_rope_implausible_fault() -> None:
    profile = load_profile(WAREHOUSE)
    modbus = profile.plc.modbus
    assert modbus is not None
    rope_read = next(r for r in input_reads(modbus) if r.table == "input")
    base = dict(estop_ok=True, drive_ready=True, remote_enable=True)
    for counts, fault in ((11850, FaultCode.NONE), (27700, FaultCode.ROPE_IMPLAUSIBLE)):
        supervisor = Supervisor(profile, rope_full_scale(profile))
        words = [0] * rope_read.count
        words[0] = counts  # 11 850 counts = 3.0 m; 27 700 is over 20 mA
        rope = rope_read.decode(words, modbus.default_order)["rope_length_m"]
        for k in range(30):  # at rest, then forward pressed
            image = inputs(rope_length_m=rope, plc_heartbeat=k, forward=k >= 10, **base)
            out = as_map(supervisor.step(k * 0.02, image))
        assert (out.fault_code, out.run) == (fault, fault is FaultCode.NONE), (counts, rope)


def test_a_report_saturates_where_a_command_is_refused() -> None:
    """The swing estimate is written at its register's limit; a setpoint that does not fit
    its register stops the write (ValueError), as before."""
    estimate = RegisterEntry(signal="swing_estimate_deg", address=16, type="uint16", scale=0.01)
    for value, raw in ((1.234, 123), (655.35, 65535), (700.0, 65535), (math.nan, 65535)):
        assert encode([estimate], "holding", 16, 1, {"swing_estimate_deg": value}, "ABCD") == [raw]
    assert encode([estimate], "holding", 16, 1, {"swing_estimate_deg": -3.0}, "ABCD") == [0]
    signed = RegisterEntry(signal="bridge_swing_estimate_deg", address=0, type="int16", scale=0.1)
    assert encode([signed], "holding", 0, 1, {signed.label: -1e9}, "ABCD") == [0x8000]
    counts = RegisterEntry(
        signal="swing_estimate_deg", address=0, type="uint16", raw=(0, 27648), value=(0, 90)
    )
    assert encode([counts], "holding", 0, 1, {counts.label: 100.0}, "ABCD") == [27648]
    setpoint = RegisterEntry(signal="frequency_setpoint_hz", address=10, scale=0.01)
    with pytest.raises(ValueError, match="outside uint16"):
        encode([setpoint], "holding", 10, 1, {"frequency_setpoint_hz": 700.0}, "ABCD")


def test_the_lab_maps_carry_settle_and_the_estimate_where_the_design_says() -> None:
    for name in ("lab-rig-modbus", "lab-rig-2axis-modbus", "industrial-example-modbus"):
        modbus = load_profile(LAB_RIG.with_name(f"{name}.toml")).plc.modbus
        assert modbus is not None
        entries = {e.signal: e for _, b in modbus.all_blocks() for e in b.entries}
        settle, estimate = entries["settle_request"], entries["swing_estimate_deg"]
        assert (settle.at, settle.type, settle.bit) == (0, "bit", 10)
        assert (estimate.at, estimate.type, estimate.scale) == (16, "uint16", 0.01)
        if "present_causes" in entries:
            assert entries["present_causes"].at == 17
        if "bridge_swing_estimate_deg" in entries:
            assert entries["bridge_swing_estimate_deg"].at == 56
        assert "swing_angle_rad" not in entries, "the lab rig has no swing sensor"


def test_a_report_saturates_on_an_integer_node_too() -> None:
    node = NodeEntry(signal="swing_estimate_deg", node="Gw.Swing", type="UInt16", scale=0.01)
    assert [to_variant(node, v).Value for v in (1.23, 700.0, math.nan, -1.0)] == [
        123,
        65535,
        65535,
        0,
    ]
    assert to_variant(NodeEntry(signal="swing_estimate_deg", node="Gw.S"), 700.0).Value == 700.0
    setpoint = NodeEntry(signal="frequency_setpoint_hz", node="Gw.F", type="UInt16", scale=0.01)
    with pytest.raises(ValueError, match="outside UInt16"):
        to_variant(setpoint, 700.0)
