"""What a profile says the cycle is built from: the PLC link, the encoder's full scale, and
whether the PLC or REST selects the payload.

Used by the cycle process (which builds them) and by the gateway (which answers REST from
the same facts). Each transport's link is imported only when a profile asks for it: a
Modbus crane's cycle process starts without loading the OPC UA stack.
"""

from __future__ import annotations

import math

from gateway.plc import register_codec
from gateway.plc.link import PlcLink
from gateway.plc.maps import ModbusMap
from gateway.profiles import Profile


def make_link(profile: Profile) -> PlcLink:
    """The PLC link the profile's transport asks for."""
    if profile.plc is None:
        raise ValueError(f"profile '{profile.name}' has no [plc] table: nothing to connect to")
    if profile.plc.transport == "modbus":
        from gateway.plc.modbus_link import ModbusLink

        assert profile.plc.modbus is not None
        return ModbusLink(profile.plc.modbus, profile.control)
    from gateway.plc.opcua_link import OpcUaLink

    assert profile.plc.opcua is not None
    return OpcUaLink(profile.plc.opcua, profile.control)


def rope_full_scale(profile: Profile) -> float:
    """The largest rope length the encoder's register or node can report (a stuck-at-max
    reading), over either transport; inf where the wire carries floating point."""
    plc = profile.plc
    if plc is None:
        return math.inf
    if plc.transport == "modbus" and plc.modbus is not None:
        for entry in plc.modbus.inputs.entries:
            if entry.signal == "rope_length_m":
                return register_codec.full_scale(entry)
    if plc.transport == "opcua" and plc.opcua is not None:
        from gateway.plc import opcua_codec  # imports asyncua: only for an OPC UA crane

        for node in plc.opcua.inputs:
            if node.signal == "rope_length_m":
                return opcua_codec.full_scale(node)
    return math.inf


def payload_from_plc(profile: Profile) -> bool:
    """Whether the PLC map carries the payload id (else REST selects the payload)."""
    plc = profile.plc
    if plc is None:
        return False
    link_map = plc.modbus if plc.transport == "modbus" else plc.opcua
    if link_map is None:
        return False
    entries = link_map.inputs.entries if isinstance(link_map, ModbusMap) else link_map.inputs
    return any(entry.signal == "payload_id" for entry in entries)
