"""The link's Modbus connection (``gateway.plc.modbus_connection``) against a server on
loopback that answers only when told: one transaction at a time, a second one while the
first waits refused loudly, and the connection's end failing the one in flight at once."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest
from pymodbus.pdu.register_message import ReadHoldingRegistersRequest

from gateway.plc.modbus_connection import ModbusConnection

pytestmark = [pytest.mark.protocol]


class SilentServer:
    """Accepts one connection and keeps what it receives; answers nothing by itself."""

    def __init__(self) -> None:
        self.received = asyncio.Queue[bytes]()
        self.writer: asyncio.StreamWriter | None = None

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.writer = writer
        while data := await reader.read(260):
            await self.received.put(data)


@pytest.fixture
async def served() -> AsyncIterator[tuple[SilentServer, ModbusConnection, list[str]]]:
    server = SilentServer()
    listening = await asyncio.start_server(server._serve, "127.0.0.1", 0)
    port = listening.sockets[0].getsockname()[1]
    closed: list[str] = []
    connection = await ModbusConnection.open("127.0.0.1", port, 1.0, lambda: closed.append("x"))
    yield server, connection, closed
    connection.close()
    listening.close()
    await listening.wait_closed()


def read(start: int) -> ReadHoldingRegistersRequest:
    return ReadHoldingRegistersRequest(address=start, count=2, dev_id=1)


async def test_a_second_request_while_one_waits_is_refused(
    served: tuple[SilentServer, ModbusConnection, list[str]],
) -> None:
    server, connection, _closed = served
    first = asyncio.create_task(connection.execute(read(0)))
    frame = await asyncio.wait_for(server.received.get(), 1.0)
    with pytest.raises(RuntimeError, match="another one waits"):
        await connection.execute(read(10))
    # the first still gets its answer: two registers, its transaction id echoed
    assert server.writer is not None
    server.writer.write(frame[:2] + b"\x00\x00\x00\x07\x01\x03\x04\x00\x05\x00\x06")
    answer = await asyncio.wait_for(first, 1.0)
    assert list(answer.registers) == [5, 6]


async def test_the_connections_end_fails_the_request_in_flight_at_once(
    served: tuple[SilentServer, ModbusConnection, list[str]],
) -> None:
    server, connection, closed = served
    waiting = asyncio.create_task(connection.execute(read(0)))
    await asyncio.wait_for(server.received.get(), 1.0)
    assert server.writer is not None
    server.writer.close()
    with pytest.raises(ConnectionError, match="closed by the PLC"):
        await asyncio.wait_for(waiting, 1.0)
    assert closed == ["x"] and connection.closed
    with pytest.raises(ConnectionError):
        await connection.execute(read(0))
