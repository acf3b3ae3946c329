"""The soft-PLC's OPC UA server: the process image as the map's nodes, on real sockets.

Every node is created with exactly the map's NodeId and data type: numeric (``i=``),
string (``s=`` or plain), GUID (``g=``) or opaque (``b=``), in the map's namespace or in
the one it names by URI (``nsu=...;``); every such URI is registered, so a foreign
layout's map runs hardware-in-the-loop as written. A string node sits inside folders
taken from its dotted name (``Crane.Buttons.Forward`` lives in ``Crane/Buttons``), so a
browsing client sees the same tree a PLC would offer; a node of another kind, whose
identifier carries no path, sits directly under Objects, browsed by its signal's name.

Input and sensor nodes are read-only for clients; the plant loop copies the image into them
with ``publish()`` at its own rate. Output nodes are writable; each Write service call that
touches them hands the complete output set to ``ProcessImage.accept_outputs`` once, through
asyncua's PostWrite server callback. That callback runs once per Write request (not per
node), after the values are stored and before the response is sent, so the PLC watchdog
counts gateway writes exactly and a client sees its write applied when the call returns.
A Write to output nodes is first judged by the ownership rule (`sim_plant.opcua_access`:
one session owns them while its heartbeat moves; others get BadUserAccessDenied). When the
PLC has made its outputs safe, the output nodes are rewritten with the safe values at the
next ``publish()`` or before the next output write is judged, whichever comes first.

Building asyncua's standard address space takes about a second of CPU and hundreds of
thousands of objects: start servers before the plant loop, and in a process that runs one
call ``gc.freeze()`` afterwards, since a full collection over them pauses the loop 50-100 ms.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from datetime import UTC, datetime

from asyncua import Server, ua
from asyncua.common.callback import CallbackService, CallbackType, ServerItemCallback
from asyncua.common.node import Node
from asyncua.crypto import uacrypto
from pydantic import ValidationError

from gateway.plc.maps import NodeEntry, OpcUaMap, node_parts
from gateway.plc.opcua_codec import (
    SignalValue,
    entry_node_id,
    from_variant,
    namespaces_of,
    node_id,
    to_variant,
)
from gateway.plc.signal_names import Kind, SignalValues, axes_of, outputs_from_signals
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from sim_plant.opcua_access import OutputGate, PlcInternalServer
from sim_plant.opcua_security import SERVER_APPLICATION_URI, ServerSecurity, SoftPlcUserManager
from sim_plant.process_image import ProcessImage, map_values
from sim_plant.server_handle import StopOnExit

_logger = logging.getLogger(__name__)


class SoftPlcOpcUaServer(StopOnExit):
    """A running soft-PLC OPC UA server; use ``serve_opcua`` to create one."""

    def __init__(
        self,
        server: Server,
        image: ProcessImage,
        opcua_map: OpcUaMap,
        namespaces: dict[str, int],
        security: ServerSecurity | None = None,
    ) -> None:
        """``namespaces``: the index of each namespace URI the map's nodes are in."""
        self.server = server
        self.namespace_index = namespaces[opcua_map.namespace]
        self.endpoint = server.endpoint.geturl()
        self._image = image

        def nodeid(entry: NodeEntry) -> ua.NodeId:
            return entry_node_id(entry, namespaces, opcua_map.namespace)

        self._published = [
            (entry, nodeid(entry), source)
            for entries, source in ((opcua_map.inputs, "inputs"), (opcua_map.sensors, "sensors"))
            for entry in entries
        ]
        self._axes = map_axes(opcua_map)
        self._outputs = [(entry, nodeid(entry)) for entry in opcua_map.outputs]
        self._output_ids = {nodeid for _, nodeid in self._outputs}
        self._last: dict[ua.NodeId, SignalValue] = {}
        self._safe_outs = image.safe_outs
        heartbeat = [
            (nodeid, ua.VariantType[entry.type])
            for entry, nodeid in self._outputs
            if entry.signal == "heartbeat"
        ]
        if not heartbeat:
            raise ValueError(f"map {opcua_map.namespace}: no output node for the heartbeat")
        users = None if security is None or not security.users else security.owners()
        # the ownership rule for the output nodes (users: None, any session may own them)
        self.gate = OutputGate(image, self._output_ids, *heartbeat[0], users, self.write_safe)

    async def write_safe(self) -> None:
        """The output nodes with the image's outputs, once after each time the PLC made them
        safe (``ProcessImage.go_safe``); server-side, so no PostWrite and no accept."""
        if self._image.safe_outs == self._safe_outs:
            return
        self._safe_outs = self._image.safe_outs
        values = image_values(self._image, "outputs", self._axes["outputs"])
        for entry, nodeid in self._outputs:
            value = ua.DataValue(to_variant(entry, values[entry.signal]))
            await self.server.write_attribute_value(nodeid, value)

    async def publish(self) -> None:
        """Copy the image's inputs and sensors into their nodes.

        Unchanged values are skipped, so a fast plant loop costs little and subscribers are
        notified of real changes only. Writes go straight to the address space, bypassing
        the client-facing access checks and the PostWrite hook. Safe outputs the PLC wrote
        since the last call are written to their nodes too.
        """
        await self.write_safe()
        now = datetime.now(UTC)
        values = {
            source: image_values(self._image, source, self._axes[source])
            for source in ("inputs", "sensors")
        }
        for entry, nodeid, source in self._published:
            reading = values[source].get(entry.signal)
            if reading is None:
                continue  # a sensor not sampled yet: the node keeps what it has
            variant = to_variant(entry, reading)
            if self._last.get(nodeid) == variant.Value:
                continue
            # a plain datetime, as asyncua passes itself (its ua.DateTime: a codec marker class)
            value = ua.DataValue(variant, SourceTimestamp=now, ServerTimestamp=now)  # type: ignore[arg-type]
            await self.server.write_attribute_value(nodeid, value)
            self._last[nodeid] = variant.Value

    def on_write(self, event: ServerItemCallback, _service: CallbackService) -> None:
        """PostWrite hook: one ``accept_outputs`` per client Write that changed an output."""
        if not event.is_external:
            return
        written = zip(event.request_params.NodesToWrite, event.response_params, strict=True)
        if not any(
            item.NodeId in self._output_ids and status.is_good() for item, status in written
        ):
            return
        try:
            outputs = outputs_from_signals(self._read_outputs())
        except (ValueError, ValidationError) as error:
            _logger.warning("output nodes do not form a valid output set: %s", error)
            return
        self._image.accept_outputs(outputs)

    def _read_outputs(self) -> dict[str, SignalValue]:
        return {
            entry.signal: from_variant(entry, self.server.read_attribute_value(nodeid).Value)
            for entry, nodeid in self._outputs
        }

    async def stop(self) -> None:
        """Close client connections and the listening socket."""
        await self.server.stop()
        self.gate.log.flush()


