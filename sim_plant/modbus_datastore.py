"""The soft-PLC's holding registers as a live view of its process image.

pymodbus 3.16 is half-way to 4.0: ``ModbusDeviceContext``, ``ModbusSequentialDataBlock`` and
``ModbusServerContext`` still import but warn and lost ``getValues``/``setValues``; the new
datastore is ``SimData``/``SimDevice``, which pymodbus's servers wrap in a ``SimCore``. Every
use of that API is in this module, so the move to 4.0 touches one file.

The register space is one ``SimDevice`` with one ``SimData`` per mapped block, which gives the
Modbus semantics a real PLC has for free:

- addresses between or outside the blocks are invalid: exception 2 (illegal data address);
- the inputs and sensors blocks are ``readonly``: a write is exception 2 as well (pymodbus's
  read-only rule; to the client the address is simply not writable);
- an outputs block keeps what was last written, so reading it back shows exactly that.

A map with several travel axes has a set of blocks per further axis (``ModbusMap.bridge``,
``ModbusMap.axes``); each is served the same way, and a write to one outputs block changes
only that block's signals in the image. Values go between the image and the registers by
their map names (``gateway.plc.signal_names``).

The device's ``action`` hook, which pymodbus awaits after its address checks and before it
touches the registers, ties them to the :class:`ProcessImage`: a read refreshes the inputs
and sensors blocks from the image at that moment (the plant updates it every millisecond, a
cached copy would be stale), and a write decodes the whole outputs block as it will be after
the write and hands it, with the words as written (every outputs block's), to
``image.accept_outputs``; values the image refuses are exception 3 (illegal data value)
and leave the registers unchanged. A
plant value the map cannot encode (out of its register range) is exception 4 (server
device failure), never a crash.
A drive's whole status words (``image.input_words``, a SINAMICS ZSW1) are served over what
the map encodes at their address.

The outputs have one owner (`sim_plant.output_owner`): a write to an outputs block from a
connection that does not own them, or that does not claim them by changing the heartbeat
while nobody does, is refused (``modbus_access.REFUSED``) and leaves the registers
unchanged. When the PLC program has made the outputs safe (``image.safe_outs`` moved on),
the hook first rewrites every outputs block with the image's safe values, before it serves
any request: only the signals' own bits change (a bit the map does not describe stays), and
a reader sees run off and setpoint 0, what the PLC acts on.
"""

from __future__ import annotations

import logging

from pymodbus.constants import ExcCodes
from pymodbus.simulator import DataType, SimData, SimDevice
from pymodbus.simulator.simcore import SimCore

from gateway.plc.maps import ModbusMap, RegisterBlock
from gateway.plc.register_codec import decode_block, encode_block
from gateway.plc.signal_names import Kind, axes_of, outputs_from_signals
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from sim_plant.log_limit import RateLimitedLog
from sim_plant.modbus_access import CURRENT_WRITER, REFUSED
from sim_plant.process_image import ProcessImage, map_values

log = logging.getLogger(__name__)


def _overlaps(block: RegisterBlock, address: int, count: int) -> bool:
    return address < block.start + block.count and block.start < address + count


