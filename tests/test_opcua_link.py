"""OpcUaLink against the soft-PLC's OPC UA server over real loopback sockets: what only OPC
UA has (namespace resolved from its URI, also after a restart renumbered it; a bounded
handshake). What every transport must do is in test_link_contract; security in
test_opcua_security.

One server serves the lab-rig map for the whole module (asyncua takes about a second to
build its address space); tests that stop or hang a server get their own.

Server and link share one process and one event loop here, unlike on the rig, so the
request timeout is relaxed to 100 ms and the servers' address spaces are moved out of the
garbage collector's reach (``gc.freeze``): a full collection over them takes 50-100 ms.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import pytest_asyncio

from gateway.plc.link import LinkError
from gateway.plc.maps import OpcUaMap
from gateway.plc.opcua_link import OpcUaLink
from gateway.profiles import load_profile
from sim_plant.opcua_server import SoftPlcOpcUaServer
from sim_plant.process_image import ProcessImage
from tests.image_support import inputs, outputs
from tests.sim_support import LOOPBACK_CONTROL, endpoint_port, opcua_server, until

pytestmark = [pytest.mark.protocol, pytest.mark.asyncio(loop_scope="module")]

PROFILE = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-opcua.toml"
CONTROL = LOOPBACK_CONTROL


def lab_map(port: int) -> OpcUaMap:
    opcua = load_profile(PROFILE).plc.opcua
    return opcua.model_copy(update={"endpoint": f"opc.tcp://127.0.0.1:{port}/crane"})


@contextlib.asynccontextmanager
async def running(link: OpcUaLink, connected: bool = True) -> AsyncIterator[OpcUaLink]:
    await link.start()
    try:
        if connected:
            await until(lambda: link.connected)
        yield link
    finally:
        await link.close()


class Plant:
    def __init__(self, image: ProcessImage, server: SoftPlcOpcUaServer, opcua_map: OpcUaMap):
        self.image, self.server, self.map = image, server, opcua_map


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def plant() -> AsyncIterator[Plant]:
    image = ProcessImage()
    async with opcua_server(image, lab_map(0)) as served:
        yield Plant(image, served.server, served.map)


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def link(plant: Plant) -> AsyncIterator[OpcUaLink]:
    async with running(OpcUaLink(plant.map, CONTROL)) as connected:
        yield connected


async def test_namespace_index_comes_from_the_uri(plant: Plant, link: OpcUaLink) -> None:
    assert link.namespace_index == plant.server.namespace_index


async def test_connect_to_a_silent_endpoint_is_bounded() -> None:
    held: list[asyncio.StreamWriter] = []

    async def hold(_reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        held.append(writer)  # accept the TCP connection, never answer OPC UA Hello

    silent = await asyncio.start_server(hold, "127.0.0.1", 0)
    port = silent.sockets[0].getsockname()[1]
    link = OpcUaLink(lab_map(port), CONTROL, connect_timeout_s=0.2)
    try:
        async with running(link, connected=False):
            await until(lambda: link.connect_attempts >= 2, within=1.0)
            with pytest.raises(LinkError):
                await link.read_inputs()
            assert "no answer within 200 ms while opening the session" in link.counters.last_error
    finally:
        for writer in held:
            writer.close()
        silent.close()
        await silent.wait_closed()


async def test_a_restarted_server_that_renumbered_its_namespace_is_resolved_again() -> None:
    """A PLC may renumber namespaces after a program download: the link resolves the URI
    again on every connection, so the same node names reach the same variables."""
    image = ProcessImage()
    async with contextlib.AsyncExitStack() as first_server:
        first = await first_server.enter_async_context(opcua_server(image, lab_map(0)))
        async with running(OpcUaLink(first.map, CONTROL)) as link:
            assert link.namespace_index == first.server.namespace_index == 2
            await first_server.aclose()  # stopped, under the running link
            await until(lambda: not link.connected)
            port = endpoint_port(first.map.endpoint)
            renumbered = ["urn:vendor:plc"]
            async with opcua_server(
                image, first.map, port=port, extra_namespaces=renumbered
            ) as second:
                await until(lambda: link.connected, within=CONTROL.reconnect_max_s + 1.0)
                assert link.namespace_index == second.server.namespace_index == 3
                image.inputs = inputs(trolley_speed_mps=-0.1, plc_heartbeat=65535)
                await second.server.publish()
                assert await link.read_inputs() == image.inputs
                await link.write_outputs(outputs(heartbeat=2))
                assert image.outputs.heartbeat == 2
