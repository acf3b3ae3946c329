"""Convert process-image signals to and from OPC UA Variants according to the node map.

The gateway's client (``gateway.plc.opcua_link``) and the soft-PLC's server
(``sim_plant.opcua_server``) both go through these functions, so data types, scaling and
ranges cannot drift apart between the two ends (``register_codec`` does the same for Modbus).
``value_in_units = raw * scale``, as for registers.
"""

from __future__ import annotations

import base64
import math
import uuid
from collections.abc import Mapping

from asyncua import ua

from gateway.plc.maps import NODE_RANGES, NodeEntry, OpcUaMap, OpcUaType, node_parts
from gateway.plc.raw_values import scaled
from gateway.plc.signal_names import saturates

SignalValue = float | int | bool


def node_id(identifier: str | int, namespace: int) -> ua.NodeId:
    """``ua.NodeId(identifier, namespace)``, as asyncua itself builds them from plain values."""
    # asyncua annotates the fields with its binary codec's marker classes (ua.String, ua.Int16
    # ...) that no plain str or int is, though its own code passes plain ones throughout.
    return ua.NodeId(identifier, namespace)  # type: ignore[arg-type]


def entry_node_id(entry: NodeEntry, namespaces: Mapping[str, int], default: str) -> ua.NodeId:
    """``entry``'s NodeId on a server whose namespace indexes by URI are ``namespaces``
    (``default``: the map's namespace, for an entry that names none)."""
    uri, kind, ident = node_parts(entry.node)
    identifier: str | int | uuid.UUID | bytes = ident
    if kind == "i":
        identifier = int(ident)
    elif kind == "g":
        identifier = uuid.UUID(ident)
    elif kind == "b":
        identifier = base64.b64decode(ident)
    return ua.NodeId(identifier, namespaces[uri or default])  # type: ignore[arg-type]


def namespaces_of(opcua_map: OpcUaMap) -> set[str]:
    """Every namespace URI the map's nodes are in."""
    entries = (*opcua_map.inputs, *opcua_map.outputs, *opcua_map.sensors)
    named = {node_parts(entry.node)[0] for entry in entries}
    return {opcua_map.namespace} | {uri for uri in named if uri is not None}


VARIANT_TYPES: dict[OpcUaType, ua.VariantType] = {
    "Boolean": ua.VariantType.Boolean,
    "Double": ua.VariantType.Double,
    "Float": ua.VariantType.Float,
    "Int16": ua.VariantType.Int16,
    "UInt16": ua.VariantType.UInt16,
    "Int32": ua.VariantType.Int32,
    "UInt32": ua.VariantType.UInt32,
}


def data_type_id(entry: NodeEntry) -> ua.NodeId:
    """The DataType NodeId a node must declare for this entry (built-in types share ids)."""
    return node_id(VARIANT_TYPES[entry.type].value, 0)


def full_scale(entry: NodeEntry) -> float:
    """The largest value ``entry`` can carry, in units (inf for Double and Float): what a
    sensor stuck at its maximum reads."""
    bounds = NODE_RANGES.get(entry.type)
    return math.inf if bounds is None else bounds[1] * entry.scale


def to_variant(entry: NodeEntry, value: SignalValue) -> ua.Variant:
    """The typed Variant for a signal value; ValueError if the node's type cannot hold it.

    Servers reject a Variant whose type differs from the node's (BadTypeMismatch), so the
    type always comes from the map, never from the Python value. A report
    (``signals.SATURATING``) is written at the node's limit where it does not fit.
    """
    variant_type = VARIANT_TYPES[entry.type]
    if entry.type != "Boolean" and saturates(entry.signal):
        value = entry.saturated(value)
    if entry.type == "Boolean":
        return ua.Variant(bool(value), variant_type)
    if entry.type in ("Double", "Float"):
        return ua.Variant(scaled(entry.signal, value, entry.scale), variant_type)
    return ua.Variant(entry.raw_integer(value), variant_type)


def from_variant(entry: NodeEntry, variant: ua.Variant | None) -> SignalValue:
    """The signal value in engineering units; ValueError if the Variant has another type.

    A type mismatch usually means the map and the PLC disagree (Int16 served where UInt16
    is mapped flips the sign of large values), so it is an error, not a silent cast.
    """
    expected = VARIANT_TYPES[entry.type]
    if variant is None or variant.VariantType != expected:
        got = "nothing" if variant is None else variant.VariantType.name
        raise ValueError(f"'{entry.signal}' ({entry.node}): expected {entry.type}, got {got}")
    raw = variant.Value
    if entry.type == "Boolean":
        return bool(raw)
    if entry.type in ("Double", "Float"):
        return float(raw) * entry.scale
    return raw * entry.scale if entry.scale != 1.0 else int(raw)
