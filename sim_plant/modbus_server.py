"""The soft-PLC's Modbus TCP server: a :class:`ProcessImage` served per a :class:`ModbusMap`.

Request handling is pymodbus's: its PDU decoder, each request's own ``datastore_update``
(address checks, normal and exception responses) against the register space of
:mod:`sim_plant.modbus_datastore`, and its socket framer to build the response frames. The TCP
side, accepting connections and cutting the byte stream into MBAP frames, is ours, because
pymodbus 3.16.1's ``ModbusTcpServer`` answers only the first of several requests that arrive
in one TCP segment: its request handler decodes one frame per ``data_received``, leaves the
rest in ``recv_buffer``, and ``ModbusProtocol.send()`` empties ``recv_buffer`` when the first
response goes out, so the second request is dropped without a trace and its client times
out. libmodbus servers answer both, and pipelining clients exist. pymodbus 3.16.3 (the
lowest release pyproject.toml now allows) fixed it, which ``tests/test_modbus_server.py``
pins; this framing stays until a change of its own replaces it by the stock server.

What a client sees:

- the four tables (function codes 1-6, 15, 16, 22, 23); anything else is exception 1
  (illegal function);
- addresses the map does not serve, and writes to the read-only inputs and sensors:
  exception 2 (illegal data address);
- a malformed request (for example a count above the Modbus limit) or a write whose decoded
  outputs the process image refuses: exception 3 (illegal data value);
- a plant value the map cannot encode: exception 4 (server device failure);
- a unit id other than the map's: exception 0x0B (gateway target failed to respond), so that a
  misconfigured unit id shows up at once instead of as a timeout;
- an MBAP header that cannot be a Modbus TCP frame (protocol id not 0, length outside 2..254):
  the connection is closed, as there is no way to find the next frame in the stream.

Requests on one connection are answered strictly in order, one at a time; connections are
independent. Binds 127.0.0.1 unless told otherwise: the soft-PLC has no authentication.

Bounds a PLC has too (``ModbusServerConfig``, ``[simulator.modbus]``):

- **idle timeout** (10 s): a connection without a complete request for that long is closed;
- **frame timeout** (1 s): a request must arrive whole within it of its first byte, so a
  client that trickles bytes (slowloris) cannot hold a connection by finishing a request
  just before the idle timeout;
- **connection limit** (16): a new connection beyond it takes the place of the connection
  that has been silent longest, as many Modbus TCP devices out of connections drop their
  least recently used one, so idle connections cannot lock a client out; the connection
  that owns the outputs is never the one closed, and with nothing else to close the new
  connection is closed at once;
- **output owner**: one connection owns the output registers (every outputs block, the
  bridge's too) while its heartbeat moves; it claims them with a write that changes the
  heartbeat while nobody owns them, and loses them when it closes or its heartbeat stays
  still for the PLC's watchdog time, and the outputs then go safe
  (`sim_plant.output_owner`). Output writes the rule refuses are exception 6, server device
  busy (``sim_plant.modbus_access`` says why that code).

Every warning about a client (closed, refused) goes through a ``RateLimitedLog``: one line,
then a count, however fast a client misbehaves.
"""

from __future__ import annotations

import asyncio
import logging
import struct
from dataclasses import dataclass
from typing import TypeVar, overload

from pymodbus.constants import ExcCodes
from pymodbus.exceptions import ModbusIOException
from pymodbus.framer import FramerSocket
from pymodbus.pdu import DecodePDU, ExceptionResponse, ModbusPDU

from gateway.plc.maps import ModbusMap
from sim_plant.config import ModbusServerConfig
from sim_plant.log_limit import RateLimitedLog
from sim_plant.modbus_access import CURRENT_WRITER, Writer
from sim_plant.modbus_datastore import ImageRegisters
from sim_plant.modbus_tables import FUNCTION_TABLES
from sim_plant.process_image import ProcessImage
from sim_plant.server_handle import StopOnExit

log = logging.getLogger(__name__)

SERVED_FUNCTIONS = frozenset(FUNCTION_TABLES)
_MBAP = struct.Struct(">HHHB")  # transaction id, protocol id, length, unit id
_MAX_LENGTH = 254  # unit id + the largest PDU (253 bytes)
_Handle = TypeVar("_Handle", bound="ModbusServerHandle")


