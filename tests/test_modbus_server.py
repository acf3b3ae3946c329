"""The soft-PLC's Modbus server, spoken to in hand-built MBAP frames over real loopback sockets.

Raw frames rather than a client library, so that what is tested is the wire: exception codes,
transaction ids, and several requests in one TCP segment, which pymodbus 3.16.1's own server
gets wrong (see the last tests).
"""

from __future__ import annotations

import asyncio
import struct
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from gateway.plc.maps import ModbusMap
from gateway.plc.register_codec import decode_block, encode_block
from gateway.plc.signal_names import (
    inputs_from_signals,
    outputs_from_signals,
    sensors_from_signals,
    signals_of_inputs,
    signals_of_outputs,
    signals_of_sensors,
)
from gateway.profiles import load_profile
from sim_plant.modbus_server import ModbusServerHandle, serve_modbus
from sim_plant.process_image import ProcessImage

pytestmark = [pytest.mark.protocol]

LAB_RIG = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"
ANSWER_TIMEOUT_S = 1.0
INPUTS = 10  # the lab map's input block, registers 0..9 (docs/DESIGN.md section 6.1)


def frame(transaction_id: int, pdu: bytes, unit_id: int = 1, protocol_id: int = 0) -> bytes:
    return struct.pack(">HHHB", transaction_id, protocol_id, len(pdu) + 1, unit_id) + pdu


def read_pdu(address: int, count: int) -> bytes:
    return struct.pack(">BHH", 3, address, count)


def write_pdu(address: int, words: list[int]) -> bytes:
    return struct.pack(f">BHHB{len(words)}H", 16, address, len(words), 2 * len(words), *words)


def registers_of(pdu: bytes) -> list[int]:
    """The words of a read-holding-registers answer."""
    assert pdu[0] == 3, f"not a read answer: {pdu.hex(' ')}"
    return list(struct.unpack(f">{pdu[1] // 2}H", pdu[2:]))


def exception_of(pdu: bytes) -> int:
    assert pdu[0] & 0x80, f"not an exception answer: {pdu.hex(' ')}"
    return pdu[1]


