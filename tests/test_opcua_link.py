"""OpcUaLink against the soft-PLC's OPC UA server over real loopback sockets.

One server serves the lab-rig map for the whole module (asyncua takes about a second to
build its address space); tests that stop or hang a server get their own.

Server and link share one process and one event loop here, unlike on the rig, so the
request timeout is relaxed to 100 ms and the servers' address spaces are moved out of the
garbage collector's reach (``gc.freeze``): a full collection over them takes 50-100 ms.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import socket
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio

from gateway.plc.link import LinkError, LinkState, PlcAnswerError
from gateway.plc.maps import OpcUaMap
from gateway.plc.opcua_link import OpcUaLink
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import ControlConfig, load_profile
from sim_plant.opcua_server import SoftPlcOpcUaServer, serve_opcua
from sim_plant.process_image import ProcessImage

pytestmark = pytest.mark.asyncio(loop_scope="module")

PROFILE = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-opcua.toml"
# A slow cycle for loopback tests; the supervision times that must span cycles follow it.
CONTROL = ControlConfig(
    cycle_s=0.2,
    request_timeout_s=0.1,
    plc_heartbeat_timeout_s=0.5,
    link_loss_s=0.4,
    plc_watchdog_s=1.0,
    reconnect_min_s=0.05,
    reconnect_max_s=0.2,
)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def lab_map(port: int) -> OpcUaMap:
    opcua = load_profile(PROFILE).plc.opcua
    return opcua.model_copy(update={"endpoint": f"opc.tcp://127.0.0.1:{port}/crane"})


async def start_server(
    image: ProcessImage, opcua_map: OpcUaMap, **options: Any
) -> SoftPlcOpcUaServer:
    server = await serve_opcua(image, opcua_map, **options)
    gc.freeze()
    return server


@pytest_asyncio.fixture(scope="module", loop_scope="module", autouse=True)
async def _unfreeze_at_end() -> AsyncIterator[None]:
    yield
    gc.unfreeze()


async def until(condition: Callable[[], bool], within: float = 3.0) -> None:
    """Poll like the control cycle does: PlcLink has no events to wait on, by design."""
    async with asyncio.timeout(within):
        while not condition():  # noqa: ASYNC110
            await asyncio.sleep(0.005)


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
    opcua_map = lab_map(free_port())
    server = await start_server(image, opcua_map)
    yield Plant(image, server, opcua_map)
    await server.stop()


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def link(plant: Plant) -> AsyncIterator[OpcUaLink]:
    async with running(OpcUaLink(plant.map, CONTROL)) as connected:
        yield connected


# --- every signal of the lab-rig map over the wire -----------------------------------

# The one-axis map's signals: the bridge's (``gateway.axes``) keep their defaults here.
MAPPED = lab_map(0).signals()
BOOLEAN_INPUTS = [
    name for name, f in PlcInputs.model_fields.items() if f.annotation is bool and name in MAPPED
]
BOOLEAN_OUTPUTS = [
    name for name, f in PlcOutputs.model_fields.items() if f.annotation is bool and name in MAPPED
]


@pytest.mark.parametrize(
    "inputs",
    [
        PlcInputs(
            rope_length_m=1.3,
            trolley_speed_mps=-0.176,
            trolley_position_m=-1.234567,
            plc_heartbeat=65534,
            drive_frequency_hz=-29.33,
        ),
        PlcInputs(rope_length_m=0.31, trolley_speed_mps=0.176, plc_heartbeat=65535),
        PlcInputs(trolley_position_m=12.5, plc_heartbeat=0, drive_frequency_hz=50.0),
        PlcInputs(payload_id=1),
        PlcInputs(payload_id=15, estop_ok=True, drive_ready=True),
        *[PlcInputs(**{name: True}) for name in BOOLEAN_INPUTS],
        PlcInputs(**dict.fromkeys(BOOLEAN_INPUTS, True)),
    ],
)
async def test_inputs_round_trip(plant: Plant, link: OpcUaLink, inputs: PlcInputs) -> None:
    plant.image.inputs = inputs
    await plant.server.publish()
    assert await link.read_inputs() == inputs


@pytest.mark.parametrize(
    "outputs",
    [
        PlcOutputs(frequency_setpoint_hz=29.33, run=True, heartbeat=65535, state=2),
        PlcOutputs(planned_speed_mps=-0.176, reverse=True, heartbeat=0, fault_code=7),
        PlcOutputs(planned_speed_mps=0.176, heartbeat=1, state=6, fault_code=65535),
        *[PlcOutputs(**{name: True}) for name in BOOLEAN_OUTPUTS],
    ],
)
async def test_outputs_reach_the_image(plant: Plant, link: OpcUaLink, outputs: PlcOutputs) -> None:
    writes = plant.image.output_writes
    await link.write_outputs(outputs)
    assert plant.image.outputs == outputs
    assert plant.image.output_writes == writes + 1


async def test_sensors_round_trip(plant: Plant, link: OpcUaLink) -> None:
    sensors = PlantSensors(theta1_rad=-0.0123, theta2_rad=0.0045, hook_x_m=-0.5, sim_time_s=12.34)
    plant.image.sensors = sensors
    await plant.server.publish()
    assert await link.read_sensors() == sensors


async def test_unrepresentable_output_is_a_caller_error_not_a_link_error(
    plant: Plant, link: OpcUaLink
) -> None:
    writes = plant.image.output_writes
    with pytest.raises(ValueError, match="heartbeat"):
        await link.write_outputs(PlcOutputs(heartbeat=65536))
    assert link.connected
    assert plant.image.output_writes == writes


async def test_namespace_index_comes_from_the_uri(plant: Plant, link: OpcUaLink) -> None:
    assert link.namespace_index == plant.server.namespace_index


# --- failures: nothing blocks the cycle, reconnects back off --------------------------


async def test_dead_endpoint_fails_at_once_and_backs_off() -> None:
    async with running(OpcUaLink(lab_map(free_port()), CONTROL), connected=False) as link:
        started = time.monotonic()
        with pytest.raises(LinkError):
            await link.read_inputs()
        with pytest.raises(LinkError):
            await link.write_outputs(PlcOutputs())
        assert time.monotonic() - started < CONTROL.request_timeout_s / 10  # no waiting
        await asyncio.sleep(1.0)
        # sleeps 0.05, 0.1, 0.2, 0.2, ... s: about 7 attempts in a second, never hundreds
        assert 3 <= link.connect_attempts <= 9
        assert link.state is not LinkState.CONNECTED
        assert "connect" in link.counters.last_error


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


class FreezingProxy:
    """TCP relay that can stop relaying on its open connections, like a PLC that hangs.

    Connections opened after ``freeze()`` relay normally, so a reconnect gets through.
    """

    def __init__(self, target_port: int) -> None:
        self._target = target_port
        self._opened = 0
        self._frozen_below = 0
        self._writers: list[asyncio.StreamWriter] = []
        self._tasks: set[asyncio.Task[None]] = set()

    async def start(self) -> int:
        self._server = await asyncio.start_server(self._accept, "127.0.0.1", 0)
        return self._server.sockets[0].getsockname()[1]

    def freeze(self) -> None:
        self._frozen_below = self._opened

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        number = self._opened
        self._opened += 1
        up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self._target)
        self._writers += [writer, up_writer]
        for source, sink in ((reader, up_writer), (up_reader, writer)):
            task = asyncio.create_task(self._pipe(number, source, sink))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _pipe(self, number: int, source: asyncio.StreamReader, sink: asyncio.StreamWriter):
        with contextlib.suppress(OSError):
            while data := await source.read(65536):
                if number >= self._frozen_below:
                    sink.write(data)
                    await sink.drain()
        sink.close()

    async def close(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        for writer in self._writers:
            writer.close()
        self._server.close()
        await self._server.wait_closed()


async def test_hung_server_times_out_is_lost_by_time_and_the_link_recovers(
    plant: Plant,
) -> None:
    proxy = FreezingProxy(int(plant.map.endpoint.split(":")[2].split("/")[0]))
    port = await proxy.start()
    proxied = plant.map.model_copy(update={"endpoint": f"opc.tcp://127.0.0.1:{port}/crane"})
    link = OpcUaLink(proxied, CONTROL, connect_timeout_s=0.3)
    try:
        async with running(link):
            await link.read_inputs()
            proxy.freeze()
            frozen = time.monotonic()
            while not link.lost:
                started = time.monotonic()
                with pytest.raises(LinkError, match="no answer"):
                    await link.read_inputs()
                assert time.monotonic() - started < CONTROL.request_timeout_s + 0.05
                assert link.connected  # a late answer, or a few, is not a lost PLC
            assert time.monotonic() - frozen > CONTROL.link_loss_s - CONTROL.request_timeout_s
            # The write after that finds nothing answered for link_loss_s: a new connection.
            with pytest.raises(LinkError, match="no answer"):
                await link.write_outputs(PlcOutputs())
            assert not link.connected and "nothing answered" in link.counters.last_error
            await until(lambda: link.connected)
            assert link.counters.reconnects == 1
            await link.read_inputs()
            assert not link.lost
    finally:
        await proxy.close()


async def test_inputs_that_do_not_validate_are_a_link_error_not_a_traceback(
    plant: Plant,
) -> None:
    """The server scales the heartbeat by 2, the gateway's map by 1: 3 arrives as 1.5."""

    def heartbeat_as_double(opcua_map: OpcUaMap, scale: float) -> OpcUaMap:
        inputs = tuple(
            entry.model_copy(update={"type": "Double", "scale": scale})
            if entry.signal == "plc_heartbeat"
            else entry
            for entry in opcua_map.inputs
        )
        return opcua_map.model_copy(update={"inputs": inputs})

    image = ProcessImage(inputs=PlcInputs(plc_heartbeat=3))
    served = heartbeat_as_double(lab_map(free_port()), 2.0)
    server = await start_server(image, served)
    try:
        await server.publish()
        async with running(OpcUaLink(heartbeat_as_double(served, 1.0), CONTROL)) as link:
            with pytest.raises(PlcAnswerError, match="read inputs: decoded values do not"):
                await link.read_inputs()
            assert link.connected  # the PLC answered: the connection works
            await link.write_outputs(PlcOutputs(heartbeat=1))  # and keeps working
    finally:
        await server.stop()