@dataclass(eq=False)
class ClientConnection:
    """One connection: who it is and when it last completed a request (or connected)."""

    writer: asyncio.StreamWriter
    peer: str
    last_active: float


class _Closing(Exception):
    """The connection is to be closed; the message says why (for the log)."""


class ModbusServerHandle(StopOnExit):
    """A running server; ``port`` is the bound port (useful when 0 was asked for)."""

    def __init__(
        self,
        registers: ImageRegisters,
        unit_id: int,
        image: ProcessImage,
        config: ModbusServerConfig,
    ) -> None:
        self._registers = registers
        self._unit_id = unit_id
        self._image = image
        self._config = config
        self._decoder = DecodePDU(is_server=True)
        self._framer = FramerSocket(self._decoder)
        self._clients: dict[asyncio.StreamWriter, ClientConnection] = {}
        self._tasks: set[asyncio.Task[None]] = set()
        self._log = RateLimitedLog(log)
        self._server: asyncio.Server | None = None
        self.host = ""
        self.port = 0

    @property
    def connections(self) -> int:
        """Connections held now (at most ``max_connections``)."""
        return len(self._clients)

    async def _listen(self, host: str, port: int) -> None:
        self._server = await asyncio.start_server(self._serve_connection, host, port)
        self.host, self.port = self._server.sockets[0].getsockname()[:2]

    async def _serve_connection(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        """Answer one client's requests in order until it disconnects, idles or the server stops."""
        if self._server is None or not self._server.is_serving():
            writer.transport.abort()  # accepted just before stop(), which could not see it
            return
        task = asyncio.current_task()
        assert task is not None  # always called as the connection's own task
        client = ClientConnection(writer, _peer(writer), asyncio.get_running_loop().time())
        if not self._make_room(client):
            writer.transport.abort()
            return
        self._clients[writer] = client
        self._tasks.add(task)
        try:
            while True:
                transaction_id, unit_id, pdu = await self._read_request(reader)
                await self._answer(writer, client, transaction_id, unit_id, pdu)
                client.last_active = asyncio.get_running_loop().time()
        except _Closing as reason:
            self._log.warning("closing the connection from %s: %s", client.peer, reason)
        except (asyncio.IncompleteReadError, ConnectionError):
            return  # the client went away
        finally:
            self._tasks.discard(task)
            self._clients.pop(writer, None)
            self._image.release_owner(client)
            writer.close()

    def _make_room(self, newcomer: ClientConnection) -> bool:
        """Below the limit, or after closing the connection silent longest; else False."""
        limit = self._config.max_connections
        if len(self._clients) < limit:
            return True
        others = [c for c in self._clients.values() if not self._image.ownership.owns(c)]
        if not others:
            self._log.warning(
                "connection limit %d reached: closing the new connection from %s at once",
                limit,
                newcomer.peer,
            )
            return False
        oldest = min(others, key=lambda c: c.last_active)
        del self._clients[oldest.writer]
        oldest.writer.transport.abort()
        self._log.warning(
            "connection limit %d reached: closed the connection from %s, silent for %.1f s, "
            "for a new one from %s",
            limit,
            oldest.peer,
            newcomer.last_active - oldest.last_active,
            newcomer.peer,
        )
        return True

    async def _read_request(self, reader: asyncio.StreamReader) -> tuple[int, int, bytes]:
        """(transaction id, unit id, PDU) of the next request, within the idle and frame bounds."""
        loop = asyncio.get_running_loop()
        idle_deadline = loop.time() + self._config.idle_timeout_s
        started = False
        try:
            async with asyncio.timeout_at(idle_deadline) as deadline:
                first = await reader.readexactly(1)
                started = True
                deadline.reschedule(min(idle_deadline, loop.time() + self._config.frame_timeout_s))
                header = first + await reader.readexactly(_MBAP.size - 1)
                transaction_id, protocol_id, length, unit_id = _MBAP.unpack(header)
                if protocol_id != 0 or not 2 <= length <= _MAX_LENGTH:
                    raise _Closing("malformed MBAP header")
                pdu = await reader.readexactly(length - 1)
        except TimeoutError:
            if started:
                bound = self._config.frame_timeout_s
                raise _Closing(f"a request took longer than {bound:g} s to arrive") from None
            raise _Closing(f"no request for {self._config.idle_timeout_s:g} s") from None
        return transaction_id, unit_id, pdu

    async def _answer(
        self,
        writer: asyncio.StreamWriter,
        client: ClientConnection,
        transaction_id: int,
        unit_id: int,
        pdu: bytes,
    ) -> None:
        """Answer one request in full before the next is read: the one step a server that
        must misbehave on purpose (a test's broken PLC) changes."""
        response = await self._respond(client, unit_id, pdu)
        writer.write(self.frame(response, transaction_id, unit_id))
        await writer.drain()

    def frame(self, response: ModbusPDU, transaction_id: int, unit_id: int) -> bytes:
        """The MBAP frame that carries ``response`` to the request ``transaction_id``."""
        response.transaction_id = transaction_id
        response.dev_id = unit_id
        return self._framer.buildFrame(response)

    async def _respond(self, client: ClientConnection, unit_id: int, pdu: bytes) -> ModbusPDU:
        function_code = pdu[0]
        if unit_id != self._unit_id:
            return ExceptionResponse(function_code, ExcCodes.GATEWAY_NO_RESPONSE)
        if function_code not in SERVED_FUNCTIONS:
            return ExceptionResponse(function_code, ExcCodes.ILLEGAL_FUNCTION)
        try:
            request = self._decoder.decode(pdu)
        except ModbusIOException:  # pymodbus 3.16.3 raises where 3.16.1 returned None
            request = None
        if request is None:
            return ExceptionResponse(function_code, ExcCodes.ILLEGAL_VALUE)
        writer = Writer(client, client.peer)
        CURRENT_WRITER.set(writer)  # this connection's task's own (see modbus_access)
        try:
            # the tables offer the two coroutines a request's datastore_update calls; its
            # annotation names pymodbus's own context class
            response = await request.datastore_update(self._registers.context, unit_id)  # type: ignore[arg-type]
        except Exception:
            log.exception("request %s failed in the datastore", request)
            return ExceptionResponse(function_code, ExcCodes.DEVICE_FAILURE)
        if writer.refusal is not None:
            self._log.warning("refused an output write from %s: %s", client.peer, writer.refusal)
        return response

    async def stop(self) -> None:
        """Stop listening and drop every client connection (clients see the PLC go away)."""
        if self._server is None:
            return
        self._server.close()
        # Aborting the transports ends each handler through its read (or drain) failing;
        # cancelling the handler tasks instead makes Python 3.11's StreamReaderProtocol log a
        # spurious CancelledError traceback.
        tasks = list(self._tasks)
        for writer in list(self._clients):
            writer.transport.abort()
        await asyncio.gather(*tasks, return_exceptions=True)
        await self._server.wait_closed()
        self._server = None
        self._log.flush()
        self._registers.log.flush()


def _peer(writer: asyncio.StreamWriter) -> str:
    address = writer.get_extra_info("peername")
    return f"{address[0]}:{address[1]}" if address else "an unknown peer"


@overload
async def serve_modbus(
    image: ProcessImage,
    modbus_map: ModbusMap,
    host: str = ...,
    port: int | None = ...,
    config: ModbusServerConfig | None = ...,
) -> ModbusServerHandle: ...
@overload
async def serve_modbus(
    image: ProcessImage,
    modbus_map: ModbusMap,
    host: str = ...,
    port: int | None = ...,
    config: ModbusServerConfig | None = ...,
    *,
    handle_type: type[_Handle],
) -> _Handle: ...
async def serve_modbus(
    image: ProcessImage,
    modbus_map: ModbusMap,
    host: str = "127.0.0.1",
    port: int | None = None,
    config: ModbusServerConfig | None = None,
    handle_type: type[ModbusServerHandle] = ModbusServerHandle,
) -> ModbusServerHandle:
    """Start serving ``image``; ``port`` defaults to the map's, 0 picks a free one.
    ``handle_type`` may be a subclass that answers differently (see ``_answer``)."""
    handle = handle_type(
        ImageRegisters(image, modbus_map),
        modbus_map.unit_id,
        image,
        config or ModbusServerConfig(),
    )
    await handle._listen(host, modbus_map.port if port is None else port)
    log.info("Modbus server for unit %d on %s:%d", modbus_map.unit_id, handle.host, handle.port)
    return handle