async def _folder(parent: Node, path: str, ns: int, folders: dict[tuple[int, str], Node]) -> Node:
    """The folder for a dotted path in namespace ``ns``, creating it and its parents once."""
    if (ns, path) in folders:
        return folders[ns, path]
    head, _, leaf = path.rpartition(".")
    above = await _folder(parent, head, ns, folders) if head else parent
    folder = await above.add_folder(node_id(path, ns), ua.QualifiedName(leaf, ns))
    folders[ns, path] = folder
    return folder


def map_axes(opcua_map: OpcUaMap) -> dict[Kind, set[str]]:
    """The axes the map carries signals of, for each kind of signal."""
    kinds: tuple[Kind, ...] = ("inputs", "outputs", "sensors")
    return {kind: axes_of(opcua_map.signals_of(kind), kind) for kind in kinds}


def image_values(image: ProcessImage, kind: Kind, axes: set[str]) -> SignalValues:
    """The image's ``kind`` by map name, ``axes`` (those the map carries) all included."""
    model: PlcInputs | PlcOutputs | PlantSensors = getattr(image, kind)
    return map_values(model, axes)


async def _add_nodes(
    server: Server, namespaces: dict[str, int], opcua_map: OpcUaMap, image: ProcessImage
) -> None:
    axes = map_axes(opcua_map)
    kinds: tuple[tuple[Sequence[NodeEntry], Kind], ...] = (
        (opcua_map.inputs, "inputs"),
        (opcua_map.sensors, "sensors"),
        (opcua_map.outputs, "outputs"),
    )
    groups = [
        (entries, image_values(image, kind, axes[kind]), kind == "outputs")
        for entries, kind in kinds
    ]

    def where(entry: NodeEntry) -> tuple[int, str | None]:
        """The entry's namespace index, and its dotted path if it is a string NodeId."""
        uri, kind, ident = node_parts(entry.node)
        return namespaces[uri or opcua_map.namespace], ident if kind == "s" else None

    variables = {where(entry) for entries, _, _ in groups for entry in entries}
    folders: dict[tuple[int, str], Node] = {}
    objects = server.nodes.objects
    for entries, values, writable in groups:
        for entry in entries:
            ns, path = where(entry)
            head, _, leaf = (path or "").rpartition(".")
            if head and (ns, head) in variables:
                raise ValueError(f"node '{head}' is both a variable and a folder")
            parent = await _folder(objects, head, ns, folders) if head else objects
            variable = await parent.add_variable(
                entry_node_id(entry, namespaces, opcua_map.namespace),
                ua.QualifiedName(leaf if path is not None else entry.signal, ns),
                # a sensor not sampled yet is not in the image: the node starts at zero
                to_variant(entry, values.get(entry.signal, 0.0)),
            )
            await variable.set_writable(writable)