class ImageRegisters:
    """One ``SimDevice`` serving ``image`` per ``modbus_map``, and the context that runs it.

    ``context`` is what a request's ``datastore_update`` works on; ``device`` is the same
    register space in the form pymodbus's own servers accept. ``log`` carries its warnings
    about refused writes, rate-limited: a client can send a bad write on every request.
    Every block of the map is served (``ModbusMap.all_blocks``: a two-axis map's bridge
    blocks too); the map's own validation has refused overlapping blocks.
    """

    def __init__(self, image: ProcessImage, modbus_map: ModbusMap) -> None:
        self.log = RateLimitedLog(log)
        self._image = image
        self._map = modbus_map
        self._high_first = modbus_map.word_order == "high_first"
        self._outputs = [block for _, block in modbus_map.output_blocks()]
        kinds: tuple[Kind, ...] = ("inputs", "outputs", "sensors")
        self._axes = {kind: axes_of(modbus_map.signals_of(kind), kind) for kind in kinds}
        self._live: list[tuple[RegisterBlock, Kind]] = [
            *((block, "inputs") for _, block in modbus_map.input_blocks()),
            *((block, "sensors") for _, block in modbus_map.sensor_blocks()),
        ]
        blocks = sorted((block for _, block in modbus_map.all_blocks()), key=lambda b: b.start)
        simdata = [
            SimData(
                address=block.start,
                values=self._initial_words(block),
                datatype=DataType.REGISTERS,
                readonly=not self._is_output(block),
            )
            for block in blocks
        ]
        self.device = SimDevice(id=modbus_map.unit_id, simdata=simdata, action=self._action)
        self.context = SimCore(self.device)
        self._safe_outs = image.safe_outs

    def _values(self, kind: Kind) -> dict[str, float | int | bool]:
        """The image's ``kind`` by map name, every axis the map carries included."""
        image: PlcInputs | PlcOutputs | PlantSensors = getattr(self._image, kind)
        return map_values(image, self._axes[kind])

    def _is_output(self, block: RegisterBlock) -> bool:
        return any(block is output for output in self._outputs)

    def _initial_words(self, block: RegisterBlock) -> list[int]:
        if self._is_output(block):
            return encode_block(block, self._values("outputs"), self._high_first)
        return [0] * block.count  # refreshed on every read

    async def _action(
        self,
        function_code: int,
        start_address: int,
        address: int,
        count: int,
        registers: list[int],
        set_values: list[int] | list[bool] | None,
    ) -> ExcCodes | None:
        """pymodbus's hook: runs after the address checks, before the registers are used."""
        del function_code  # the server passes holding-register function codes only
        if self._image.safe_outs != self._safe_outs:
            self._write_safe(registers, start_address)
        if set_values is None:
            return self._refresh(address, count, registers, start_address)
        return self._accept(address, [int(v) for v in set_values], registers, start_address)

    def _refresh(
        self, address: int, count: int, registers: list[int], origin: int
    ) -> ExcCodes | None:
        for block, source in self._live:
            if not _overlaps(block, address, count):
                continue
            try:
                words = encode_block(block, self._values(source), self._high_first)
            except (ValueError, OverflowError) as error:
                self.log.warning("cannot encode the plant's values at %d: %s", block.start, error)
                return ExcCodes.DEVICE_FAILURE
            for address, word in self._image.input_words.items():
                if block.start <= address < block.start + block.count:
                    words[address - block.start] = word  # a drive's own status word
            offset = block.start - origin
            registers[offset : offset + block.count] = words
        return None

    def _write_safe(self, registers: list[int], origin: int) -> None:
        """Every outputs block's registers with the image's (safe) outputs, bit for bit over
        the signals only: a word's other bits as written (``registers``: all of them)."""
        self._safe_outs = self._image.safe_outs
        safe = self._values("outputs")
        words = dict(self._image.output_words)
        for block in self._outputs:
            offset = block.start - origin
            written = registers[offset : offset + block.count]
            held = encode_block(
                block, decode_block(block, written, self._high_first), self._high_first
            )
            wanted = encode_block(block, safe, self._high_first)
            block_words = [w ^ h ^ s for w, h, s in zip(written, held, wanted, strict=True)]
            registers[offset : offset + block.count] = block_words
            words.update(enumerate(block_words, start=block.start))
        self._image.output_words = words

    def _accept(
        self, address: int, values: list[int], registers: list[int], origin: int
    ) -> ExcCodes | None:
        """A write to an outputs block (pymodbus refused the others): the image's outputs
        with the written block's signals decoded anew, the other blocks' kept as they are."""
        block = next(b for b in self._outputs if _overlaps(b, address, len(values)))
        offset = block.start - origin
        words = registers[offset : offset + block.count]
        first = address - block.start
        words[first : first + len(values)] = values
        try:
            written = decode_block(block, words, self._high_first)
            if len(self._outputs) > 1:
                written = self._values("outputs") | written
            outputs = outputs_from_signals(written)
        except ValueError as error:
            self.log.warning("refused a write to the outputs block at %d: %s", block.start, error)
            return ExcCodes.ILLEGAL_VALUE
        writer = CURRENT_WRITER.get()  # set by the server for every request
        beats = outputs.heartbeat != self._image.outputs.heartbeat
        writer.refusal = self._image.ownership.admit(writer.connection, writer.peer, beats)
        if writer.refusal is not None:
            return REFUSED
        all_words = dict(self._image.output_words) if len(self._outputs) > 1 else {}
        all_words.update(enumerate(words, start=block.start))
        self._image.accept_outputs(outputs, all_words)
        return None
