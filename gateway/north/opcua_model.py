"""One crane's OPC UA object, laid out after OPC 40020-1 (Cranes & Hoists), and its values.

Built in code after the specification, not imported from its NodeSet: the browse names
below that are the specification's were checked against the public
``Opc.Ua.CranesHoists.NodeSet2.xml`` (OPCFoundation/UA-Nodeset, OPC Foundation MIT
License 1.00; read, nothing copied), but the nodes are plain objects and variables of the
base types, not instances of ``CraneAxisType`` and its siblings: without those types a
client that checks TypeDefinitions sees our objects, and a later change may import the
NodeSet and instantiate them. Where a name is the specification's, its browse name is in
the namespace that defines it; our own are in ``NAMESPACE`` (``urn:crane-gateway:north``).

Under ``Objects/Cranes`` (ours), one object per crane, named by the site::

    <crane>                     ours   the crane (the spec's CraneMotionDeviceSystem)
      State, StateCode          ours   the gateway's state (IDLE, ..., FAULT) and its number
      FaultCode, FaultText      ours   the latched fault (0: none) and its text
      FaultAxis                 ours   the axis it came from ('' : shared or none)
      PresentCauses             ours   'code 4: drive fault (bridge)', one per cause present
      PresentCauseCodes         ours   their codes
      RopeLength                ours   m, as the PLC last reported it (NaN: none yet)
      PayloadId, PayloadName    ours   the payload the gateway plans for
      CycleRunning              ours   false while the control cycle's process is not running
      Stop(), Reset()           ours   methods (``gateway.north.opcua_north``)
      Fault                     ours   the fault alarm's ConditionId (``opcua_alarms``)
      Axes                      Robotics (OPC 40010-1)  one object per travel axis
        <axis>                  ours   'trolley', 'bridge' (the spec's <AxisIdentifier>)
          ParameterSet          DI
            CraneAxisFunction   CranesHoists  UInt16[]: [4] = ANTISWAY
            IsMoving            CranesHoists  not at rest
            State, StateCode    ours   the axis's state
            SetpointSpeed       ours   m/s, signed, what the gateway writes now
            TargetSpeed         ours   m/s, signed, where the running transition goes
            CruiseSpeed         ours   m/s, the payload's cruise speed on this axis
            Method              ours   the anti-sway method ('erl', 'zv-zv', ...)
            RopeLengthUsed      ours   m, the length the running transition was planned for
            SwingPayload, SwingHook, SwingAmplitude, SwingUncertainty
                                ours   deg, the sway observer's estimate in this plane
            SwingTrusted, SwingKnown
                                ours   the estimate's uncertainty is below the swing; a
                                       model to propagate exists (else it restarts at rest)
          Operational           DI     organizes the ParameterSet's live values
          Configuration         DI     organizes Method and CruiseSpeed
          ActualLoad            CranesHoists  organizes PayloadId, PayloadName (ours)

The specification's RatedSpeed and SpeedLimit* are not claimed: what the gateway knows is
the payload's cruise speed and the speed reference, not the axis's rating or limits.
Every variable is CurrentRead only: nothing written by a client reaches the crane.
"""

from __future__ import annotations

import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from asyncua import Node, Server, ua

from gateway.codes import GatewayState
from gateway.control.supervisor import AxisStatus
from gateway.plc.opcua_codec import node_id
from gateway.service import ServiceSnapshot

NAMESPACE = "urn:crane-gateway:north"
CRANES_HOISTS = "http://opcfoundation.org/UA/CranesHoists/"
ROBOTICS = "http://opcfoundation.org/UA/Robotics/"
DI = "http://opcfoundation.org/UA/DI/"
ANTISWAY = 4  # CraneAxisFunction: the axis's anti-sway function
AT_REST = frozenset({GatewayState.IDLE, GatewayState.FAULT, GatewayState.DISABLED})

Value = tuple[Any, ua.VariantType]
MethodCallback = Callable[..., Awaitable[Any]]


@dataclass(frozen=True)
class Namespaces:
    ours: int
    cranes_hoists: int
    robotics: int
    di: int

    @classmethod
    async def register(cls, server: Server) -> Namespaces:
        return cls(
            ours=await server.register_namespace(NAMESPACE),
            cranes_hoists=await server.register_namespace(CRANES_HOISTS),
            robotics=await server.register_namespace(ROBOTICS),
            di=await server.register_namespace(DI),
        )


@dataclass
class CraneNodes:
    """A crane's object and, by path ('State', 'Axes/trolley/IsMoving'), its variables."""

    crane: Node
    fault: Node
    stop: Node
    reset: Node
    variables: dict[str, Node] = field(default_factory=dict)


def crane_values(snapshot: ServiceSnapshot) -> dict[str, Value]:
    """Every variable's value in ``snapshot``, by the path ``CraneNodes.variables`` uses."""
    status = snapshot.supervisor
    rope = status.rope_length_m
    values: dict[str, Value] = {
        "State": (status.state.name, ua.VariantType.String),
        "StateCode": (int(status.state), ua.VariantType.Int32),
        "FaultCode": (int(status.fault), ua.VariantType.UInt16),
        "FaultText": (status.fault_text, ua.VariantType.String),
        "FaultAxis": (status.fault_axis or "", ua.VariantType.String),
        "PresentCauses": (
            [_cause_text(cause.code, cause.text, cause.axes) for cause in status.present],
            ua.VariantType.String,
        ),
        "PresentCauseCodes": ([int(c.code) for c in status.present], ua.VariantType.UInt16),
        "RopeLength": (math.nan if rope is None else rope, ua.VariantType.Double),
        "PayloadId": (status.payload_id, ua.VariantType.Int32),
        "PayloadName": (status.payload_name, ua.VariantType.String),
        "CycleRunning": (snapshot.process.running, ua.VariantType.Boolean),
    }
    for name, axis in status.axes.items():
        for key, value in _axis_values(axis, status.payload_id, status.payload_name).items():
            values[f"Axes/{name}/{key}"] = value
    return values


