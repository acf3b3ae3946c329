"""The register codec's multi-bit fields: a number packed into some bits of a shared word.

The lab rig carries the active payload id in bits 12-15 of its status register 0, next to
the button and drive bits; these tests pin down that the field and the bits around it
neither leak into each other nor accept what the field cannot hold.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from gateway.plc.maps import ModbusMap, RegisterBlock, RegisterEntry
from gateway.plc.register_codec import decode_block, encode_block
from gateway.plc.signal_names import signals_of_inputs
from gateway.profiles import load_profile
from tests.image_support import inputs as image_inputs

LAB_RIG = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"
STATUS_BITS = (
    "forward",
    "reverse",
    "estop_ok",
    "drive_ready",
    "drive_fault",
    "hoist_moving",
    "remote_enable",
)


def lab_inputs() -> RegisterBlock:
    modbus = load_profile(LAB_RIG).plc.modbus
    assert isinstance(modbus, ModbusMap)
    return modbus.inputs


def payload_field(bit: int = 12, bits: int = 4, address: int = 0) -> RegisterEntry:
    return RegisterEntry(signal="payload_id", address=address, type="bits", bit=bit, bits=bits)


@pytest.mark.parametrize("payload_id", range(16))
@pytest.mark.parametrize("status", [False, True], ids=["status-clear", "status-set"])
def test_the_lab_payload_field_round_trips_beside_the_status_bits(
    payload_id: int, status: bool
) -> None:
    block = lab_inputs()
    inputs = image_inputs(payload_id=payload_id, **dict.fromkeys(STATUS_BITS, status))
    words = encode_block(block, signals_of_inputs(inputs))
    assert words[0] == (payload_id << 12) | (0b111_1111 if status else 0)
    decoded = decode_block(block, words)
    assert decoded["payload_id"] == payload_id and isinstance(decoded["payload_id"], int)
    assert all(decoded[name] is status for name in STATUS_BITS)


def test_a_field_decodes_only_its_own_bits() -> None:
    block = RegisterBlock(start=0, count=1, entries=(payload_field(bit=4, bits=3),))
    assert decode_block(block, [0b1111_1111_1010_1111])["payload_id"] == 0b010


@pytest.mark.parametrize(("value", "raw"), [(16, 16), (-1, -1), (15.6, 16)])
def test_a_value_the_field_cannot_hold_is_refused(value: float, raw: int) -> None:
    block = lab_inputs()
    with pytest.raises(ValueError) as error:
        encode_block(block, signals_of_inputs(image_inputs()) | {"payload_id": value})
    assert str(error.value) == (
        f"'payload_id': {value} is {raw} in register units, outside 4-bit field [0, 15]"
    )


def test_a_field_overlapping_a_status_bit_is_refused() -> None:
    entries = (
        RegisterEntry(signal="remote_enable", address=0, type="bit", bit=13),
        payload_field(),
    )
    with pytest.raises(
        ValueError, match=r"'payload_id' overlaps 'remote_enable' \(register 0, bit 13\)"
    ):
        RegisterBlock(start=0, count=1, entries=entries).check("inputs", "inputs")


def test_a_word_over_a_field_is_refused() -> None:
    entries = (payload_field(address=1), RegisterEntry(signal="plc_heartbeat", address=1))
    with pytest.raises(ValueError, match=r"'plc_heartbeat' overlaps 'payload_id' \(register 1\)"):
        RegisterBlock(start=0, count=2, entries=entries).check("inputs", "inputs")


def test_an_overlap_in_a_profile_names_the_block_and_both_signals() -> None:
    inputs = lab_inputs().model_dump(mode="json")
    inputs["entries"].append(
        {"signal": "plc_heartbeat", "address": 0, "type": "bits", "bit": 14, "bits": 2}
    )
    with pytest.raises(ValidationError, match="inputs: 'plc_heartbeat' overlaps 'payload_id'"):
        ModbusMap(inputs=inputs, outputs=inputs | {"start": 10, "entries": []})


@pytest.mark.parametrize(
    ("fields", "words"),
    [
        ({"type": "bits", "bit": 12, "bits": 5}, "'bits': 5 bits from bit 12 end at bit 16"),
        ({"type": "bits", "bit": 12}, "'bits' (the field's width) is required for type 'bits'"),
        ({"type": "bits", "bits": 4}, "'bit' is required for types 'bit' and 'bits'"),
        ({"type": "uint16", "bits": 4}, "'bits' (the field's width) is required for type 'bits'"),
        ({"type": "bits", "bit": 0, "bits": 4, "invert": True}, "'invert' is for type 'bit'"),
        ({"type": "bits", "bit": 0, "bits": 0}, "bits"),
    ],
)
def test_a_malformed_field_is_refused_naming_the_key(fields: dict, words: str) -> None:
    with pytest.raises(ValidationError) as error:
        RegisterEntry(signal="payload_id", address=0, **fields)
    assert words in str(error.value)
