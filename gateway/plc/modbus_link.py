"""The PLC link over Modbus TCP (``modbus_connection.ModbusConnection``, frames by pymodbus).

Each cycle costs the requests ``gateway.plc.modbus_requests`` derives from the map
(docs/DESIGN.md sections 6.1 and 6.4): one read per declared block (``start``/``count``) and
the fewest reads that cover every other input, each table by its own function (FC1 coils,
FC2 discrete inputs, FC3 holding registers, FC4 input registers); then the output writes,
FC16 / FC15, or FC6 / FC5 one register or coil at a time where the map says
``write = "single"``. A two-axis map with declared blocks reads two input blocks and writes
two output blocks, in map order, and merges them into one process image. ``read_sensors``
reads the soft-PLC's evaluation entries when the map has them. The requests go one after
the other, one transaction on the wire at a time, so a PLC that serialises needs nothing
else; the profile's timing check counts them (``modbus_requests.requests_per_cycle``).
Every request is bounded by ``request_timeout_s`` through ``asyncio.timeout``; connecting
by twice that: a PLC that cannot finish a TCP handshake within two request timeouts could
not serve the cycle either, and the next attempt comes with the backoff. All outputs are
encoded before the first request is sent, so a value that does not fit its register sends
nothing at all; the requests are not written atomically, and the PLC may scan between them,
as it may between any two requests. Each read's request PDU is built once, with the map:
only its transaction id changes from cycle to cycle.

With ``read_with_write`` (FC23, where the PLC offers it) a holding-register write also reads
an input block (``modbus_requests.reads_with_writes``: the block of the same axis), and the
next ``read_inputs`` takes those registers instead of asking again: one request for two,
which on a two-axis map halves the cycle's round trips, and with them the PLC's work. The
function writes first and then reads, so those inputs are what the PLC held when the last
write arrived: the cycle acts on inputs one cycle old (a button is seen a cycle later, and
an observer fed a measured speed follows it one cycle late). Inputs carried longer than 1.5
cycles (the cycle ran late), or by a write that failed, are not used: the read asks afresh.

The connection is kept by ``PlcLink``'s task. Nothing is retried: a retry would resend an
old request after its deadline, and the cycle sends fresh outputs every cycle anyway.

What a failure does to the connection: one closed by the PLC, or a transport error, drops it
at once, and a request on the wire then fails at once too. A timeout keeps it: the
connection matches every answer to its request by transaction id and discards one that
belongs to an earlier request, so a late answer is never taken for the next one. An answer
that is not the one asked for keeps it too, and raises ``PlcAnswerError``: a Modbus
exception response (with its code), a register count or write echo that does not match the
request, and an answer whose PDU does not decode at all. While not connected, reads and
writes raise ``LinkError`` at once; the cycle never waits for a connection. Counters count
requests that went on the wire.

Decoded values become ``PlcInputs``/``PlantSensors`` through ``model_validate``: measured with
pydantic 2.14, validating the lab-rig inputs costs 1.8 us against 4.2 us for
``model_construct``, so there is nothing to gain by skipping validation.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Sequence

from pymodbus.constants import ExcCodes
from pymodbus.pdu import ModbusPDU
from pymodbus.pdu.bit_message import (
    ReadCoilsRequest,
    ReadDiscreteInputsRequest,
    WriteMultipleCoilsRequest,
    WriteSingleCoilRequest,
)
from pymodbus.pdu.register_message import (
    ReadHoldingRegistersRequest,
    ReadInputRegistersRequest,
    ReadWriteMultipleRegistersRequest,
    WriteMultipleRegistersRequest,
    WriteSingleRegisterRequest,
)

from gateway.plc.link import PlcLink
from gateway.plc.maps import ModbusMap, Table
from gateway.plc.modbus_connection import ModbusConnection, UndecodableAnswer
from gateway.plc.modbus_requests import (
    Request,
    input_reads,
    output_writes,
    reads_with_writes,
    sensor_reads,
    single_writes,
)
from gateway.plc.signal_names import inputs_from_signals, sensors_from_signals, signals_of_outputs
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import ControlConfig

# pymodbus's framer logs an ERROR for every frame it drops (a tolerated event here, see the
# failure policy); the link counts and reports failures itself, so only pymodbus's critical
# messages are let through.
logging.getLogger("pymodbus.logging").setLevel(logging.CRITICAL)


def _exception_name(code: int) -> str:
    try:
        return ExcCodes(code).name.lower().replace("_", " ")
    except ValueError:
        return "unknown"


_READS: dict[Table, tuple[int, type[ModbusPDU]]] = {
    "coil": (1, ReadCoilsRequest),
    "discrete": (2, ReadDiscreteInputsRequest),
    "holding": (3, ReadHoldingRegistersRequest),
    "input": (4, ReadInputRegistersRequest),
}


class ModbusLink(PlcLink):
    """Modbus TCP connection to one PLC, per the profile's map and control timings."""

    def __init__(self, modbus_map: ModbusMap, control: ControlConfig) -> None:
        super().__init__(control, f"{modbus_map.host}:{modbus_map.port}")
        self._map = modbus_map
        self._timeout = control.request_timeout_s
        self._order = modbus_map.default_order
        self._input_reads = self._read_pdus(input_reads(modbus_map))
        self._sensor_reads = self._read_pdus(sensor_reads(modbus_map))
        self._writes = tuple(
            zip(output_writes(modbus_map), reads_with_writes(modbus_map), strict=True)
        )
        carried = {read for _write, read in self._writes if read is not None}
        self._fresh_reads = tuple(pair for pair in self._input_reads if pair[0] not in carried)
        # the inputs the last write read (FC23) and when; taken by the next read if fresh
        self._carried: tuple[dict[str, float | int | bool], float] | None = None
        self._carried_age_s = 1.5 * control.cycle_s
        self._connection: ModbusConnection | None = None

    def _read_pdus(self, requests: tuple[Request, ...]) -> tuple[tuple[Request, ModbusPDU], ...]:
        """Each read with its request PDU, built once (see the module's docstring)."""
        unit = self._map.unit_id
        return tuple(
            (
                request,
                _READS[request.table][1](address=request.start, count=request.count, dev_id=unit),
            )
            for request in requests
        )

    async def _connect(self) -> None:
        generation = self._generation
        self._connection = await ModbusConnection.open(
            self._map.host,
            self._map.port,
            2 * self._timeout,
            lambda: self._drop(generation, "connection closed by the PLC"),
        )

    async def _disconnect(self) -> None:
        connection, self._connection = self._connection, None
        if connection is not None:
            connection.close()

    async def _read_inputs(self) -> PlcInputs:
        carried, self._carried = self._carried, None
        if carried is not None and self.clock.now() - carried[1] <= self._carried_age_s:
            values = carried[0] | await self._read_all(self._fresh_reads)
        else:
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
        writes = [(w, read, w.encode(values, self._order)) for w, read in self._writes]
        self._carried = None
        carried: dict[str, float | int | bool] = {}
        for request, read, data in writes:
            if self._map.write == "single":
                for address, item in single_writes(request, data):
                    await self._write_one(request, address, item)
            elif read is not None:
                carried |= await self._write_and_read(request, [int(w) for w in data], read)
            else:
                await self._write_many(request, data)
        if carried:
            self._carried = carried, self.clock.now()
        self.last_written = values

    async def _write_and_read(
        self, request: Request, words: list[int], read: Request
    ) -> dict[str, float | int | bool]:
        """One FC23 request: ``words`` written, then ``read``'s registers read (in that
        order, as the function defines it); the answer carries the read alone."""
        pdu = ReadWriteMultipleRegistersRequest(
            read_address=read.start,
            read_count=read.count,
            write_address=request.start,
            write_registers=words,
            dev_id=self._map.unit_id,
        )
        response = await self._exchange(f"{request.what} and {read.what}", pdu)
        if response.function_code != 23 or len(response.registers) != read.count:
            raise self._refused(
                f"{request.what} and {read.what}: {len(response.registers)} registers in the "
                f"answer (function {response.function_code}), expected {read.count}"
            )
        return read.decode(list(response.registers), self._order)

    async def _write_many(self, request: Request, data: list[int] | list[bool]) -> None:
        """One FC16 (registers) or FC15 (coils) request and its echo checked."""
        unit = self._map.unit_id
        pdu: ModbusPDU
        if request.bits:
            pdu = WriteMultipleCoilsRequest(
                address=request.start, bits=[bool(b) for b in data], dev_id=unit
            )
            expected = 15
        else:
            words = [int(w) for w in data]
            pdu = WriteMultipleRegistersRequest(address=request.start, registers=words, dev_id=unit)
            expected = 16
        response = await self._exchange(request.what, pdu)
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
        echoed: int | bool | None
        if request.bits:
            response = await self._exchange(
                request.what,
                WriteSingleCoilRequest(address=address, bits=[bool(item)], dev_id=unit),
            )
            expected = 5
            echoed = bool(response.bits[0]) if response.bits else None
        else:
            response = await self._exchange(
                request.what,
                WriteSingleRegisterRequest(address=address, registers=[int(item)], dev_id=unit),
            )
            expected = 6
            echoed = response.registers[0] if response.registers else None
        if (response.function_code, response.address, echoed) != (expected, address, item):
            raise self._refused(
                f"{request.what}: answered {echoed} at {response.address} "
                f"(function {response.function_code}), wrote {item} at {address}"
            )

    async def _read_all(
        self, requests: tuple[tuple[Request, ModbusPDU], ...]
    ) -> dict[str, float | int | bool]:
        """Every request of one kind, one after the other, merged (their signals are
        disjoint)."""
        values: dict[str, float | int | bool] = {}
        for request, pdu in requests:
            values.update(await self._read(request, pdu))
        return values

    async def _read(self, request: Request, pdu: ModbusPDU) -> dict[str, float | int | bool]:
        """One request by the function its table reads with (FC1, FC2, FC3 or FC4)."""
        response = await self._exchange(request.what, pdu)
        data: Sequence[int] | Sequence[bool] = response.bits if request.bits else response.registers
        # a bit read answers whole bytes: up to 7 padding bits after the last one asked for
        usable = len(data) >= request.count if request.bits else len(data) == request.count
        function = _READS[request.table][0]
        if response.function_code != function or not usable:
            unit_name = "bits" if request.bits else "registers"
            raise self._refused(
                f"{request.what}: {len(data)} {unit_name} in the answer "
                f"(function {response.function_code}), expected {request.count}"
            )
        return request.decode(list(data[: request.count]), self._order)

    async def _exchange(self, what: str, pdu: ModbusPDU) -> ModbusPDU:
        connection = self._connection
        assert connection is not None  # connected, so the connection exists
        generation = self._generation
        self.counters.requests += 1
        sent = time.perf_counter()
        try:
            async with asyncio.timeout(self._timeout):
                response = await connection.execute(pdu)
        except TimeoutError as error:
            self.counters.timeouts += 1
            raise self._error(f"{what}: no answer within {self._timeout * 1000:g} ms") from error
        except UndecodableAnswer:
            raise self._refused(f"{what}: the answer does not decode") from None
        except OSError as error:  # ConnectionError among them: the connection went
            raise self._fail(generation, f"{what}: {error}") from error
        self.on_answer(time.perf_counter() - sent)
        if response.isError():
            code = response.exception_code
            raise self._refused(f"{what}: Modbus exception code {code} ({_exception_name(code)})")
        return response
