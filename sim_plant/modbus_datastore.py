"""The soft-PLC's Modbus tables as a live view of its process image.

The tables (`sim_plant.modbus_tables`: holding registers, input registers, coils and
discrete inputs) hold exactly the spans the gateway's link reads and writes for the map
(``gateway.plc.modbus_requests``: a declared block as one span, the other entries by table),
so the soft-PLC serves any map the gateway can read, with the Modbus semantics a real PLC has:

- addresses outside the spans are invalid: exception 2 (illegal data address);
- the inputs and sensors spans are read-only: a write is exception 2 as well (to the client
  the address is simply not writable);
- an outputs span keeps what was last written, so reading it back shows exactly that.

A map with several travel axes has entries per further axis (``ModbusMap.bridge``,
``ModbusMap.axes``); each is served the same way, and a write to one outputs span changes
only that span's signals in the image. Values go between the image and the tables by
their map names (``gateway.plc.signal_names``).

The tables' ``action`` hook, which runs after the address checks and before the values are
used, ties them to the :class:`ProcessImage`: a read refreshes the inputs and sensors spans
from the image at that moment (the plant updates it every millisecond, a cached copy would
be stale; a span is encoded again only when a value it carries has changed: equal by
``==``, so a float entry keeps the sign of a zero it was encoded with), and a write
decodes the whole outputs span as it will be after the write and hands it, with the
holding registers as written (every outputs span's), to
``image.accept_outputs``; values the image refuses are exception 3 (illegal data value)
and leave the tables unchanged. A plant value the map cannot encode (out of its register
range) is exception 4 (server device failure), never a crash.
A drive's whole status words (``image.input_words``, a SINAMICS ZSW1) are served over what
the map encodes at their address (holding registers).

The outputs have one owner (`sim_plant.output_owner`): a write to the outputs from a
connection that does not own them, or that does not claim them by changing the heartbeat
while nobody does, is refused (``modbus_access.REFUSED``) and leaves the registers
unchanged. When the PLC program has made the outputs safe (``image.safe_outs`` moved on),
the hook first rewrites every outputs span with the image's safe values, before it serves
any request: only the signals' own bits change (a bit the map does not describe stays), and
a reader sees run off and setpoint 0, what the PLC acts on.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

from pymodbus.constants import ExcCodes

from gateway.plc.maps import ModbusMap, Table
from gateway.plc.modbus_requests import Request, input_reads, output_writes, sensor_reads
from gateway.plc.register_codec import SignalValues
from gateway.plc.signal_names import Kind, axes_of, outputs_from_signals
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from sim_plant.log_limit import RateLimitedLog
from sim_plant.modbus_access import CURRENT_WRITER, REFUSED
from sim_plant.modbus_tables import ModbusTables, Span
from sim_plant.process_image import ProcessImage, map_values

log = logging.getLogger(__name__)


def _overlaps(request: Request, table: Table, address: int, count: int) -> bool:
    return (
        request.table == table
        and address < request.start + request.count
        and request.start < address + count
    )


class ImageRegisters:
    """The tables serving ``image`` per ``modbus_map``, and the context that runs them.

    ``context`` is what a request's ``datastore_update`` works on. ``log`` carries its
    warnings about refused writes, rate-limited: a client can send a bad write on every
    request. Every entry of the map is served, in the spans the gateway's link reads and
    writes (``gateway.plc.modbus_requests``: a declared block as one span, the other entries
    by table), every axis's; the map's own validation has refused overlapping entries.
    """

    def __init__(self, image: ProcessImage, modbus_map: ModbusMap) -> None:
        self.log = RateLimitedLog(log)
        self._image = image
        self._map = modbus_map
        self._order = modbus_map.default_order
        self._outputs = output_writes(modbus_map)
        kinds: tuple[Kind, ...] = ("inputs", "outputs", "sensors")
        self._axes = {kind: axes_of(modbus_map.signals_of(kind), kind) for kind in kinds}
        self._live: list[tuple[Request, Kind]] = [
            *((request, "inputs") for request in input_reads(modbus_map)),
            *((request, "sensors") for request in sensor_reads(modbus_map)),
        ]
        spans = [
            *(Span(r.table, r.start, r.count, readonly=True) for r, _ in self._live),
            *(Span(r.table, r.start, r.count, readonly=False) for r in self._outputs),
        ]
        self.context = ModbusTables(modbus_map.unit_id, spans, self._action)
        # The image's models by map name, kept while the image holds the very same model
        # (the soft-PLC republishes an unchanged one: `sim_plant.model_reuse`), and per live
        # span what its registers were last encoded from (those values by map name and the
        # input words, the objects, and the values they held for it): an idle crane's reads
        # skip mapping, collecting and encoding again what has not changed.
        self._mapped: dict[Kind, tuple[object, SignalValues]] = {}
        self._encoded: list[tuple[SignalValues, Mapping[int, int], tuple[object, ...]] | None]
        self._encoded = [None] * len(self._live)
        for request in self._outputs:
            self._store(request, request.encode(self._values("outputs"), self._order))
        self._safe_outs = image.safe_outs

    def _values(self, kind: Kind) -> SignalValues:
        """The image's ``kind`` by map name, every axis the map carries included (not to
        be changed: the same dict is handed out while the image holds the same model)."""
        image: PlcInputs | PlcOutputs | PlantSensors = getattr(self._image, kind)
        last = self._mapped.get(kind)
        if last is not None and last[0] is image:
            return last[1]
        values = map_values(image, self._axes[kind])
        self._mapped[kind] = (image, values)
        return values

    def _held(self, request: Request) -> list[int] | list[bool]:
        held = self.context.values[request.table]
        return [held[a] for a in range(request.start, request.start + request.count)]

    def _store(self, request: Request, data: list[int] | list[bool]) -> None:
        self.context.values[request.table].update(enumerate(data, start=request.start))

    def _output_words(self) -> dict[int, int]:
        """Every holding register of the outputs as held now (address -> word)."""
        held = self.context.values["holding"]
        return {
            address: int(held[address])
            for request in self._outputs
            if request.table == "holding"
            for address in range(request.start, request.start + request.count)
        }

    async def _action(
        self, table: Table, address: int, count: int, set_values: list[int] | list[bool] | None
    ) -> ExcCodes | None:
        """The tables' hook: runs after the address checks, before the values are used."""
        if self._image.safe_outs != self._safe_outs:
            self._write_safe()
        if set_values is None:
            return self._refresh(table, address, count)
        return self._accept(table, address, list(set_values))

    def _refresh(self, table: Table, address: int, count: int) -> ExcCodes | None:
        for index, (request, source) in enumerate(self._live):
            if not _overlaps(request, table, address, count):
                continue
            values, words = self._values(source), self._image.input_words
            last = self._encoded[index]
            if last is not None and last[0] is values and last[1] is words:
                continue  # encoded from these very objects (neither is changed in place)
            served = (
                *(values.get(entry.signal) for entry in request.entries if entry.signal),
                *words.items(),
            )
            if last is not None and served == last[2]:
                self._encoded[index] = (values, words, served)
                continue  # what the registers hold was encoded from these very values
            try:
                data = request.encode(values, self._order)
            except (ValueError, OverflowError) as error:
                self.log.warning("cannot encode the plant's values at %d: %s", request.start, error)
                return ExcCodes.DEVICE_FAILURE
            if table == "holding":
                held = [int(w) for w in data]
                for at, word in words.items():
                    if request.start <= at < request.start + request.count:
                        held[at - request.start] = word  # a drive's own status word
                data = held
            self._store(request, data)
            self._encoded[index] = (values, words, served)
        return None

    def _write_safe(self) -> None:
        """Every output with the image's (safe) outputs, bit for bit over the signals only:
        a register's other bits as written (a SINAMICS STW1's constant bits stay)."""
        self._safe_outs = self._image.safe_outs
        safe = self._values("outputs")
        for request in self._outputs:
            written = self._held(request)
            wanted = request.encode(safe, self._order)
            if request.bits:
                self._store(request, wanted)
                continue
            held = request.encode(request.decode(written, self._order), self._order)
            words = [
                int(w) ^ int(h) ^ int(s) for w, h, s in zip(written, held, wanted, strict=True)
            ]
            self._store(request, words)
        self._image.output_words = self._output_words()

    def _accept(
        self, table: Table, address: int, values: list[int] | list[bool]
    ) -> ExcCodes | None:
        """A write to the outputs (the tables refused the others): the image's outputs with
        the written request's signals decoded anew, the other requests' kept as they are."""
        request = next(r for r in self._outputs if _overlaps(r, table, address, len(values)))
        data = self._held(request)
        first = address - request.start
        data[first : first + len(values)] = values  # type: ignore[assignment]
        try:
            written = request.decode(data, self._order)
            if len(self._outputs) > 1:
                written = self._values("outputs") | written
            outputs = outputs_from_signals(written)
        except ValueError as error:
            self.log.warning("refused a write to the outputs at %d: %s", request.start, error)
            return ExcCodes.ILLEGAL_VALUE
        writer = CURRENT_WRITER.get()  # set by the server for every request
        beats = outputs.heartbeat != self._image.outputs.heartbeat
        writer.refusal = self._image.ownership.admit(writer.connection, writer.peer, beats)
        if writer.refusal is not None:
            return REFUSED
        words = self._output_words()
        if request.table == "holding":
            words.update(enumerate((int(v) for v in data), start=request.start))
        self._image.accept_outputs(outputs, words)
        return None
