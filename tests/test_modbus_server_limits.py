"""The soft-PLC's Modbus server holds up like a PLC: connection limit, idle and frame timeouts,
output ownership, limited outputs, and logs that do not flood. Real loopback sockets, raw MBAP
frames (the helpers of test_modbus_server); timings are the defaults unless a test says
otherwise, and every test ends within a few seconds.
"""

from __future__ import annotations

import asyncio
import logging
import struct
import time
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest

from gateway.plc.maps import ModbusMap
from gateway.plc.register_codec import encode_block
from gateway.plc.signal_names import outputs_from_signals, signals_of_outputs
from gateway.profiles import load_profile
from sim_plant.config import ModbusServerConfig
from sim_plant.modbus_server import ModbusServerHandle, serve_modbus
from sim_plant.operator_api import create_app
from sim_plant.process_image import ProcessImage
from sim_plant.softplc import SoftPlc
from tests.sim_support import lab_rig, until
from tests.test_modbus_server import (
    RawClient,
    exception_of,
    frame,
    read_pdu,
    registers_of,
    write_pdu,
)

pytestmark = [pytest.mark.protocol]

LAB_RIG = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"
SERVER_LOG = "sim_plant.modbus_server"


@pytest.fixture
def lab_map() -> ModbusMap:
    profile = load_profile(LAB_RIG)
    assert profile.plc is not None and profile.plc.modbus is not None
    return profile.plc.modbus


@pytest.fixture
def image() -> ProcessImage:
    return ProcessImage()


@pytest.fixture
async def server(image: ProcessImage, lab_map: ModbusMap) -> AsyncIterator[ModbusServerHandle]:
    async with await serve_modbus(image, lab_map, port=0) as handle:
        yield handle


def outputs_pdu(lab_map: ModbusMap, **outputs: object) -> bytes:
    written = outputs_from_signals({"run": False, **outputs})  # the trolley's, at rest
    words = encode_block(lab_map.outputs, signals_of_outputs(written))
    return write_pdu(lab_map.outputs.start, words)


def peer_of(client: RawClient) -> str:
    host, port = client.writer.get_extra_info("sockname")[:2]
    return f"{host}:{port}"


async def is_closed(client: RawClient, within: float = 0.3) -> bool:
    """Whether the server has closed (or reset) ``client``'s connection."""
    try:
        async with asyncio.timeout(within):
            return await client.reader.read(1) == b""
    except TimeoutError:
        return False
    except ConnectionError:
        return True


async def closed_count(clients: list[RawClient]) -> int:
    return sum(await asyncio.gather(*(is_closed(client) for client in clients)))


def server_lines(caplog: pytest.LogCaptureFixture, words: str) -> list[str]:
    return [
        r.getMessage() for r in caplog.records if r.name == SERVER_LOG and words in r.getMessage()
    ]


async def connect_many(port: int, count: int) -> list[RawClient]:
    """One after the other: 300 SYNs at once overflow the listen backlog (100), and the
    kernel's SYN cookies then leave idle clients "connected" to nothing the server sees."""
    return [await RawClient.connect(port) for _ in range(count)]


# --- connection limit -------------------------------------------------------------------


async def test_300_idle_connections_hold_16_and_a_client_is_still_served(
    server: ModbusServerHandle, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, SERVER_LOG)
    limit = ModbusServerConfig().max_connections
    idle = await connect_many(server.port, 300)
    await until(lambda: server.connections == limit)
    assert await closed_count(idle) == 300 - limit  # 284 closed at once, the newest 16 held

    served = await RawClient.connect(server.port)
    assert len(registers_of(await served.ask(read_pdu(0, 8)))) == 8
    assert server.connections == limit  # it took the place of the connection silent longest
    assert await closed_count(idle) == 300 - limit + 1
    # 285 connections closed, one line in the log
    assert len(server_lines(caplog, "connection limit 16 reached")) == 1
    for client in (*idle, served):
        await client.close()


async def test_the_output_owner_survives_a_flood_of_connections(
    server: ModbusServerHandle, image: ProcessImage, lab_map: ModbusMap
) -> None:
    gateway = await RawClient.connect(server.port)
    await gateway.ask(outputs_pdu(lab_map, heartbeat=1))
    flood = await connect_many(server.port, 300)
    await until(lambda: server.connections == ModbusServerConfig().max_connections)
    assert not await is_closed(gateway)
    assert await gateway.ask(outputs_pdu(lab_map, heartbeat=2)) == struct.pack(">BHH", 16, 10, 8)
    assert image.outputs.heartbeat == 2 and image.access.owner == peer_of(gateway)
    for client in (*flood, gateway):
        await client.close()


async def test_with_only_the_owner_left_to_close_a_newcomer_is_closed_at_once(
    image: ProcessImage, lab_map: ModbusMap
) -> None:
    config = ModbusServerConfig(max_connections=1)
    async with await serve_modbus(image, lab_map, port=0, config=config) as server:
        gateway = await RawClient.connect(server.port)
        await gateway.ask(outputs_pdu(lab_map, heartbeat=1))
        newcomer = await RawClient.connect(server.port)
        assert await is_closed(newcomer)
        assert await gateway.ask(read_pdu(0, 8))
        await gateway.close()


# --- timeouts ---------------------------------------------------------------------------


