"""The gateway's OpcUaLink against a plain asyncua server whose nodes are not ours.

An existing PLC publishes numeric, GUID, byte-string and string NodeIds, in more than one
namespace, registered in its own order (so their indexes are not the map's business): the
map names each namespace by URI (``nsu=...;``), the link resolves the indexes at connect,
checks every node's data type there, reads the inputs and writes the outputs. The server
binds port 0 on 127.0.0.1 and the test says which port it got.
"""

from __future__ import annotations

import uuid
from collections.abc import AsyncIterator
from typing import Any

import pytest
from asyncua import Server, ua
from pydantic import ValidationError

from gateway.plc.maps import OpcUaMap
from gateway.plc.opcua_link import OpcUaLink
from tests.image_support import as_map, outputs
from tests.sim_support import LOOPBACK_CONTROL, until

pytestmark = [pytest.mark.protocol]

PLC = "urn:example:line-plc"
DRIVES = "urn:example:drives"
RUN_GUID = uuid.UUID("6f1c1a7e-34a9-4d4e-9b0f-0a5e7c2d8b11")
NODES: list[dict[str, Any]] = [
    {"signal": "forward", "node": f"nsu={PLC};i=1001", "type": "Boolean"},
    {"signal": "rope_length_m", "node": f"nsu={PLC};i=1002", "type": "Int32", "scale": 0.001},
    {"signal": "plc_heartbeat", "node": f"nsu={PLC};s=Crane.Heartbeat", "type": "UInt16"},
    {"signal": "drive_frequency_hz", "node": f"nsu={DRIVES};b=Rkgx", "type": "Float"},
]
OUTPUTS: list[dict[str, Any]] = [
    {"signal": "run", "node": f"nsu={DRIVES};g={RUN_GUID}", "type": "Boolean"},
    {"signal": "frequency_setpoint_hz", "node": f"nsu={DRIVES};i=7", "type": "Double"},
    {"signal": "heartbeat", "node": "Gateway.Heartbeat", "type": "UInt16"},  # the map's own
]


class ForeignServer:
    """asyncua's Server with the PLC's own node set: the vendor namespace first."""

    def __init__(self) -> None:
        self.server = Server()
        self.endpoint = ""
        self.values: dict[str, Any] = {}
        self.ns: dict[str, int] = {}

    async def start(self, data_type_of_rope: ua.VariantType = ua.VariantType.Int32) -> None:
        await self.server.init()
        self.server.set_endpoint("opc.tcp://127.0.0.1:0/plc")
        drives = await self.server.register_namespace(DRIVES)
        plc = await self.server.register_namespace(PLC)
        own = await self.server.register_namespace("urn:example:gateway-area")
        self.ns = {"drives": drives, "plc": plc, "own": own}
        objects = self.server.nodes.objects
        for node_id, value, kind in (
            (ua.NodeId(1001, plc), True, ua.VariantType.Boolean),
            (ua.NodeId(1002, plc), 3250, data_type_of_rope),
            (ua.NodeId("Crane.Heartbeat", plc), 41, ua.VariantType.UInt16),
            (ua.NodeId(b"FH1", drives), 12.5, ua.VariantType.Float),
            (ua.NodeId(RUN_GUID, drives), False, ua.VariantType.Boolean),
            (ua.NodeId(7, drives), 0.0, ua.VariantType.Double),
            (ua.NodeId("Gateway.Heartbeat", own), 0, ua.VariantType.UInt16),
        ):
            variable = await objects.add_variable(
                node_id, f"n{len(self.values)}", ua.Variant(value, kind)
            )
            await variable.set_writable(True)
            self.values[str(node_id)] = variable
        await self.server.start()
        assert self.server.bserver is not None
        self.endpoint = f"opc.tcp://127.0.0.1:{self.server.bserver.port}/plc"
        print(f"foreign OPC UA server on {self.endpoint}")

    async def value(self, node_id: ua.NodeId) -> Any:
        return await self.values[str(node_id)].read_value()


