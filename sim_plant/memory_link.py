"""A PLC link over the soft-PLC's process image in this process: the map's codec, no wire.

The gateway's cycle runs against it exactly as against the Modbus or OPC UA link (it is a
``PlcLink``: the same health verdict, the same reconnect task), so a test can run the whole
cycle against the plant in virtual time (``sim_plant.virtual_rig``). Every value goes
through the profile's map as it would through the soft-PLC's servers:

- over a Modbus map the inputs are encoded into the registers and bits of the requests the
  link would send (``gateway.plc.modbus_requests``: any table), a drive's own status words
  (a SINAMICS ZSW1) laid over the holding registers, and decoded again; the outputs are
  encoded request by request (a value too large for its register: ValueError, nothing
  written) and handed to the image one request at a time with the holding registers as
  written, as ``ImageRegisters`` does, so quantisation, scaling, byte order and a drive's
  control words behave as on the wire;
- over an OPC UA map each signal goes through its node's Variant type, and the outputs
  reach the image in one write, as ``OpcUaSoftPlc.on_write`` hands them over.

A signal the map does not carry keeps its default, as over a real link. ``unplug`` stands
for a cable pulled or a PLC switched off: the connection drops at once and every attempt to
connect fails until ``plug``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

from pydantic import ValidationError

from gateway.clock import MONOTONIC, Clock
from gateway.plc.link import LinkError, PlcLink
from gateway.plc.maps import ModbusMap, NodeEntry, OpcUaMap
from gateway.plc.modbus_requests import Request, input_reads, output_writes, sensor_reads
from gateway.plc.signal_names import (
    inputs_from_signals,
    outputs_from_signals,
    sensors_from_signals,
    signals_of_inputs,
    signals_of_outputs,
    signals_of_sensors,
)
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import ControlConfig
from sim_plant.process_image import ProcessImage

Values = dict[str, float | int | bool]
# One write as the image takes it: the outputs' values, and the registers as written (None
# where the transport has no registers).
Write = tuple[Values, Mapping[int, int] | None]


class _Codec(Protocol):
    def inputs(self, image: ProcessImage) -> Values: ...

    def sensors(self, image: ProcessImage) -> Values | None: ...

    def writes(self, image: ProcessImage, outputs: PlcOutputs) -> list[Write]: ...


class _Registers:
    """A Modbus map: the soft-PLC's tables, encoded and decoded in place, request by
    request as the link sends them (``gateway.plc.modbus_requests``)."""

    def __init__(self, modbus_map: ModbusMap) -> None:
        self._order = modbus_map.default_order
        self._inputs = input_reads(modbus_map)
        self._sensors = sensor_reads(modbus_map)
        self._writes = output_writes(modbus_map)

    def inputs(self, image: ProcessImage) -> Values:
        return self._read(image, self._inputs, signals_of_inputs(image.inputs))

    def sensors(self, image: ProcessImage) -> Values | None:
        if not self._sensors:
            return None
        return self._read(image, self._sensors, signals_of_sensors(image.sensors))

    def _read(self, image: ProcessImage, requests: tuple[Request, ...], values: Values) -> Values:
        decoded: Values = {}
        for request in requests:
            data = request.encode(values, self._order)
            if request.table == "holding":
                words = [int(w) for w in data]
                for address, word in image.input_words.items():
                    if request.start <= address < request.start + request.count:
                        words[address - request.start] = word  # a drive's own status word
                data = words
            decoded.update(request.decode(data, self._order))
        return decoded

    def writes(self, image: ProcessImage, outputs: PlcOutputs) -> list[Write]:
        """Every request encoded before the first is written; each then decoded over the
        outputs the image holds (a map of one request: over nothing), as the server does."""
        values = signals_of_outputs(outputs)
        encoded = [(request, request.encode(values, self._order)) for request in self._writes]
        several = len(encoded) > 1
        written: Values = signals_of_outputs(image.outputs) if several else {}
        words: dict[int, int] = dict(image.output_words) if several else {}
        writes: list[Write] = []
        for request, data in encoded:
            written = written | request.decode(data, self._order)
            if request.table == "holding":
                words.update(enumerate((int(w) for w in data), start=request.start))
            writes.append((written, dict(words)))
        return writes


class _Nodes:
    """An OPC UA map: each signal through its node's Variant, as client and server do."""

    def __init__(self, opcua_map: OpcUaMap) -> None:
        from gateway.plc import opcua_codec  # imports asyncua: only for an OPC UA map

        self._codec = opcua_codec
        self._map = opcua_map

    def _through(self, entries: tuple[NodeEntry, ...], values: Values) -> Values:
        codec = self._codec
        return {
            entry.signal: codec.from_variant(entry, codec.to_variant(entry, values[entry.signal]))
            for entry in entries
        }

    def inputs(self, image: ProcessImage) -> Values:
        return self._through(self._map.inputs, signals_of_inputs(image.inputs))

    def sensors(self, image: ProcessImage) -> Values | None:
        if not self._map.sensors:
            return None
        return self._through(self._map.sensors, signals_of_sensors(image.sensors))

    def writes(self, image: ProcessImage, outputs: PlcOutputs) -> list[Write]:
        del image  # the server reads every output node back: one write, nothing merged
        return [(self._through(self._map.outputs, signals_of_outputs(outputs)), None)]


class MemoryLink(PlcLink):
    """The gateway's link to a soft-PLC's ``image`` in this process, through ``link_map``."""

    def __init__(
        self,
        image: ProcessImage,
        link_map: ModbusMap | OpcUaMap,
        control: ControlConfig,
        clock: Clock = MONOTONIC,
    ) -> None:
        super().__init__(control, "process image", clock)
        self.image = image
        self._codec: _Codec = (
            _Registers(link_map) if isinstance(link_map, ModbusMap) else _Nodes(link_map)
        )
        self.plugged = True

    def unplug(self) -> None:
        """The PLC gone: the connection drops now, connecting fails until ``plug``."""
        self.plugged = False
        self._drop(self._generation, "unplugged")

    def plug(self) -> None:
        """The PLC back: the link's next attempt connects."""
        self.plugged = True

    async def _connect(self) -> None:
        if not self.plugged:
            raise LinkError("unplugged")

    async def _disconnect(self) -> None:
        return None

    async def _read_inputs(self) -> PlcInputs:
        self.counters.requests += 1
        self.last_read = self._codec.inputs(self.image)
        return self._validated(inputs_from_signals, "read inputs", self.last_read)

    async def _write_outputs(self, outputs: PlcOutputs) -> None:
        writes = self._codec.writes(self.image, outputs)  # ValueError: nothing written
        self.counters.requests += 1
        for values, words in writes:
            try:
                accepted = outputs_from_signals(values)
            except ValidationError as error:  # the server's "illegal data value"
                raise self._refused(f"write outputs: refused: {error.errors()[0]['msg']}") from None
            self.image.accept_outputs(accepted, words)
        self.last_written = signals_of_outputs(outputs)

    async def read_sensors(self) -> PlantSensors | None:
        if not self.connected:
            raise self._not_connected("read sensors")
        values = self._codec.sensors(self.image)
        if values is None:
            return None
        return self._validated(sensors_from_signals, "read sensors", values)
