"""Read a Modbus map one tag at a time, never writing: the I/O checkout's view of the PLC.

The link reads whole requests and fails a cycle on the first bad answer, which is right for
control and useless for commissioning: a wrong address in a merged read hides which tag it
was. Here every tag (inputs, sensors, and the outputs' current values, which a client may
read as an HMI does) is read by a request of its own, so the PLC's answer is that tag's:
"exception 2, illegal data address" names the address that is not there. Values go through
the link's codec (``register_codec.decode_entry``), so a tag reads here as the link would
decode it; the raw number is decoded from the same words without scaling.

Nothing is written: a PLC that gives its outputs to the client whose heartbeat moves (the
soft-PLC does, ``sim_plant.output_owner``) is never claimed, so this runs beside a running
gateway. ``heartbeat_moving`` reads the outputs' heartbeat twice to say whether one does.

pymodbus 3.16 sends one transaction at a time per connection, so the requests go one after
the other, each bounded by ``timeout_s``; the latency burst repeats the map's own cycle
reads (``modbus_requests.input_reads``), the requests the gateway's cycle would send.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Sequence
from typing import Literal

from pydantic import BaseModel, ConfigDict
from pymodbus.client import AsyncModbusTcpClient
from pymodbus.exceptions import ModbusException, ModbusIOException
from pymodbus.pdu import ModbusPDU

from gateway.plc.maps import BIT_TABLES, TABLE_NAMES, ModbusMap, RegisterEntry, Table
from gateway.plc.modbus_requests import HEARTBEAT, input_reads
from gateway.plc.register_codec import decode_entry
from gateway.plc.tag_list import Tag, modbus_tags
from gateway.plc.timing import LatencySummary

Status = Literal["ok", "failed", "implausible"]
_READS: dict[Table, str] = {
    "coil": "read_coils",
    "discrete": "read_discrete_inputs",
    "holding": "read_holding_registers",
    "input": "read_input_registers",
}
# Exception codes as the Modbus Application Protocol Specification v1.1b3 names them.
_EXCEPTIONS = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "server device failure",
    5: "acknowledge",
    6: "server device busy",
    8: "memory parity error",
    10: "gateway path unavailable",
    11: "gateway target device failed to respond",
}


class TagReading(BaseModel):
    """One tag as read: its raw number (unscaled), its value in units, and the verdict.

    ``answer`` is the PLC's answer where the read failed ("exception 2, illegal data
    address", "no answer within 100 ms") or why the value is implausible.
    """

    model_config = ConfigDict(frozen=True)

    tag: Tag
    raw: float | int | bool | None = None
    value: float | int | bool | None = None
    status: Status = "ok"
    answer: str = ""

    @property
    def place(self) -> str:
        """The tag's address as the profile numbers it: "holding register 40001"."""
        table = TABLE_NAMES[self.tag.table] if self.tag.table != "node" else "node"
        return f"{table} {self.tag.address}"

    def failure(self) -> str:
        """The one line ``io check`` prints for a failing tag."""
        return f"{self.tag.signal}: {self.place}: {self.answer}"


class PlcAnswer(Exception):
    """A request the PLC did not answer with data: the message is its answer."""


def exception_text(code: int) -> str:
    """ "exception 2, illegal data address": the code and its name in the Modbus spec."""
    name = _EXCEPTIONS.get(code)
    return f"exception {code}, {name}" if name else f"exception {code}"


def _unscaled(entry: RegisterEntry) -> RegisterEntry:
    """``entry`` read as its raw number: no scaling, and a bit's whole word."""
    changes: dict[str, object] = {"scale": 1.0, "offset": 0.0, "raw": None, "value": None}
    if entry.type in ("bit", "bits"):
        changes.update(type="uint16", bit=None, bits=None, invert=False)
    return entry.model_copy(update=changes)