def _cause_text(code: int, text: str, axes: tuple[str, ...]) -> str:
    where = f" ({', '.join(axes)})" if axes else ""
    return f"code {code}: {text}{where}"


def _axis_values(axis: AxisStatus, payload_id: int, payload_name: str) -> dict[str, Value]:
    sway = axis.sway
    used = axis.rope_length_used_m
    double = ua.VariantType.Double
    boolean = ua.VariantType.Boolean
    return {
        "CraneAxisFunction": ([ANTISWAY], ua.VariantType.UInt16),
        "IsMoving": (axis.state not in AT_REST, boolean),
        "State": (axis.state.name, ua.VariantType.String),
        "StateCode": (int(axis.state), ua.VariantType.Int32),
        "SetpointSpeed": (axis.setpoint_mps, double),
        "TargetSpeed": (axis.target_mps, double),
        "CruiseSpeed": (axis.v_max_mps, double),
        "Method": (axis.method, ua.VariantType.String),
        "RopeLengthUsed": (math.nan if used is None else used, double),
        "SwingPayload": (sway.payload_deg, double),
        "SwingHook": (sway.hook_deg, double),
        "SwingAmplitude": (sway.amplitude_deg, double),
        "SwingUncertainty": (sway.uncertainty_deg, double),
        "SwingTrusted": (sway.trusted, boolean),
        "SwingKnown": (sway.known, boolean),
        "PayloadId": (payload_id, ua.VariantType.Int32),
        "PayloadName": (payload_name, ua.VariantType.String),
    }


# Which namespace each axis variable's browse name is in, and which group organizes it.
_SPEC_AXIS_NAMES = frozenset({"CraneAxisFunction", "IsMoving"})
_CONFIGURATION = ("Method", "CruiseSpeed")
_ACTUAL_LOAD = ("PayloadId", "PayloadName")


async def add_crane(
    parent: Node,
    ns: Namespaces,
    name: str,
    snapshot: ServiceSnapshot,
    stop: MethodCallback,
    reset: MethodCallback,
) -> CraneNodes:
    """The crane's object under ``parent`` with its variables at ``snapshot``'s values.

    Node ids are strings in our namespace, the browse path from the Cranes folder
    ('Cranes/bay1/Axes/trolley/SetpointSpeed'): stable across restarts, so a client may
    keep them.
    """
    values = crane_values(snapshot)
    crane = await parent.add_object(_id(ns, name), ua.QualifiedName(name, ns.ours))
    nodes = CraneNodes(
        crane=crane,
        fault=await crane.add_object(_id(ns, f"{name}/Fault"), ua.QualifiedName("Fault", ns.ours)),
        stop=await crane.add_method(
            _id(ns, f"{name}/Stop"), ua.QualifiedName("Stop", ns.ours), stop, [], []
        ),
        reset=await crane.add_method(
            _id(ns, f"{name}/Reset"), ua.QualifiedName("Reset", ns.ours), reset, [], []
        ),
    )
    for key, value in values.items():
        if not key.startswith("Axes/"):
            nodes.variables[key] = await _variable(crane, ns, ns.ours, f"{name}/{key}", value)
    axes = await crane.add_folder(_id(ns, f"{name}/Axes"), ua.QualifiedName("Axes", ns.robotics))
    for axis in snapshot.supervisor.axes:
        await _add_axis(axes, ns, name, axis, values, nodes)
    return nodes


async def _add_axis(
    axes: Node, ns: Namespaces, crane: str, axis: str, values: dict[str, Value], nodes: CraneNodes
) -> None:
    base = f"{crane}/Axes/{axis}"
    obj = await axes.add_object(_id(ns, base), ua.QualifiedName(axis, ns.ours))
    parameters = await obj.add_object(
        _id(ns, f"{base}/ParameterSet"), ua.QualifiedName("ParameterSet", ns.di)
    )
    groups = {
        "Operational": await obj.add_object(
            _id(ns, f"{base}/Operational"), ua.QualifiedName("Operational", ns.di)
        ),
        "Configuration": await obj.add_object(
            _id(ns, f"{base}/Configuration"), ua.QualifiedName("Configuration", ns.di)
        ),
        "ActualLoad": await obj.add_object(
            _id(ns, f"{base}/ActualLoad"), ua.QualifiedName("ActualLoad", ns.cranes_hoists)
        ),
    }
    prefix = f"Axes/{axis}/"
    for key, value in values.items():
        if not key.startswith(prefix):
            continue
        short = key.removeprefix(prefix)
        where = ns.cranes_hoists if short in _SPEC_AXIS_NAMES else ns.ours
        variable = await _variable(parameters, ns, where, f"{base}/{short}", value, short)
        nodes.variables[key] = variable
        group = (
            "Configuration"
            if short in _CONFIGURATION
            else "ActualLoad"
            if short in _ACTUAL_LOAD
            else "Operational"
        )
        await groups[group].add_reference(variable.nodeid, ua.ObjectIds.Organizes)


async def _variable(
    parent: Node, ns: Namespaces, name_ns: int, path: str, value: Value, name: str | None = None
) -> Node:
    """A read-only variable (asyncua's default access level is CurrentRead only)."""
    browse = ua.QualifiedName(name or path.rsplit("/", 1)[-1], name_ns)
    return await parent.add_variable(_id(ns, path), browse, ua.Variant(value[0], value[1]))


def _id(ns: Namespaces, path: str) -> ua.NodeId:
    return node_id(f"Cranes/{path}", ns.ours)
