"""The PLC link over Modbus TCP (pymodbus ``AsyncModbusTcpClient``).

Each cycle costs the requests ``gateway.plc.modbus_requests`` derives from the map
(docs/DESIGN.md sections 6.1 and 6.4): one read per declared block (``start``/``count``) and
the fewest reads that cover every other input, each table by its own function (FC1 coils,
FC2 discrete inputs, FC3 holding registers, FC4 input registers); then the output writes,
FC16 / FC15, or FC6 / FC5 one register or coil at a time where the map says
``write = "single"``. A two-axis map with declared blocks reads two input blocks and writes
two output blocks, in map order, and merges them into one process image. ``read_sensors``
reads the soft-PLC's evaluation entries when the map has them. The requests go one after
the other: pymodbus 3.16's client holds a lock around each transaction
(``TransactionManager.execute``), so requests on one connection cannot overlap, and a PLC
that serialises needs nothing else; the profile's timing check counts them
(``modbus_requests.requests_per_cycle``). Every request is bounded by
``request_timeout_s`` through ``asyncio.timeout``. All outputs are encoded before the first
request is sent, so a value that does not fit its register sends nothing at all; the
requests are not written atomically, and the PLC may scan between them, as it may between
any two requests.
pymodbus gets twice that as its own timeout, so ours always fires first: pymodbus counts its
own timeouts and closes the connection after four in a row, a policy by count that must not
act beside the one by time in ``LinkHealth``. pymodbus uses the same timeout for connecting:
a PLC that cannot finish a TCP handshake within two request timeouts could not serve the
cycle either, and the next attempt comes with the backoff.

The connection is kept by ``PlcLink``'s task, not by pymodbus. The client is built with
``retries=0``: a retry would resend an old request after its deadline, and the cycle sends
fresh outputs every cycle anyway. It is also built with ``reconnect_delay=0``, with which
pymodbus 3.16 does not reconnect by itself (the busy loop that setting once caused was fixed
in 3.5, pymodbus #1794): two reconnect mechanisms would fight over the one transport.

What a failure does to the connection: one closed by the PLC, or a transport error, drops it
at once. A timeout keeps it: pymodbus checks the transaction id of every answer and skips one
that belongs to an earlier request, so a late answer is never taken for the next one. An
answer that is not the one asked for keeps it too, and raises ``PlcAnswerError``: a Modbus
exception response (with its code), a register count or write echo that does not match the
request, and an answer whose PDU does not decode at all. pymodbus 3.16 raises out of
``data_received`` on the last kind, and asyncio then logs a traceback and closes the
transport; ``_screen``, pymodbus's packet hook, holds such an answer back instead, and the
request that waited for it fails as a wrong answer when its timeout ends. pymodbus clears its
receive buffer with every request it sends, so the stream stays in step. While not
connected, reads and writes raise ``LinkError`` at once; the cycle never waits for a
connection. A request already on the wire when the PLC closes the connection still runs into
its timeout (pymodbus does not fail it early), which stays within one cycle. Counters count
requests that went on the wire.

Decoded values become ``PlcInputs``/``PlantSensors`` through ``model_validate``: measured with
pydantic 2.14, validating the lab-rig inputs costs 1.8 us against 4.2 us for
``model_construct``, so there is nothing to gain by skipping validation.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable, Sequence

from pymodbus.client import AsyncModbusTcpClient
from pymodbus.constants import ExcCodes
from pymodbus.exceptions import ModbusException, ModbusIOException
from pymodbus.framer import FramerSocket
from pymodbus.pdu import DecodePDU, ModbusPDU

from gateway.plc.link import LinkError, PlcLink
from gateway.plc.maps import ModbusMap, Table
from gateway.plc.modbus_requests import (
    Request,
    input_reads,
    output_writes,
    sensor_reads,
    single_writes,
)
from gateway.plc.signal_names import inputs_from_signals, sensors_from_signals, signals_of_outputs
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import ControlConfig

# pymodbus logs an ERROR with a hex dump of its last frames for every late answer it
# discards (a tolerated event here, see the failure policy); the link counts and reports
# failures itself, so only pymodbus's critical messages are let through.
logging.getLogger("pymodbus.logging").setLevel(logging.CRITICAL)


def _exception_name(code: int) -> str:
    try:
        return ExcCodes(code).name.lower().replace("_", " ")
    except ValueError:
        return "unknown"


_READS: dict[Table, tuple[int, str]] = {
    "coil": (1, "read_coils"),
    "discrete": (2, "read_discrete_inputs"),
    "holding": (3, "read_holding_registers"),
    "input": (4, "read_input_registers"),
}


class ModbusLink(PlcLink):
    """Modbus TCP connection to one PLC, per the profile's map and control timings."""

    def __init__(self, modbus_map: ModbusMap, control: ControlConfig) -> None:
        super().__init__(control, f"{modbus_map.host}:{modbus_map.port}")
        self._map = modbus_map
        self._timeout = control.request_timeout_s
        self._order = modbus_map.default_order
        self._input_reads = input_reads(modbus_map)
        self._sensor_reads = sensor_reads(modbus_map)
        self._writes = output_writes(modbus_map)
        self._client: AsyncModbusTcpClient | None = None
        self._framer = FramerSocket(DecodePDU(is_server=False))  # screens answers
        self._undecodable = False  # an answer to the request in flight was held back

    async def _connect(self) -> None:
        if self._client is None:
            # pymodbus binds the client to the running loop: created here, not in __init__.
            self._client = AsyncModbusTcpClient(
                self._map.host,
                port=self._map.port,
                timeout=2 * self._timeout,
                retries=0,
                reconnect_delay=0,
                trace_connect=self._on_transport,
                trace_packet=self._screen,
            )
        if not await self._client.connect():
            if await self._connection_refused():
                raise ConnectionRefusedError(f"connection refused by {self.peer}")
            raise LinkError("no connection within the timeout")

    async def _connection_refused(self) -> bool:
        """Whether the PLC refuses connections: pymodbus's connect answers only False,
        so after a failed attempt one plain TCP connection says why (a refusal comes back
        at once; anything else is left to the timeout's wording)."""
        try:
            async with asyncio.timeout(2 * self._timeout):
                _reader, writer = await asyncio.open_connection(self._map.host, self._map.port)
        except ConnectionRefusedError:
            return True
        except (OSError, TimeoutError):
            return False
        writer.close()
        return False

    async def _disconnect(self) -> None:
        if self._client is not None:
            self._client.close()

    async def _read_inputs(self) -> PlcInputs:
        values = await self._read_all(self._input_reads)
        self.last_read = values
        return self._validated(inputs_from_signals, "read inputs", values)

    async def read_sensors(self) -> PlantSensors | None:
        if not self._sensor_reads:
            return None
        if not self.connected:
            raise self._not_connected("read sensors")
        values = await self._read_all(self._sensor_reads)
        return self._validated(sensors_from_signals, "read sensors", values)

    async def _write_outputs(self, outputs: PlcOutputs) -> None:
        values = signals_of_outputs(outputs)
        writes = [(request, request.encode(values, self._order)) for request in self._writes]
        for request, data in writes:
            if self._map.write == "single":
                for address, item in single_writes(request, data):
                    await self._write_one(request, address, item)
            else:
                await self._write_many(request, data)
        self.last_written = values

    async def _write_many(self, request: Request, data: list[int] | list[bool]) -> None:
        """One FC16 (registers) or FC15 (coils) request and its echo checked."""
        unit = self._map.unit_id
        if request.bits:
            bits = [bool(b) for b in data]
            response = await self._exchange(
                request.what, lambda c: c.write_coils(request.start, bits, device_id=unit)
            )
            expected = 15
        else:
            words = [int(w) for w in data]
            response = await self._exchange(
                request.what, lambda c: c.write_registers(request.start, words, device_id=unit)
            )
            expected = 16
        if (response.function_code, response.address, response.count) != (
            expected,
            request.start,
            len(data),
        ):
            raise self._refused(
                f"{request.what}: answered {response.count} at {response.address} "
                f"(function {response.function_code}), "
                f"asked for {len(data)} at {request.start}"
            )

    async def _write_one(self, request: Request, address: int, item: int | bool) -> None:
        """One FC6 (register) or FC5 (coil) request and its echo checked."""
        unit = self._map.unit_id
        if request.bits:
            response = await self._exchange(
                request.what, lambda c: c.write_coil(address, bool(item), device_id=unit)
            )
            expected = 5
            echoed: int | bool | None = bool(response.bits[0]) if response.bits else None
        else:
            response = await self._exchange(
                request.what, lambda c: c.write_register(address, int(item), device_id=unit)
            )
            expected = 6
            echoed = response.registers[0] if response.registers else None
        if (response.function_code, response.address, echoed) != (expected, address, item):
            raise self._refused(
                f"{request.what}: answered {echoed} at {response.address} "
                f"(function {response.function_code}), wrote {item} at {address}"
            )

    async def _read_all(self, requests: tuple[Request, ...]) -> dict[str, float | int | bool]:
        """Every request of one kind, one after the other (pymodbus's client sends one
        transaction at a time), merged (their signals are disjoint)."""
        values: dict[str, float | int | bool] = {}
        for request in requests:
            values.update(await self._read(request))
        return values

    async def _read(self, request: Request) -> dict[str, float | int | bool]:
        """One request by the function its table reads with (FC1, FC2, FC3 or FC4)."""
        function, read = _READS[request.table]
        unit = self._map.unit_id
        response = await self._exchange(
            request.what,
            lambda client: getattr(client, read)(
                request.start, count=request.count, device_id=unit
            ),
        )
        data: Sequence[int] | Sequence[bool] = response.bits if request.bits else response.registers
        # a bit read answers whole bytes: up to 7 padding bits after the last one asked for
        usable = len(data) >= request.count if request.bits else len(data) == request.count
        if response.function_code != function or not usable:
            unit_name = "bits" if request.bits else "registers"
            raise self._refused(
                f"{request.what}: {len(data)} {unit_name} in the answer "
                f"(function {response.function_code}), expected {request.count}"
            )
        return request.decode(list(data[: request.count]), self._order)

    async def _exchange(
        self, what: str, request: Callable[[AsyncModbusTcpClient], Awaitable[ModbusPDU]]
    ) -> ModbusPDU:
        client = self._client
        assert client is not None  # connected, so the client exists
        generation = self._generation
        self._undecodable = False
        self.counters.requests += 1
        sent = time.perf_counter()
        try:
            async with asyncio.timeout(self._timeout):
                response = await request(client)
        except (TimeoutError, ModbusIOException) as error:
            # ModbusIOException is pymodbus's own timeout, should it ever win the race.
            if self._undecodable:
                raise self._refused(f"{what}: the answer does not decode") from None
            self.counters.timeouts += 1
            raise self._error(f"{what}: no answer within {self._timeout * 1000:g} ms") from error
        except (ModbusException, OSError) as error:
            raise self._fail(generation, f"{what}: {error}") from error
        self.on_answer(time.perf_counter() - sent)
        if response.isError():
            code = response.exception_code
            raise self._refused(f"{what}: Modbus exception code {code} ({_exception_name(code)})")
        return response

    def _screen(self, sending: bool, packet: bytes) -> bytes:
        """pymodbus's packet hook: hold back an answer pymodbus would raise on (see above)."""
        if sending or self._decodes(packet):
            return packet
        self._undecodable = True
        return b""

    def _decodes(self, packet: bytes) -> bool:
        """Whether every complete frame in ``packet`` decodes (an incomplete one may yet)."""
        offset = 0
        while offset < len(packet):
            try:
                used, _ = self._framer.handleFrame(packet[offset:], 0, 0)
            except ModbusIOException:
                return False
            if not used:
                return True
            offset += used
        return True

    def _on_transport(self, connected: bool) -> None:
        """pymodbus's trace_connect: called with False when the connection closed."""
        if not connected:
            self._drop(self._generation, "connection closed by the PLC")