@pytest.fixture
async def foreign() -> AsyncIterator[ForeignServer]:
    server = ForeignServer()
    await server.start()
    try:
        yield server
    finally:
        await server.server.stop()


def foreign_map(endpoint: str) -> OpcUaMap:
    return OpcUaMap.model_validate(
        {
            "endpoint": endpoint,
            "namespace": "urn:example:gateway-area",
            "inputs": NODES,
            "outputs": OUTPUTS,
        }
    )


async def test_any_node_id_in_any_namespace_reads_and_writes(foreign: ForeignServer) -> None:
    link = OpcUaLink(foreign_map(foreign.endpoint), LOOPBACK_CONTROL)
    await link.start()
    try:
        await until(lambda: link.connected, 5.0, "connected")
        got = as_map(await link.read_inputs())
        await link.write_outputs(outputs(run=True, frequency_setpoint_hz=33.5, heartbeat=5))
    finally:
        await link.close()
    assert (got.forward, got.rope_length_m, got.plc_heartbeat) == (True, 3.25, 41)
    assert got.drive_frequency_hz == 12.5
    ns = foreign.ns  # as this server registered them (the map never says)
    assert ns["drives"] < ns["plc"] < ns["own"]  # the map's own namespace is not first
    assert await foreign.value(ua.NodeId(RUN_GUID, ns["drives"])) is True
    assert await foreign.value(ua.NodeId(7, ns["drives"])) == 33.5
    assert await foreign.value(ua.NodeId("Gateway.Heartbeat", ns["own"])) == 5
    assert await foreign.value(ua.NodeId(1001, ns["plc"])) is True  # inputs untouched


async def test_a_data_type_other_than_the_maps_is_refused_at_connect() -> None:
    server = ForeignServer()
    await server.start(data_type_of_rope=ua.VariantType.Double)
    link = OpcUaLink(foreign_map(server.endpoint), LOOPBACK_CONTROL)
    try:
        await link.start()
        await until(lambda: "data type" in link.counters.last_error, 5.0, "refused")
        assert not link.connected
        assert f"node nsu={PLC};i=1002: data type is not Int32" in link.counters.last_error
    finally:
        await link.close()
        await server.server.stop()


async def test_a_namespace_the_server_lacks_is_named() -> None:
    server = ForeignServer()
    await server.start()
    nodes = [*NODES[:3], {**NODES[3], "node": "nsu=urn:example:other;i=1"}]
    opcua_map = foreign_map(server.endpoint).model_validate(
        foreign_map(server.endpoint).model_dump() | {"inputs": nodes}
    )
    link = OpcUaLink(opcua_map, LOOPBACK_CONTROL)
    try:
        await link.start()
        await until(lambda: "namespace" in link.counters.last_error, 5.0, "refused")
        assert "namespace urn:example:other is not on the server" in link.counters.last_error
    finally:
        await link.close()
        await server.server.stop()


@pytest.mark.parametrize(
    ("node", "words"),
    [
        ("ns=2;i=5", "name the namespace by its URI"),
        ("i=x12", "a numeric identifier is 0..4294967295"),
        ("g=not-a-guid", "not a GUID"),
        ("b=%%%", "not base64"),
    ],
)
def test_a_node_id_the_map_cannot_use_is_refused(node: str, words: str) -> None:
    with pytest.raises(ValidationError, match=words):
        foreign_map("opc.tcp://127.0.0.1:4840/plc").model_validate(
            {"inputs": [{"signal": "forward", "node": node, "type": "Boolean"}], "outputs": []}
        )


def test_one_node_written_two_ways_is_mapped_twice() -> None:
    with pytest.raises(ValidationError, match="is mapped twice"):
        OpcUaMap.model_validate(
            {
                "namespace": PLC,
                "inputs": [
                    {"signal": "forward", "node": "s=Crane.Fwd", "type": "Boolean"},
                    {"signal": "reverse", "node": f"nsu={PLC};Crane.Fwd", "type": "Boolean"},
                ],
                "outputs": [],
            }
        )