class RawClient:
    """A Modbus TCP client that is nothing but a socket: it sends exactly the bytes it is given."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader = reader
        self.writer = writer

    @classmethod
    async def connect(cls, port: int) -> RawClient:
        return cls(*await asyncio.open_connection("127.0.0.1", port))

    async def send(self, *frames: bytes) -> None:
        """All frames in one write: on loopback, one TCP segment."""
        self.writer.write(b"".join(frames))
        await self.writer.drain()

    async def answer(self) -> tuple[int, int, bytes]:
        """(transaction id, unit id, PDU) of the next answer."""
        async with asyncio.timeout(ANSWER_TIMEOUT_S):
            header = await self.reader.readexactly(7)
            transaction_id, protocol_id, length, unit_id = struct.unpack(">HHHB", header)
            assert protocol_id == 0
            return transaction_id, unit_id, await self.reader.readexactly(length - 1)

    async def ask(self, pdu: bytes, unit_id: int = 1) -> bytes:
        await self.send(frame(0x4242, pdu, unit_id))
        transaction_id, answered_unit, answer = await self.answer()
        assert (transaction_id, answered_unit) == (0x4242, unit_id)
        return answer

    async def close(self) -> None:
        self.writer.close()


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


@pytest.fixture
async def client(server: ModbusServerHandle) -> AsyncIterator[RawClient]:
    raw = await RawClient.connect(server.port)
    yield raw
    await raw.close()


async def test_binds_loopback_and_reports_the_port_it_got(server: ModbusServerHandle) -> None:
    assert server.host == "127.0.0.1"
    assert server.port > 0


async def test_inputs_are_read_live_from_the_image(
    image: ProcessImage, lab_map: ModbusMap, client: RawClient
) -> None:
    for inputs in (
        inputs_from_signals(
            {"forward": True, "rope_length_m": 1.3, "trolley_position_m": -2.5, "plc_heartbeat": 1}
        ),
        inputs_from_signals(
            {"reverse": True, "trolley_speed_mps": -0.176, "drive_frequency_hz": -29.33}
        ),
    ):
        image.inputs = inputs
        words = registers_of(await client.ask(read_pdu(0, INPUTS)))
        assert words == encode_block(lab_map.inputs, signals_of_inputs(inputs))


async def test_sensors_are_served_as_float32(
    image: ProcessImage, lab_map: ModbusMap, client: RawClient
) -> None:
    image.sensors = sensors_from_signals(
        {
            "theta1_rad": -0.0125,
            "theta2_rad": 0.003,
            "hook_x_m": 1.5,
            "dmp_x_m": -1.25,
            "sim_time_s": 12.5,
        }
    )
    assert lab_map.sensors is not None
    words = registers_of(await client.ask(read_pdu(20, 10)))
    served = decode_block(lab_map.sensors, words)
    sent = {
        name: value for name, value in signals_of_sensors(image.sensors).items() if name in served
    }
    assert len(served) == 5 and served == pytest.approx(sent, rel=1e-6)


async def test_a_write_reaches_the_image_and_reads_back(
    image: ProcessImage, lab_map: ModbusMap, client: RawClient
) -> None:
    outputs = outputs_from_signals(
        {
            "frequency_setpoint_hz": 29.33,
            "run": True,
            "reverse": True,
            "heartbeat": 65535,
            "state": 3,
            "planned_speed_mps": -0.176,
            "fault_code": 7,
        }
    )
    words = encode_block(lab_map.outputs, signals_of_outputs(outputs))
    assert await client.ask(write_pdu(10, words)) == struct.pack(">BHH", 16, 10, len(words))
    assert image.output_writes == 1
    assert signals_of_outputs(image.outputs) == pytest.approx(signals_of_outputs(outputs))
    assert registers_of(await client.ask(read_pdu(10, len(words)))) == words


async def test_a_single_register_write_merges_into_the_outputs(
    image: ProcessImage, lab_map: ModbusMap, client: RawClient
) -> None:
    first = outputs_from_signals({"run": True, "heartbeat": 1, "planned_speed_mps": 0.1})
    await client.ask(write_pdu(10, encode_block(lab_map.outputs, signals_of_outputs(first))))
    assert await client.ask(struct.pack(">BHH", 6, 12, 2)) == struct.pack(">BHH", 6, 12, 2)
    assert image.outputs == first.model_copy(update={"heartbeat": 2})
    assert image.output_writes == 2


@pytest.mark.parametrize(
    ("address", "count"),
    [(18, 2), (15, 4), (17, 4), (30, 1), (100, 1), (0, 30), (65535, 1)],
    ids=["gap", "outputs-into-gap", "after-outputs", "after-sensors", "far", "all", "last"],
)
async def test_addresses_outside_the_blocks_are_exception_2(
    client: RawClient, address: int, count: int
) -> None:
    assert exception_of(await client.ask(read_pdu(address, count))) == 2
    assert len(registers_of(await client.ask(read_pdu(0, INPUTS)))) == INPUTS  # and still serving


@pytest.mark.parametrize(
    "address", [0, 5, 18, 20, 28], ids=["inputs", "in-inputs", "gap", "sensors", "end"]
)
async def test_writes_outside_the_outputs_block_are_exception_2(
    image: ProcessImage, client: RawClient, address: int
) -> None:
    assert exception_of(await client.ask(write_pdu(address, [1, 2]))) == 2
    assert image.output_writes == 0


async def test_a_write_the_image_refuses_is_exception_3(
    image: ProcessImage, lab_map: ModbusMap
) -> None:
    """A float32 heartbeat: 1.5 decodes but is no int, so the image refuses it."""
    data = lab_map.model_dump()
    data["outputs"] = {
        "start": 10,
        "count": 2,
        "entries": [{"signal": "heartbeat", "address": 10, "type": "float32"}],
    }
    odd_map = ModbusMap.model_validate(data)
    async with await serve_modbus(image, odd_map, port=0) as handle:
        raw = await RawClient.connect(handle.port)
        one_and_a_half = list(struct.unpack(">2H", struct.pack(">f", 1.5)))
        assert exception_of(await raw.ask(write_pdu(10, one_and_a_half))) == 3
        assert image.output_writes == 0
        assert registers_of(await raw.ask(read_pdu(10, 2))) == [0, 0]  # registers unchanged
        two = list(struct.unpack(">2H", struct.pack(">f", 2.0)))
        await raw.ask(write_pdu(10, two))
        assert image.outputs.heartbeat == 2
        await raw.close()


@pytest.mark.parametrize("count", [0, 126])
async def test_a_count_outside_the_modbus_limits_is_exception_3(
    client: RawClient, count: int
) -> None:
    assert exception_of(await client.ask(read_pdu(0, count))) == 3


@pytest.mark.parametrize("function_code", [43, 0x83, 7, 8])
async def test_functions_outside_the_four_tables_are_exception_1(
    client: RawClient, function_code: int
) -> None:
    answer = await client.ask(struct.pack(">BHH", function_code, 0, 1))
    assert answer[0] == function_code | 0x80
    assert exception_of(answer) == 1


@pytest.mark.parametrize("function_code", [1, 2, 4, 5])
async def test_a_table_the_map_leaves_empty_is_exception_2(
    client: RawClient, function_code: int
) -> None:
    """The lab map has holding registers only: its coils, discrete inputs and input
    registers have no address a client may use."""
    value = 0xFF00 if function_code == 5 else 1
    answer = await client.ask(struct.pack(">BHH", function_code, 0, value))
    assert answer[0] == function_code | 0x80
    assert exception_of(answer) == 2


async def test_another_unit_id_is_exception_0x0b(client: RawClient) -> None:
    assert exception_of(await client.ask(read_pdu(0, INPUTS), unit_id=2)) == 0x0B


async def test_a_plant_value_the_map_cannot_encode_is_exception_4(
    image: ProcessImage, client: RawClient
) -> None:
    image.inputs = inputs_from_signals({"rope_length_m": -0.5})  # uint16 millimetres
    assert exception_of(await client.ask(read_pdu(0, INPUTS))) == 4
    image.inputs = inputs_from_signals({"rope_length_m": 0.5})
    assert registers_of(await client.ask(read_pdu(1, 1))) == [500]


async def test_a_malformed_mbap_header_closes_the_connection(
    server: ModbusServerHandle, client: RawClient
) -> None:
    await client.send(frame(1, read_pdu(0, INPUTS), protocol_id=1))
    async with asyncio.timeout(ANSWER_TIMEOUT_S):
        assert await client.reader.read() == b""
    other = await RawClient.connect(server.port)
    assert len(registers_of(await other.ask(read_pdu(0, INPUTS)))) == INPUTS
    await other.close()


async def test_stop_drops_clients_and_frees_the_port(
    image: ProcessImage, lab_map: ModbusMap
) -> None:
    handle = await serve_modbus(image, lab_map, port=0)
    raw = await RawClient.connect(handle.port)
    await handle.stop()
    async with asyncio.timeout(ANSWER_TIMEOUT_S):
        assert await raw.reader.read() == b""
    async with await serve_modbus(image, lab_map, port=handle.port) as again:
        other = await RawClient.connect(again.port)
        assert len(registers_of(await other.ask(read_pdu(0, INPUTS)))) == INPUTS
        await other.close()


def test_overlapping_blocks_are_refused_with_the_map(lab_map: ModbusMap) -> None:
    """A server cannot serve two blocks on one register: the map itself refuses them."""
    data = lab_map.model_dump()
    assert data["sensors"] is not None
    data["sensors"]["start"] = 14
    for entry in data["sensors"]["entries"]:
        entry["address"] -= 6
    with pytest.raises(ValueError, match="sensors: block starts at 14, inside outputs"):
        ModbusMap.model_validate(data)


# Pipelining: several requests in one TCP segment.


async def test_two_requests_in_one_segment_are_both_answered(
    image: ProcessImage, lab_map: ModbusMap, client: RawClient
) -> None:
    """A gateway cycle's read and write, pipelined the way libmodbus-era clients do it."""
    image.inputs = inputs_from_signals({"forward": True, "trolley_position_m": -1.0})
    outputs = outputs_from_signals({"run": True, "heartbeat": 9})
    await client.send(
        frame(1, read_pdu(0, INPUTS)),
        frame(2, write_pdu(10, encode_block(lab_map.outputs, signals_of_outputs(outputs)))),
    )
    first_tid, _, first = await client.answer()
    second_tid, _, second = await client.answer()
    assert (first_tid, second_tid) == (1, 2)
    assert registers_of(first) == encode_block(lab_map.inputs, signals_of_inputs(image.inputs))
    assert second == struct.pack(">BHH", 16, 10, 8)
    assert image.outputs == outputs


