"""The gateway's ModbusLink over real Modbus TCP against a PLC layout of someone else's.

First against pymodbus's own ``ModbusTcpServer`` with a plain datastore (four tables of
zeros, nothing of ours): the warehouse profile's layout (buttons on discrete inputs, the
rope on an input register in 4-20 mA counts, CDAB floats, outputs on coils and holding
registers, numbered from 1) is set on the server side as raw bits and words, read by the
link, and the link's writes are checked as raw bits and words on the server side, with
single and with multiple writes. Then against the soft-PLC serving the same map, the whole
round trip through its process image. Servers bind port 0 on 127.0.0.1; each test says
which port it got.
"""

from __future__ import annotations

import asyncio
import math
import struct
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from gateway.plc.link import LinkState
from gateway.plc.maps import ModbusMap
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.modbus_requests import requests_per_cycle
from gateway.profiles import load_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.process_image import ProcessImage
from tests.image_support import as_map, inputs, outputs
from tests.image_support import sensors as plant_sensors
from tests.sim_support import LOOPBACK_CONTROL

pytestmark = [pytest.mark.protocol]

WAREHOUSE = Path(__file__).resolve().parent / "profiles" / "warehouse-foreign-modbus.toml"
CONTROL = LOOPBACK_CONTROL.model_copy(update={"request_timeout_s": 0.1, "link_loss_s": 1.0})
UNIT = 1
COILS, DISCRETE, HOLDING, INPUT = 1, 2, 3, 4  # the function codes that read each table


def warehouse_map(port: int, **changes: object) -> ModbusMap:
    modbus = load_profile(WAREHOUSE).plc.modbus
    assert modbus is not None
    return modbus.model_copy(update={"port": port, **changes})


def cdab(fmt: str, value: float) -> list[int]:
    """A 32-bit value's two registers, low word first (the warehouse PLC's order)."""
    high, low = struct.unpack(">HH", struct.pack(fmt, value))
    return [low, high]


class StockServer:
    """pymodbus's ``ModbusTcpServer`` over a plain four-table datastore of the layout's size."""

    def __init__(self) -> None:
        bits = [False] * 16
        device = SimDevice(
            id=UNIT,
            simdata=(
                [SimData(address=0, values=bits, datatype=DataType.BITS)],
                [SimData(address=0, values=bits, datatype=DataType.BITS)],
                [SimData(address=0, count=6, datatype=DataType.REGISTERS)],
                [
                    SimData(address=0, count=10, datatype=DataType.REGISTERS),
                    SimData(address=100, count=10, datatype=DataType.REGISTERS),
                ],
            ),
        )
        self.server = ModbusTcpServer(device, address=("127.0.0.1", 0))
        self.port = 0

    async def start(self) -> None:
        await self.server.serve_forever(background=True)
        self.port = self.server.transport.sockets[0].getsockname()[1]  # type: ignore[attr-defined]
        print(f"stock pymodbus server on 127.0.0.1:{self.port}")

    async def put(self, function: int, address: int, values: list[int] | list[bool]) -> None:
        assert await self.server.context.async_setValues(UNIT, function, address, values) is None

    async def get(self, function: int, address: int, count: int) -> list[int] | list[bool]:
        values = await self.server.context.async_getValues(UNIT, function, address, count)
        assert isinstance(values, list), values
        return values


@pytest.fixture
async def stock() -> AsyncIterator[StockServer]:
    server = StockServer()
    await server.start()
    try:
        yield server
    finally:
        await server.server.shutdown()


async def connected(link: ModbusLink) -> ModbusLink:
    await link.start()
    async with asyncio.timeout(5.0):
        while link.state is not LinkState.CONNECTED:  # noqa: ASYNC110 - no event to await
            await asyncio.sleep(0.005)
    return link


async def test_the_link_reads_the_layout_as_the_plc_holds_it(stock: StockServer) -> None:
    # discrete inputs 1-13 (0-based 0-12): forward, estop_ok, drive_ready, remote_enable,
    # go_to_target set; reverse, drive_fault, hoist_moving, reset, bypass clear
    await stock.put(DISCRETE, 0, [True, False, True, True, False, False, True])
    await stock.put(DISCRETE, 12, [True])
    words = [13824, 0xFF06]  # rope 3.5 m (13 824 of 27 648 counts for 0..7 m); -0.250 m/s
    words += cdab(">f", 12.5) + cdab(">f", -17.5)  # position, drive frequency
    words += [77, 500]  # PLC heartbeat, speed reference 0.5
    words += cdab(">i", 12250)  # target 12.250 - 5.0 = 7.25 m
    await stock.put(INPUT, 0, words)
    link = await connected(ModbusLink(warehouse_map(stock.port), CONTROL))
    try:
        got = as_map(await link.read_inputs())
    finally:
        await link.close()
    assert (got.forward, got.reverse, got.estop_ok, got.drive_ready, got.drive_fault) == (
        True,
        False,
        True,
        True,
        False,
    )
    assert (got.remote_enable, got.hoist_moving, got.go_to_target) == (True, False, True)
    assert got.rope_length_m == pytest.approx(3.5)
    assert got.trolley_speed_mps == pytest.approx(-0.25)
    assert (got.trolley_position_m, got.drive_frequency_hz) == (12.5, -17.5)
    assert (got.plc_heartbeat, got.speed_reference) == (77, pytest.approx(0.5))
    assert got.target_position_m == pytest.approx(7.25)
    assert link.counters.requests == 2  # 13 discrete inputs, 10 input registers