async def test_server_restart_drops_and_restores_the_link() -> None:
    image = ProcessImage()
    opcua_map = lab_map(free_port())
    server = await start_server(image, opcua_map)
    try:
        async with running(OpcUaLink(opcua_map, CONTROL)) as link:
            await link.write_outputs(PlcOutputs(run=True, heartbeat=1))
            stopping = asyncio.create_task(server.stop())
            await asyncio.sleep(0.05)  # the server has closed its connections by now
            started = time.monotonic()
            with pytest.raises(LinkError):
                await link.read_inputs()
            assert time.monotonic() - started < CONTROL.request_timeout_s
            assert link.state is not LinkState.CONNECTED
            await stopping

            attempts = link.connect_attempts
            await asyncio.sleep(1.0)
            assert link.connect_attempts - attempts <= 8  # backoff, not a busy loop

            # a PLC may renumber namespaces after a restart: the link resolves the URI again
            server = await start_server(image, opcua_map, extra_namespaces=["urn:vendor:plc"])
            await until(lambda: link.connected, within=CONTROL.reconnect_max_s + 1.0)
            assert link.counters.reconnects == 1
            assert link.namespace_index == server.namespace_index == 3

            writes = image.output_writes
            await asyncio.sleep(0.1)
            assert image.output_writes == writes  # nothing replayed
            image.inputs = PlcInputs(trolley_speed_mps=-0.1, plc_heartbeat=65535)
            await server.publish()
            assert await link.read_inputs() == image.inputs
            await link.write_outputs(PlcOutputs(heartbeat=2))
            assert image.output_writes == writes + 1
    finally:
        await server.stop()