async def test_a_burst_and_a_split_frame_are_answered_in_order(
    image: ProcessImage, client: RawClient
) -> None:
    burst = [
        frame(tid, write_pdu(12, [tid]) if tid % 2 else read_pdu(tid % 8, 1))
        for tid in range(1, 51)
    ]
    await client.send(*burst)
    split = frame(51, read_pdu(12, 1))
    await client.send(split[:5])
    await asyncio.sleep(0.01)
    await client.send(split[5:])
    answers = [await client.answer() for _ in range(51)]
    assert [tid for tid, _, _ in answers] == list(range(1, 52))
    assert all(pdu[0] in (3, 16) for _, _, pdu in answers)
    assert registers_of(answers[-1][2]) == [49]
    assert image.output_writes == 25


async def test_stock_pymodbus_server_answers_every_request_of_a_segment(
    image: ProcessImage, lab_map: ModbusMap
) -> None:
    """Pins the upstream fix of the bug sim_plant.modbus_server was written around.

    pymodbus 3.16.1's own ModbusTcpServer answered only the first request of a TCP segment;
    3.16.3 (the lowest release pyproject.toml allows) answers both. Our framing stays until
    a change of its own replaces it by the stock server (the tests above hold either to the
    same answers); if this fails, the pin admits a release that regressed.
    """
    del image, lab_map  # the stock server gets a plain datastore of the lab map's size
    registers = SimData(address=0, count=30, datatype=DataType.REGISTERS)
    stock = ModbusTcpServer(SimDevice(id=1, simdata=[registers]), address=("127.0.0.1", 0))
    await stock.serve_forever(background=True)
    try:
        port = stock.transport.sockets[0].getsockname()[1]  # type: ignore[attr-defined]
        raw = await RawClient.connect(port)
        await raw.send(frame(1, read_pdu(0, INPUTS)), frame(2, read_pdu(10, 6)))
        async with asyncio.timeout(2.0):
            assert [(await raw.answer())[0] for _ in range(2)] == [1, 2]
        await raw.close()
    finally:
        await stock.shutdown()