class TagReader:
    """One Modbus TCP connection that reads tags and nothing else."""

    def __init__(self, modbus_map: ModbusMap, timeout_s: float) -> None:
        self._map = modbus_map
        self._timeout = timeout_s
        self._order = modbus_map.default_order
        self._client: AsyncModbusTcpClient | None = None
        self._entries = {
            (tag.direction, tag.signal): entry
            for tag, entry in zip(modbus_tags(modbus_map), self._all_entries(), strict=True)
        }

    def _all_entries(self) -> list[RegisterEntry]:
        m = self._map
        blocks = (*m.input_blocks(), *m.output_blocks(), *m.sensor_blocks())
        return [entry for _, block in blocks for entry in block.entries]

    async def __aenter__(self) -> TagReader:
        client = AsyncModbusTcpClient(
            self._map.host,
            port=self._map.port,
            timeout=max(2 * self._timeout, 1.0),
            retries=0,
            reconnect_delay=0,
        )
        if not await client.connect():
            client.close()
            raise ConnectionError(
                f"no Modbus TCP connection to {self._map.host}:{self._map.port} "
                "(refused, or no answer to the handshake)"
            )
        self._client = client
        return self

    async def __aexit__(self, *_: object) -> None:
        if self._client is not None:
            self._client.close()

    async def _request(
        self, table: Table, start: int, count: int
    ) -> Sequence[int] | Sequence[bool]:
        client = self._client
        assert client is not None, "used outside 'async with'"
        read = getattr(client, _READS[table])
        try:
            async with asyncio.timeout(self._timeout):
                response: ModbusPDU = await read(start, count=count, device_id=self._map.unit_id)
        except (TimeoutError, ModbusIOException):
            raise PlcAnswer(f"no answer within {self._timeout * 1000:g} ms") from None
        except (ModbusException, OSError) as error:
            raise PlcAnswer(f"connection failed: {error}") from None
        if response.isError():
            raise PlcAnswer(exception_text(response.exception_code))
        data = response.bits if table in BIT_TABLES else response.registers
        if len(data) < count:
            raise PlcAnswer(f"{len(data)} values in the answer, asked for {count}")
        return list(data[:count])

    async def read(self, tag: Tag) -> TagReading:
        """``tag`` read by a request of its own; its reading, failed or not."""
        entry = self._entries[(tag.direction, tag.signal)]
        try:
            data = await self._request(entry.table, entry.at, entry.width)
        except PlcAnswer as answer:
            return TagReading(tag=tag, status="failed", answer=str(answer))
        raw = decode_entry(_unscaled(entry), data, 0, self._order)
        value = decode_entry(entry, data, 0, self._order)
        if entry.raw is not None and not entry.raw[0] <= float(raw) <= entry.raw[1]:
            low, high = entry.raw
            return TagReading(
                tag=tag,
                raw=raw,
                status="implausible",
                answer=f"implausible, raw {raw} outside raw = [{low:g}, {high:g}]",
            )
        if isinstance(value, float) and not math.isfinite(value):
            return TagReading(tag=tag, raw=raw, status="implausible", answer=f"implausible, {raw}")
        return TagReading(tag=tag, raw=raw, value=value)

    async def read_all(self, tags: Sequence[Tag]) -> list[TagReading]:
        """Every readable tag of ``tags`` (constants are the gateway's, not read)."""
        return [await self.read(tag) for tag in tags if tag.constant is None]

    async def latency(self, rounds: int, readings: Sequence[TagReading] = ()) -> LatencySummary:
        """Round trips of the map's cycle reads, ``rounds`` requests in all. Where one of
        those fails (a bad tag in it), the requests of the tags in ``readings`` that read are
        timed instead; PlcAnswer if a timed request fails all the same."""
        spans = [(r.table, r.start, r.count) for r in input_reads(self._map)]
        try:
            for table, start, count in spans:
                await self._request(table, start, count)
        except PlcAnswer:
            entries = [self._entries[(r.tag.direction, r.tag.signal)] for r in readings]
            spans = [
                (e.table, e.at, e.width)
                for r, e in zip(readings, entries, strict=True)
                if r.status != "failed"
            ]
            if not spans:
                raise
        samples: list[float] = []
        for index in range(rounds):
            table, start, count = spans[index % len(spans)]
            began = time.perf_counter()
            await self._request(table, start, count)
            samples.append(time.perf_counter() - began)
        return LatencySummary.of(samples)

    async def heartbeat(self) -> int | None:
        """The heartbeat the outputs hold now (what the gateway wrote last), None if the
        map has none or it does not read."""
        entry = self._entries.get(("output", HEARTBEAT))
        if entry is None:
            return None
        try:
            data = await self._request(entry.table, entry.at, entry.width)
        except PlcAnswer:
            return None
        return int(decode_entry(entry, data, 0, self._order))