async def _user_manager(security: ServerSecurity | None) -> SoftPlcUserManager:
    if security is None:
        return SoftPlcUserManager({})
    trusted = [
        uacrypto.der_from_x509(await uacrypto.load_certificate(str(path)))
        for path in security.trusted_client_certificates
    ]
    return SoftPlcUserManager(security.users, require_secure_channel=True, trusted_clients=trusted)


async def _configure_security(server: Server, security: ServerSecurity | None) -> None:
    """NoSecurity with anonymous users, or Basic256Sha256 SignAndEncrypt and nothing else."""
    if security is None:
        server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        server.set_identity_tokens([ua.AnonymousIdentityToken])
        return
    await server.load_certificate(str(security.certificate))
    await server.load_private_key(str(security.private_key))
    server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt])
    tokens: list[type] = (
        [ua.UserNameIdentityToken] if security.users else [ua.AnonymousIdentityToken]
    )
    server.set_identity_tokens(tokens)


async def serve_opcua(
    image: ProcessImage,
    opcua_map: OpcUaMap,
    endpoint: str | None = None,
    security: ServerSecurity | None = None,
    *,
    extra_namespaces: Sequence[str] = (),
) -> SoftPlcOpcUaServer:
    """Build the map's node set and start listening on ``endpoint`` (default: the map's).

    ``extra_namespaces`` are registered before the map's namespace, which then gets a
    higher index, as on real PLCs that publish vendor namespaces first; clients must
    resolve the index from the URI, and this lets tests prove that they do.
    """
    iserver = PlcInternalServer(user_manager=await _user_manager(security))
    server = Server(iserver=iserver)
    await server.init()
    server.allow_remote_admin(False)
    server.set_endpoint(endpoint or opcua_map.endpoint)
    server.set_server_name("crane-gateway soft-PLC")
    await server.set_application_uri(SERVER_APPLICATION_URI)
    await _configure_security(server, security)
    for uri in extra_namespaces:
        await server.register_namespace(uri)
    namespaces = {opcua_map.namespace: await server.register_namespace(opcua_map.namespace)}
    for uri in sorted(namespaces_of(opcua_map) - {opcua_map.namespace}):
        namespaces[uri] = await server.register_namespace(uri)
    await _add_nodes(server, namespaces, opcua_map, image)
    handle = SoftPlcOpcUaServer(server, image, opcua_map, namespaces, security)
    iserver.gate = handle.gate
    server.subscribe_server_callback(CallbackType.PostWrite, handle.on_write)
    await server.start()
    if server.bserver is not None:  # the port it got, when 0 was asked for
        bound = server.endpoint._replace(netloc=f"{server.endpoint.hostname}:{server.bserver.port}")
        handle.endpoint = bound.geturl()
    await handle.publish()
    return handle