async def test_a_rope_reading_beyond_20_ma_reads_as_implausible(stock: StockServer) -> None:
    await stock.put(INPUT, 0, [28000])  # over the card's 27 648 counts
    link = await connected(ModbusLink(warehouse_map(stock.port), CONTROL))
    try:
        got = as_map(await link.read_inputs())
    finally:
        await link.close()
    assert math.isnan(got.rope_length_m)


@pytest.mark.parametrize("write", ["single", "multiple"])
async def test_the_link_writes_coils_and_registers_as_the_plc_expects(
    stock: StockServer, write: str
) -> None:
    modbus = warehouse_map(stock.port, write=write)
    link = await connected(ModbusLink(modbus, CONTROL))
    signals = dict(run=True, reverse=False, fault_reset=False, hoist_inhibit=True)
    signals |= dict(anti_sway_active=True, frequency_setpoint_hz=33.25, heartbeat=9)
    signals |= dict(state=2, planned_speed_mps=-0.4, fault_code=0)
    try:
        before = link.counters.requests
        await link.write_outputs(outputs(**signals))
        sent = link.counters.requests - before
    finally:
        await link.close()
    assert (await stock.get(COILS, 0, 5)) == [True, False, False, True, True]
    assert (await stock.get(HOLDING, 0, 6)) == [*cdab(">f", 33.25), 9, 2, 0xFE70, 0]
    assert sent == requests_per_cycle(modbus) - 2 == {"single": 11, "multiple": 2}[write]


async def test_the_soft_plc_serves_the_foreign_layout_round_trip() -> None:
    """The soft-PLC's tables from the same map: the plant's inputs read through the link
    as written into the image, the link's outputs in the image as the plant sees them."""
    image = ProcessImage()
    image.inputs = inputs(
        forward=True,
        estop_ok=True,
        remote_enable=True,
        rope_length_m=4.25,
        trolley_speed_mps=0.5,
        trolley_position_m=3.75,
        drive_frequency_hz=35.71,
        plc_heartbeat=1234,
        target_position_m=-1.5,
    )
    image.sensors = plant_sensors(hook_x_m=1.25, dmp_x_m=-0.5)  # ABCD and CDAB floats
    server = await serve_modbus(image, warehouse_map(0), port=0)
    print(f"soft-PLC on 127.0.0.1:{server.port}")
    link = await connected(ModbusLink(warehouse_map(server.port), CONTROL))
    try:
        got = as_map(await link.read_inputs())
        written = dict(run=True, reverse=True, hoist_inhibit=True, heartbeat=1)
        written |= dict(frequency_setpoint_hz=-20.5, planned_speed_mps=-0.287, state=2)
        await link.write_outputs(outputs(**written))
        held = as_map(image.outputs)  # before the link closes: then the outputs go safe
        sensors = await link.read_sensors()
    finally:
        await link.close()
        await server.stop()
    assert (got.forward, got.reverse, got.estop_ok, got.remote_enable) == (True, False, True, True)
    assert got.rope_length_m == pytest.approx(4.25, abs=7 / 27648)  # one count of the card
    assert (got.trolley_speed_mps, got.trolley_position_m) == (0.5, 3.75)
    assert got.drive_frequency_hz == pytest.approx(35.71, rel=1e-6)  # a 32-bit float
    assert (got.plc_heartbeat, got.target_position_m) == (1234, pytest.approx(-1.5))
    assert (held.run, held.reverse, held.fault_reset, held.hoist_inhibit) == (
        True,
        True,
        False,
        True,
    )
    assert (held.heartbeat, held.state) == (1, 2)
    assert held.frequency_setpoint_hz == -20.5 and held.planned_speed_mps == pytest.approx(-0.287)
    assert image.output_writes == 11  # write = "single": five coils, six registers
    assert sensors is not None
    plant = as_map(sensors)
    assert (plant.hook_x_m, plant.dmp_x_m) == (1.25, -0.5)
