"""Every tag of a profile's PLC map, one row each, as an integrator checks them off.

The I/O checkout (``crane-gateway io check``), its CSV export and ``GET /api/v1/io`` all
list the same rows: what each signal is, where the PLC keeps it (numbered as the PLC's
documentation numbers it, and as it goes on the wire) and how its raw value becomes units.
The rows are derived from the validated map only, so they cannot disagree with what the
link reads and writes.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

from gateway.plc.maps import (
    ModbusMap,
    NodeEntry,
    OpcUaMap,
    RegisterEntry,
    Table,
    WordOrder,
    node_parts,
)
from gateway.plc.signal_names import Kind, parse

Direction = Literal["input", "output", "sensor"]
TagTable = Table | Literal["node"]
_DIRECTIONS: dict[Kind, Direction] = {"inputs": "input", "outputs": "output", "sensors": "sensor"}
# A signal's unit is the suffix of its name, as the map's contract spells it.
_UNITS: tuple[tuple[str, str], ...] = (
    ("_mps", "m/s"),
    ("_hz", "Hz"),
    ("_rad", "rad"),
    ("_deg", "deg"),
    ("_m", "m"),
    ("_s", "s"),
)


class Tag(BaseModel):
    """One map entry: a signal (or a constant word the gateway writes) and where it lives.

    ``axis`` is None for the crane's own signals (e-stop, heartbeat), else the axis name.
    ``address`` is the address as the profile numbers it (``address_base``, a "40001"-style
    reference where the profile wrote one; the NodeId for OPC UA), ``wire_address`` the
    0-based address a Modbus request carries (None for OPC UA). ``value = raw * scale +
    offset``; where the profile gave ``raw = [lo, hi]`` -> ``value = [lo, hi]`` those are
    stated too (a raw reading outside ``raw`` is implausible).
    """

    model_config = ConfigDict(frozen=True)

    signal: str
    direction: Direction
    axis: str | None
    table: TagTable
    address: str
    wire_address: int | None
    type: str
    order: WordOrder | None = None
    bit: int | None = None
    bits: int | None = None
    unit: str | None = None
    scale: float = 1.0
    offset: float = 0.0
    raw: tuple[float, float] | None = None
    value: tuple[float, float] | None = None
    invert: bool = False
    constant: int | None = None


def unit_of(signal: str, type_: str) -> str | None:
    """The engineering unit a signal's name states; None for bits and plain counts."""
    if type_ in ("bool", "bit", "Boolean"):
        return None
    return next((unit for suffix, unit in _UNITS if signal.endswith(suffix)), None)


def _axis(signal: str | None, kind: Kind) -> str | None:
    return None if signal is None else parse(signal, kind).axis


def _register_tag(entry: RegisterEntry, kind: Kind, modbus: ModbusMap) -> Tag:
    scale, offset = entry.linear
    return Tag(
        signal=entry.label,
        direction=_DIRECTIONS[kind],
        axis=_axis(entry.signal, kind),
        table=entry.table,
        address=str(entry.address),
        wire_address=entry.at,
        type=entry.type,
        order=(entry.order or modbus.default_order) if entry.width > 1 else None,
        bit=entry.bit,
        bits=entry.bits,
        unit=unit_of(entry.label, entry.type),
        scale=scale,
        offset=offset,
        raw=entry.raw,
        value=entry.value,
        invert=entry.invert,
        constant=entry.constant,
    )


def _node_tag(entry: NodeEntry, kind: Kind, opcua: OpcUaMap) -> Tag:
    uri, id_kind, ident = node_parts(entry.node)
    return Tag(
        signal=entry.signal,
        direction=_DIRECTIONS[kind],
        axis=_axis(entry.signal, kind),
        table="node",
        address=f"nsu={uri or opcua.namespace};{id_kind}={ident}",
        wire_address=None,
        type=entry.type,
        unit=unit_of(entry.signal, entry.type),
        scale=entry.scale,
    )


def modbus_tags(modbus: ModbusMap) -> list[Tag]:
    """The map's tags: inputs, then outputs, then sensors, each in the map's order."""
    blocks = (
        *(("inputs", block) for _, block in modbus.input_blocks()),
        *(("outputs", block) for _, block in modbus.output_blocks()),
        *(("sensors", block) for _, block in modbus.sensor_blocks()),
    )
    return [
        _register_tag(entry, kind, modbus)  # type: ignore[arg-type]
        for kind, block in blocks
        for entry in block.entries
    ]


def opcua_tags(opcua: OpcUaMap) -> list[Tag]:
    """The map's tags: inputs, then outputs, then sensors, each in the map's order; the
    address is the full NodeId, its namespace by URI."""
    groups: tuple[tuple[Kind, tuple[NodeEntry, ...]], ...] = (
        ("inputs", opcua.inputs),
        ("outputs", opcua.outputs),
        ("sensors", opcua.sensors),
    )
    return [_node_tag(entry, kind, opcua) for kind, entries in groups for entry in entries]


def tag_list(link_map: ModbusMap | OpcUaMap) -> list[Tag]:
    """Every entry of the map in use (``PlcConfig.link_map``), as one ``Tag`` each."""
    if isinstance(link_map, ModbusMap):
        return modbus_tags(link_map)
    return opcua_tags(link_map)
