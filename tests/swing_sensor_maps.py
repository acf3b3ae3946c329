"""The bundled lab-rig maps with the soft-PLC's swing sensor mapped (``swing_angle_rad``).

The shipped maps carry no swing sensor, as the lab rig has none; the soft-PLC serves one on
every plane (``sim_plant.swing_sensor``) wherever a map puts the signal. These are the
entries docs/commissioning.md gives: over Modbus the trolley's at holding register 30 and
the bridge's at 41 (a free register of the bridge's input block), int16 in 0.001 deg;
over OPC UA ``Crane.Trolley.SwingAngle`` and ``Crane.Bridge.SwingAngle``, Double in deg.
The trolley's register lies outside its declared block 0..9 (registers 10..17 are the
outputs), so that block gives up ``start``/``count`` and its entries are read in the
fewest requests again: 0..9 and 30, one request more per cycle.
"""

from __future__ import annotations

import math
from typing import Any

from gateway.plc.maps import ModbusMap, OpcUaMap
from gateway.profiles import Profile

MDEG_RAD = math.radians(0.001)  # one raw unit of the int16 registers, rad
DEG_RAD = math.radians(1.0)
TROLLEY_REGISTER = 30
BRIDGE_REGISTER = 41
NODES = {"trolley": "Crane.Trolley.SwingAngle", "bridge": "Crane.Bridge.SwingAngle"}


def _modbus(modbus: ModbusMap) -> ModbusMap:
    data: dict[str, Any] = modbus.model_dump()
    inputs = data["inputs"]
    inputs["start"] = inputs["count"] = None
    trolley = {"signal": "swing_angle_rad", "address": TROLLEY_REGISTER}
    inputs["entries"] = [*inputs["entries"], trolley | {"type": "int16", "scale": MDEG_RAD}]
    bridge = data.get("bridge")
    if bridge is not None:
        entry = {"signal": "bridge_swing_angle_rad", "address": BRIDGE_REGISTER}
        own = bridge["inputs"]
        own["entries"] = [*own["entries"], entry | {"type": "int16", "scale": MDEG_RAD}]
    return ModbusMap.model_validate(data)


def _opcua(opcua: OpcUaMap, axes: tuple[str, ...]) -> OpcUaMap:
    data: dict[str, Any] = opcua.model_dump()
    for axis in axes:
        signal = "swing_angle_rad" if axis == "trolley" else f"{axis}_swing_angle_rad"
        entry = {"signal": signal, "node": NODES[axis], "type": "Double", "scale": DEG_RAD}
        data["inputs"] = [*data["inputs"], entry]
    return OpcUaMap.model_validate(data)


def with_swing_sensor(profile: Profile) -> Profile:
    """``profile`` (a bundled lab-rig one) with its swing sensors mapped, as above, and
    validated again (the extra request counts in its timing check)."""
    plc = profile.plc
    assert plc is not None, "a profile with a PLC map"
    if plc.modbus is not None:
        changed = plc.model_copy(update={"modbus": _modbus(plc.modbus)})
    else:
        assert plc.opcua is not None
        changed = plc.model_copy(update={"opcua": _opcua(plc.opcua, profile.axis_names)})
    return Profile.model_validate(profile.model_copy(update={"plc": changed}).model_dump())
