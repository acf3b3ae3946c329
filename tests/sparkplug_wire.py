"""Sparkplug B payloads decoded from the protobuf wire format by hand, for the tests.

Independent of the product's encoder (pysparkplug over protobuf): a varint and field
reader and the field numbers of Eclipse Tahu's sparkplug_b.proto (Payload: 1 timestamp,
2 metrics, 3 seq; Metric: 1 name, 2 alias, 3 timestamp, 4 datatype, 5 is_historical,
7 is_null, 10 int_value, 11 long_value, 12 float_value, 13 double_value, 14 boolean_value,
15 string_value; the datatype codes of its DataType enum), so that an encoding mistake
shared by the product and its library would show here rather than decode back to itself.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

INT32, INT64, DOUBLE, BOOLEAN, STRING = 3, 4, 10, 11, 12

Value = bool | int | float | str | None


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        byte = buf[i]
        i += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, i
        shift += 7


def fields(buf: bytes) -> list[tuple[int, int | bytes]]:
    """(field number, value) in order: an int for varints, bytes for the rest."""
    out: list[tuple[int, int | bytes]] = []
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
            out.append((number, value))
        elif wire == 1:
            out.append((number, buf[i : i + 8]))
            i += 8
        elif wire == 2:
            size, i = _varint(buf, i)
            out.append((number, buf[i : i + size]))
            i += size
        elif wire == 5:
            out.append((number, buf[i : i + 4]))
            i += 4
        else:
            raise ValueError(f"wire type {wire} at byte {i}")
    return out


@dataclass
class WireMetric:
    name: str | None = None
    alias: int | None = None
    timestamp: int | None = None
    datatype: int | None = None
    is_historical: bool = False
    is_null: bool = False
    raw: int | bytes | None = None  # the value field as on the wire
    value_field: int | None = None

    def value(self, datatype: int | None = None) -> Value:
        """The value, read by ``datatype`` (a DDATA may leave it out: give the birth's)."""
        kind = self.datatype if self.datatype is not None else datatype
        raw = self.raw
        if self.is_null or raw is None:
            return None
        if self.value_field == 15:
            assert isinstance(raw, bytes)
            return raw.decode()
        if self.value_field == 13:
            assert isinstance(raw, bytes)
            return float(struct.unpack("<d", raw)[0])
        if self.value_field == 14:
            return bool(raw)
        assert isinstance(raw, int)
        if kind == INT32 and raw >= 2**31:
            return raw - 2**32
        if kind == INT64 and raw >= 2**63:
            return raw - 2**64
        return raw


@dataclass
class WirePayload:
    timestamp: int | None = None
    seq: int | None = None
    metrics: list[WireMetric] = field(default_factory=list)

    def by_name(self) -> dict[str, WireMetric]:
        return {m.name: m for m in self.metrics if m.name is not None}


def decode_metric(buf: bytes) -> WireMetric:
    metric = WireMetric()
    for number, value in fields(buf):
        if number == 1:
            assert isinstance(value, bytes)
            metric.name = value.decode()
        elif number == 2:
            assert isinstance(value, int)
            metric.alias = value
        elif number == 3:
            assert isinstance(value, int)
            metric.timestamp = value
        elif number == 4:
            assert isinstance(value, int)
            metric.datatype = value
        elif number == 5:
            metric.is_historical = bool(value)
        elif number == 7:
            metric.is_null = bool(value)
        elif 10 <= number <= 15:
            metric.raw, metric.value_field = value, number
    return metric


def decode_payload(buf: bytes) -> WirePayload:
    payload = WirePayload()
    for number, value in fields(buf):
        if number == 1:
            assert isinstance(value, int)
            payload.timestamp = value
        elif number == 2:
            assert isinstance(value, bytes)
            payload.metrics.append(decode_metric(value))
        elif number == 3:
            assert isinstance(value, int)
            payload.seq = value
    return payload


def _encode_varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _field(number: int, wire: int, body: bytes) -> bytes:
    return _encode_varint(number << 3 | wire) + body


def encode_command(timestamp: int, metrics: list[tuple[str, bool]]) -> bytes:
    """An NCMD / DCMD payload of boolean metrics by name, as a host would write it."""
    out = _field(1, 0, _encode_varint(timestamp))
    for name, value in metrics:
        raw = name.encode()
        metric = (
            _field(1, 2, _encode_varint(len(raw)) + raw)
            + _field(4, 0, _encode_varint(BOOLEAN))
            + _field(14, 0, _encode_varint(int(value)))
        )
        out += _field(2, 2, _encode_varint(len(metric)) + metric)
    return out