async def test_slowloris_is_closed_by_the_frame_timeout(
    server: ModbusServerHandle, caplog: pytest.LogCaptureFixture
) -> None:
    """One byte every 0.5 s would finish a request every 6 s, inside the 10 s idle timeout."""
    caplog.set_level(logging.WARNING, SERVER_LOG)
    slow = await RawClient.connect(server.port)
    request = frame(1, read_pdu(0, 8))
    started = time.monotonic()
    for byte in request:
        try:
            await slow.send(bytes([byte]))
        except ConnectionError:
            break
        if await is_closed(slow, within=0.5):
            break
    elapsed = time.monotonic() - started
    frame_timeout = ModbusServerConfig().frame_timeout_s
    assert frame_timeout <= elapsed < frame_timeout + 0.6  # 1 s, at most 3 of its 12 bytes
    assert server.connections == 0
    assert server_lines(caplog, "a request took longer than 1 s to arrive")
    await slow.close()


async def test_a_silent_connection_is_closed_by_the_idle_timeout(
    image: ProcessImage, lab_map: ModbusMap
) -> None:
    config = ModbusServerConfig(idle_timeout_s=0.5)
    async with await serve_modbus(image, lab_map, port=0, config=config) as server:
        silent, polling = await RawClient.connect(server.port), await RawClient.connect(server.port)
        started = time.monotonic()
        for _ in range(6):  # 1.2 s of requests every 0.2 s
            await polling.ask(read_pdu(0, 8))
            await asyncio.sleep(0.2)
        assert await is_closed(silent, within=0.01)
        assert not await is_closed(polling, within=0.01)
        assert time.monotonic() - started < 2.0
        await until(lambda: server.connections == 1)
        for client in (silent, polling):
            await client.close()


# --- output ownership -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("foreign_write", "beats"),
    [
        (struct.pack(">BHH", 6, 12, 99), True),  # write single register (heartbeat)
        (write_pdu(13, [99]), False),  # write multiple registers (state)
        (struct.pack(">BHHH", 0x16, 11, 0x0000, 0x0001), False),  # mask write (run bit)
        (struct.pack(">BHHHHBH", 23, 0, 8, 10, 1, 2, 65535), False),  # read/write (setpoint)
    ],
    ids=["fc6", "fc16", "fc22", "fc23"],
)
async def test_a_second_client_s_output_write_is_refused_and_flagged(
    server: ModbusServerHandle,
    image: ProcessImage,
    lab_map: ModbusMap,
    foreign_write: bytes,
    beats: bool,
) -> None:
    gateway, other = await RawClient.connect(server.port), await RawClient.connect(server.port)
    await gateway.ask(outputs_pdu(lab_map, heartbeat=7, run=True))
    written = image.outputs

    answer = await other.ask(foreign_write)
    assert exception_of(answer) == 6  # server device busy: the outputs are another's
    assert image.outputs == written and image.output_writes == 1
    assert image.access.owner == peer_of(gateway)
    assert image.access.refused_writes == 1
    assert image.access.last_refused_writer == peer_of(other)
    assert len(registers_of(await other.ask(read_pdu(10, 6)))) == 6  # reading is anyone's

    await gateway.close()
    await until(lambda: image.access.owner is None)
    assert not image.outputs.axes["trolley"].run  # the owner's loss made them safe
    # now only a write that beats (changes the heartbeat) may claim them
    assert bool((await other.ask(foreign_write))[0] & 0x80) is not beats
    assert image.access.owner == (peer_of(other) if beats else None)
    assert not (await other.ask(struct.pack(">BHH", 6, 12, 100)))[0] & 0x80
    assert image.access.owner == peer_of(other)
    await other.close()


async def test_a_flood_of_refused_writes_is_one_log_line(
    server: ModbusServerHandle,
    image: ProcessImage,
    lab_map: ModbusMap,
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING, SERVER_LOG)
    gateway, other = await RawClient.connect(server.port), await RawClient.connect(server.port)
    await gateway.ask(outputs_pdu(lab_map, heartbeat=1))
    await other.send(*(frame(tid, write_pdu(12, [tid])) for tid in range(500)))
    answers = [await other.answer() for _ in range(500)]
    assert {exception_of(pdu) for _, _, pdu in answers} == {6}
    assert image.access.refused_writes == 500
    assert len(server_lines(caplog, "refused an output write")) == 1
    await server.stop()  # the count is logged when the server stops
    assert server_lines(caplog, "refused an output write")[-1] == (
        f"refused an output write from {peer_of(other)}: another connection owns the outputs"
        " (and 498 more like it since the last such line)"
    )
    for client in (gateway, other):
        await client.close()


# --- the soft-PLC's state shows it all ----------------------------------------------------


async def test_absurd_outputs_are_limited_and_reported_in_the_operator_state(
    lab_map: ModbusMap,
) -> None:
    sim = SoftPlc(lab_rig())
    api = httpx.AsyncClient(
        transport=httpx.ASGITransport(app=create_app(sim)), base_url="http://sim"
    )
    async with await serve_modbus(sim.image, lab_map, port=0) as server, api:
        gateway, rogue = await RawClient.connect(server.port), await RawClient.connect(server.port)
        # 655.35 Hz is register value 65535: what a client that writes -1 sends
        await gateway.ask(
            outputs_pdu(lab_map, heartbeat=1, frequency_setpoint_hz=655.35, state=99, run=True)
        )
        assert exception_of(await rogue.ask(write_pdu(10, [5000]))) == 6
        sim.step(0.002)
        state = (await api.get("/api/v1/state")).json()
        assert state["output_limits"] == {
            "limited_writes": 1,
            "last": [
                {"signal": "frequency_setpoint_hz", "written": 655.35, "applied": 50.0},
                {"signal": "state", "written": 99, "applied": 5},
            ],
        }
        assert state["output_access"] == {
            "owner": peer_of(gateway),
            "refused_writes": 1,
            "last_refused_writer": peer_of(rogue),
        }
        assert state["outputs"]["frequency_setpoint_hz"] == 655.35  # the register as written
        for client in (gateway, rogue):
            await client.close()
