"""Signal maps: where each process-image signal lives on the wire, as a profile states it.

The same map drives both ends (the gateway's client and the soft-PLC's server), so a
profile that passes validation here is served and read identically. Nothing about
register addresses or node names is written in code.

What each wire type holds is stated here once, for the codecs and for the profile's own
check that its largest setpoints fit their registers: a value the codec cannot write must be
refused when the profile is loaded, not found every cycle while the crane runs.
"""

from __future__ import annotations

import base64
import itertools
import math
import re
import uuid
from collections.abc import Iterable
from typing import Annotated, Any, Literal, Self
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gateway.bounds import Bound, Count, Flag, Loc, Real
from gateway.loopback import is_loopback
from gateway.plc.raw_values import scaled, scaled_integer
from gateway.plc.signal_names import Kind, check_axis_name, parse

Table = Literal["holding", "input", "coil", "discrete"]
RegisterType = Literal[
    "bool",
    "bit",
    "bits",
    "uint16",
    "int16",
    "uint32",
    "int32",
    "float32",
    "uint64",
    "int64",
    "float64",
]
WordOrder = Literal["ABCD", "CDAB", "BADC", "DCBA"]
REGISTER_WIDTH: dict[str, int] = {
    "bool": 1,
    "bit": 1,
    "bits": 1,
    "uint16": 1,
    "int16": 1,
    "uint32": 2,
    "int32": 2,
    "float32": 2,
    "uint64": 4,
    "int64": 4,
    "float64": 4,
}
_BIT_TYPES = ("bit", "bits")
BIT_TABLES: tuple[Table, ...] = ("coil", "discrete")
WRITABLE_TABLES: tuple[Table, ...] = ("coil", "holding")
REGISTER_RANGES: dict[str, tuple[int, int]] = {
    "uint16": (0, 0xFFFF),
    "int16": (-0x8000, 0x7FFF),
    "uint32": (0, 0xFFFF_FFFF),
    "int32": (-0x8000_0000, 0x7FFF_FFFF),
    "uint64": (0, 0xFFFF_FFFF_FFFF_FFFF),
    "int64": (-0x8000_0000_0000_0000, 0x7FFF_FFFF_FFFF_FFFF),
}
FLOAT32_MAX = 3.4028234663852886e38
ADDRESS_SPACE = 0x1_0000  # each Modbus table: addresses 0..65535
SCALE = Bound(1e-6, 1e4, "engineering units per raw unit")
# The leading digit of a "40001"-style reference names the table, as PLC manuals write it.
REFERENCE_TABLES: dict[str, Table] = {"0": "coil", "1": "discrete", "3": "input", "4": "holding"}
TABLE_NAMES: dict[Table, str] = {
    "holding": "holding register",
    "input": "input register",
    "coil": "coil",
    "discrete": "discrete input",
}


def _clamped(value: float, raw_low: float, raw_high: float, scale: float, offset: float) -> float:
    """``value`` (units) within the units of raw ``raw_low``..``raw_high``; NaN: the top."""
    low, high = sorted((raw_low * scale + offset, raw_high * scale + offset))
    return high if math.isnan(value) else min(max(value, low), high)


def _check_float32(signal: str | None, value: float, scale: float) -> None:
    if abs(scaled(signal, value, scale)) > FLOAT32_MAX:
        raise ValueError(f"'{signal}': {value} is beyond the range of a 32-bit float")


def _reference(address: str) -> tuple[Table, int]:
    """The table and 0-based address of a "40001"-style reference (five or six digits, the
    table in the leading digit, the register or bit counted from 1)."""
    if not (address.isdigit() and len(address) in (5, 6) and address[0] in REFERENCE_TABLES):
        raise ValueError(
            f"address '{address}': a reference is five or six digits with the table first "
            "(0 coil, 1 discrete input, 3 input register, 4 holding register), e.g. '40001'"
        )
    number = int(address[1:])
    if not 1 <= number <= ADDRESS_SPACE:
        raise ValueError(f"address '{address}': {number} is outside 1..{ADDRESS_SPACE}")
    return REFERENCE_TABLES[address[0]], number - 1


class RegisterEntry(BaseModel):
    """One signal in a Modbus table, where a PLC program keeps it.

    ``table`` is the Modbus table (holding registers by default; coils and discrete inputs
    hold ``type = "bool"``). ``address`` is a number in the map's numbering (``address_base``,
    inherited from ``[plc.modbus]``: 0 for PDU addresses, 1 for addresses as PLC manuals
    count them) or a "40001"-style reference whose leading digit names the table (refused
    where ``table`` says otherwise). ``at`` is the address on the wire.

    ``value_in_units = raw * scale + offset``, or the line through ``raw = [lo, hi]`` ->
    ``value = [lo, hi]`` (a 4-20 mA card's counts): a raw value outside ``raw`` is an
    implausible reading and decodes as NaN, never clamped to the range, and a value outside
    ``value`` is never written. A ``bit`` entry occupies one bit of a register and a ``bits``
    entry an unsigned field of ``bits`` bits from bit ``bit`` up (a payload id in the top four
    bits of a status word); several bit and bits entries may share a register (status word,
    control word). ``order`` is the byte order of a 32- or 64-bit value over its registers
    (ABCD: high word first, CDAB: low word first, BADC and DCBA the same with the bytes of each
    word swapped), by default the map's ``word_order``. An entry with ``constant`` and no
    ``signal`` is a bit or word the gateway always writes with that value (for example the
    OFF2/OFF3 bits of a SINAMICS STW1 that must stay 1).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    signal: str | None = None
    table: Table = "holding"
    address: (
        Annotated[Count, Field(ge=0, le=ADDRESS_SPACE)]
        | Annotated[str, Field(pattern=r"^[0134][0-9]{4,5}$")]
    ) = Field(description="in the map's numbering, or a '40001'-style reference")
    address_base: Count | None = Field(
        default=None, ge=0, le=1, description="numbering of 'address'; by default [plc.modbus]'s"
    )
    type: RegisterType = "uint16"
    bit: Count | None = Field(
        default=None, ge=0, le=15, description="the bit of a 'bit', the lowest bit of a 'bits'"
    )
    bits: Count | None = Field(default=None, ge=1, le=16, description="width of a 'bits' field")
    order: WordOrder | None = Field(
        default=None, description="byte order of a 32- or 64-bit value; default: word_order"
    )
    scale: Real = SCALE.field("value_in_units = raw * scale + offset", 1.0)
    offset: Real = Field(
        default=0.0, ge=-1e6, le=1e6, description="value_in_units = raw * scale + offset"
    )
    raw: tuple[Real, Real] | None = Field(
        default=None, description="raw range [lo, hi] mapped linearly onto 'value'"
    )
    value: tuple[Real, Real] | None = Field(
        default=None, description="the values in units at raw lo and raw hi"
    )
    constant: Count | None = Field(default=None, description="must fit the entry's type")
    invert: Flag = Field(default=False, description="bit is active-low")

    @model_validator(mode="before")
    @classmethod
    def _table_from_reference(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = dict(data)
        address = data.get("address")
        name = data.get("signal") or f"constant@{address}"
        if isinstance(address, str):
            try:
                table, _ = _reference(address)
            except ValueError as error:
                raise ValueError(f"'{name}': {error}") from None
            given = data.setdefault("table", table)
            if given != table:
                raise ValueError(
                    f"'{name}': address '{address}' is a {TABLE_NAMES[table]}, "
                    f"but table = '{given}'"
                )
        if data.get("table") in BIT_TABLES:
            data.setdefault("type", "bool")
        return data

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        try:
            self._check()
        except ValueError as error:
            raise ValueError(f"'{self.label}': {error}") from None
        return self

    def _check(self) -> None:
        if (self.type == "bool") != (self.table in BIT_TABLES):
            raise ValueError(
                "coils and discrete inputs hold type 'bool', and only they do "
                f"(table '{self.table}', type '{self.type}')"
            )
        at = self.at
        if not 0 <= at <= ADDRESS_SPACE - self.width:
            base = self.address_base or 0
            raise ValueError(
                f"address {self.address} is outside {base}..{ADDRESS_SPACE - self.width + base}"
            )
        if (self.type in _BIT_TYPES) != (self.bit is not None):
            raise ValueError("'bit' is required for types 'bit' and 'bits' and only allowed there")
        if (self.type == "bits") != (self.bits is not None):
            raise ValueError(
                "'bits' (the field's width) is required for type 'bits' and only allowed there"
            )
        if self.type == "bits" and self.invert:
            raise ValueError("'invert' is for type 'bit'; a 'bits' field is a plain number")
        span = self.bit_span
        if span is not None and span.stop > 16:
            raise ValueError(
                f"'bits': {self.bits} bits from bit {self.bit} end at bit {span.stop - 1}, "
                "beyond the register's 16 bits"
            )
        if self.order is not None and self.width < 2:
            raise ValueError(f"'order' is for 32- and 64-bit types, not {self.type}")
        self._check_scaling()
        if (self.signal is None) == (self.constant is None):
            raise ValueError("give exactly one of 'signal' or 'constant'")
        if self.constant is not None:
            if self.type in ("bit", "bool") and self.constant not in (0, 1):
                raise ValueError(f"a '{self.type}' constant is 0 or 1, not {self.constant}")
            if self.type not in ("bit", "bool"):
                self.check_value(self.constant)

    def _check_scaling(self) -> None:
        linear = (self.scale, self.offset) != (1.0, 0.0)
        if (self.raw is None) != (self.value is None):
            raise ValueError("'raw' and 'value' go together: raw = [lo, hi], value = [lo, hi]")
        if self.raw is not None and self.value is not None:
            if linear:
                raise ValueError("give 'raw' and 'value', or 'scale' and 'offset', not both")
            if not self.raw[0] < self.raw[1]:
                raise ValueError(f"'raw' = {list(self.raw)}: lo must be below hi")
            if self.value[0] == self.value[1]:
                raise ValueError(f"'value' = {list(self.value)}: lo and hi must differ")
        if self.type in ("bit", "bool", "bits") and (linear or self.raw is not None):
            raise ValueError(f"a '{self.type}' entry is not scaled")

    @property
    def width(self) -> int:
        """Registers the entry occupies (1 for a coil or discrete input: one bit)."""
        return REGISTER_WIDTH[self.type]

    @property
    def at(self) -> int:
        """The entry's 0-based address on the wire, in its table."""
        if isinstance(self.address, str):
            return _reference(self.address)[1]
        return self.address - (self.address_base or 0)

    @property
    def label(self) -> str:
        return self.signal or f"constant@{self.address}"

    @property
    def linear(self) -> tuple[float, float]:
        """(scale, offset) of ``value = raw * scale + offset``, from either form of scaling."""
        if self.raw is None or self.value is None:
            return self.scale, self.offset
        slope = (self.value[1] - self.value[0]) / (self.raw[1] - self.raw[0])
        return slope, self.value[0] - self.raw[0] * slope

    def in_units(self, raw: float) -> float:
        """``raw`` in engineering units; NaN (an implausible reading) outside ``raw``."""
        if self.raw is not None and not self.raw[0] <= raw <= self.raw[1]:
            return math.nan
        scale, offset = self.linear
        return raw * scale + offset

    def raw_integer(self, value: float | int | bool) -> int:
        """The integer a 'bits' or integer-word entry holds for ``value``; ValueError naming
        the signal if it does not fit (a drive must never be sent a wrapped setpoint)."""
        kind, bounds = self.integer_bounds()
        scale, offset = self.linear
        return scaled_integer(self.label, value, scale, kind, bounds, "register", offset)

    def integer_bounds(self) -> tuple[str, tuple[int, int]]:
        """What the integer of a 'bits' or integer-word entry is called in errors, and the
        range it must lie in (``raw_integer``'s)."""
        if self.type == "bits":
            kind, bounds = f"{self.bits}-bit field", (0, (1 << (self.bits or 1)) - 1)
        else:
            kind, bounds = self.type, REGISTER_RANGES[self.type]
        if self.raw is not None:
            low, high = bounds
            kind = "raw range"
            bounds = (max(low, math.ceil(self.raw[0])), min(high, math.floor(self.raw[1])))
        return kind, bounds

    def raw_float(self, value: float | int | bool) -> float:
        """The raw float a 'float32'/'float64' entry holds for ``value``; ValueError naming
        the signal if it does not fit."""
        scale, offset = self.linear
        raw = scaled(self.label, value, scale, offset)
        if self.type == "float32" and abs(raw) > FLOAT32_MAX:
            raise ValueError(f"'{self.label}': {value} is beyond the range of a 32-bit float")
        if self.raw is not None and not self.raw[0] <= raw <= self.raw[1]:
            raise ValueError(f"'{self.label}': {value} is {raw:g} raw, outside {list(self.raw)}")
        return raw

    def saturated(self, value: float | int | bool) -> float:
        """``value`` clamped to what the entry can carry, in units; one that is not a number
        as the top of the range (a report such as a swing estimate: never read as small)."""
        low: float
        high: float
        if self.type in ("float32", "float64"):
            low, high = -FLOAT32_MAX, FLOAT32_MAX
            if self.raw is not None:
                low, high = max(low, self.raw[0]), min(high, self.raw[1])
        else:
            low, high = REGISTER_RANGES.get(self.type, (0, (1 << (self.bits or 1)) - 1))
            if self.raw is not None:
                low, high = max(low, math.ceil(self.raw[0])), min(high, math.floor(self.raw[1]))
        return _clamped(float(value), low, high, *self.linear)

    def check_value(self, value: float) -> None:
        """Raise ValueError unless the codec can write ``value`` (in units) to this entry."""
        if self.type in ("bit", "bool"):
            raise ValueError(f"'{self.label}' is a single bit: it cannot carry {value}")
        if self.type in ("float32", "float64"):
            self.raw_float(value)
        else:
            self.raw_integer(value)

    @property
    def bit_span(self) -> range | None:
        """The bits a 'bit' or 'bits' entry occupies in its register; None for word types."""
        if self.bit is None:
            return None
        return range(self.bit, self.bit + (self.bits or 1))


class RegisterBlock(BaseModel):
    """The entries of one direction (inputs, outputs, sensors) of one axis.

    ``start`` and ``count`` declare a contiguous run of holding registers that is read or
    written in one request, as the map states it; without them the requests follow from the
    entries (``gateway.plc.modbus_requests``), whatever tables they are in.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    start: Count | None = Field(default=None, ge=0, le=ADDRESS_SPACE - 1)
    count: Count | None = Field(
        default=None, ge=1, le=123, description="registers; Modbus writes at most 123"
    )
    entries: tuple[RegisterEntry, ...]

    @model_validator(mode="after")
    def _within_address_space(self) -> Self:
        if (self.start is None) != (self.count is None):
            raise ValueError("'start' and 'count' go together (or leave both out)")
        if self.start is not None and self.count is not None:
            if self.start + self.count > ADDRESS_SPACE:
                raise ValueError(
                    f"registers {self.start}..{self.start + self.count - 1} run past 65535"
                )
            for entry in self.entries:
                if entry.table != "holding":
                    raise ValueError(
                        f"'{entry.label}': a block with 'start' and 'count' is holding registers; "
                        f"leave them out to map a {TABLE_NAMES[entry.table]}"
                    )
        return self

    @property
    def explicit(self) -> bool:
        """Whether the map declares this block's registers (``start``/``count``)."""
        return self.start is not None

    def check(self, kind: Kind, what: str) -> None:
        """Raise ValueError when an entry is unknown, outside the block or overlaps another."""
        for entry in self.entries:
            if entry.signal is not None:
                try:
                    parse(entry.signal, kind)
                except ValueError as error:
                    raise ValueError(f"{what}: {error}") from None
            if kind == "outputs" and entry.table not in WRITABLE_TABLES:
                raise ValueError(
                    f"{what}: '{entry.label}' is an output in the {TABLE_NAMES[entry.table]}s, "
                    "which a client cannot write (outputs go to coils or holding registers)"
                )
            if self.start is not None and self.count is not None:
                end = entry.at + entry.width
                if entry.at < self.start or end > self.start + self.count:
                    raise ValueError(
                        f"{what}: '{entry.label}' at {entry.address} lies outside the block "
                        f"{self.start}..{self.start + self.count - 1}"
                    )
        check_overlaps(self.entries, what)


def check_overlaps(entries: Iterable[RegisterEntry], what: str) -> None:
    """Raise ValueError naming both signals when two entries share a bit or a word."""
    words: dict[tuple[Table, int], str] = {}
    bits: dict[tuple[Table, int, int], str] = {}
    for entry in entries:
        label, table = entry.label, entry.table
        noun = "register" if table not in BIT_TABLES else TABLE_NAMES[table]
        span = entry.bit_span
        if span is not None:
            for bit in span:
                other = words.get((table, entry.at)) or bits.get((table, entry.at, bit))
                if other is not None:
                    raise ValueError(
                        f"{what}: '{label}' overlaps '{other}' ({noun} {entry.address}, bit {bit})"
                    )
                bits[(table, entry.at, bit)] = label
            continue
        for offset in range(entry.width):
            at = entry.at + offset
            other = words.get((table, at)) or next(
                (name for (t, a, _), name in bits.items() if (t, a) == (table, at)), None
            )
            if other is not None:
                shown = entry.address if offset == 0 and isinstance(entry.address, str) else None
                place = shown or (at + (entry.address_base or 0))
                raise ValueError(f"{what}: '{label}' overlaps '{other}' ({noun} {place})")
            words[(table, at)] = label


class ModbusAxisBlocks(BaseModel):
    """A further travel axis's registers (``[plc.modbus.bridge]``, ``[plc.modbus.axes.<name>]``),
    in blocks of their own.

    A two-axis PLC usually keeps each axis's words together (the lab map mirrors the
    trolley's layout 40 registers up), so the axis gets its own input, output and sensor
    blocks rather than stretching the trolley's over the gap between them.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    inputs: RegisterBlock
    outputs: RegisterBlock
    sensors: RegisterBlock | None = None


Blocks = list[tuple[Loc, RegisterBlock]]
WORD_ORDERS: dict[str, WordOrder] = {
    "high_first": "ABCD",
    "low_first": "CDAB",
    "ABCD": "ABCD",
    "CDAB": "CDAB",
    "BADC": "BADC",
    "DCBA": "DCBA",
}


def _with_base(block: Any, base: int) -> Any:
    """A block's raw entries with the map's ``address_base`` where they do not state one."""
    if not isinstance(block, dict) or not isinstance(block.get("entries"), list | tuple):
        return block
    entries = [
        {**entry, "address_base": base}
        if isinstance(entry, dict) and entry.get("address_base") is None
        else entry
        for entry in block["entries"]
    ]
    return {**block, "entries": entries}


class ModbusMap(BaseModel):
    """Modbus TCP transport and register map of one PLC."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    host: str = "127.0.0.1"
    port: Count = Field(default=502, ge=1, le=65535)
    unit_id: Count = Field(default=1, ge=0, le=255)
    word_order: Literal["high_first", "low_first", "ABCD", "CDAB", "BADC", "DCBA"] = Field(
        default="high_first",
        description="byte order of 32- and 64-bit values unless an entry says 'order' "
        "(high_first = ABCD, low_first = CDAB)",
    )
    address_base: Count = Field(
        default=0,
        ge=0,
        le=1,
        description="0: PDU addresses; 1: address 1 is a table's first, as manuals count",
    )
    max_gap: Count = Field(
        default=0,
        ge=0,
        le=124,
        description="unmapped registers or bits a read may span to save a request "
        "(0: never read an unmapped address; many PLCs answer those with exception 2)",
    )
    write: Literal["multiple", "single"] = Field(
        default="multiple",
        description="outputs by FC16/FC15, or one register or coil per request (FC6/FC5)",
    )
    read_with_write: bool = Field(
        default=False,
        description="FC23: each holding-register write of the outputs also reads an input "
        "read's registers, for the next cycle (one request for two; the inputs a cycle acts "
        "on are then one cycle old)",
    )
    inputs: RegisterBlock
    outputs: RegisterBlock
    sensors: RegisterBlock | None = None
    bridge: ModbusAxisBlocks | None = Field(
        default=None, description="the bridge axis's blocks on a two-axis crane"
    )
    axes: dict[str, ModbusAxisBlocks] = Field(
        default_factory=dict, description="blocks of further travel axes, by axis name"
    )

    @model_validator(mode="before")
    @classmethod
    def _entries_numbered(cls, data: Any) -> Any:
        """Every entry given as a table takes the map's ``address_base`` unless it says one."""
        if not isinstance(data, dict):
            return data
        base = data.get("address_base", 0)
        if base not in (0, 1):
            return data  # the field's own check names it
        data = dict(data)
        for kind in ("inputs", "outputs", "sensors"):
            data[kind] = _with_base(data.get(kind), base)
        for axis in ("bridge",):
            owner = data.get(axis)
            if isinstance(owner, dict):
                data[axis] = {k: _with_base(v, base) for k, v in owner.items()}
        axes = data.get("axes")
        if isinstance(axes, dict):
            data["axes"] = {
                name: {k: _with_base(v, base) for k, v in owner.items()}
                if isinstance(owner, dict)
                else owner
                for name, owner in axes.items()
            }
        return data

    @model_validator(mode="after")
    def _check_blocks(self) -> Self:
        for name in self.axes:
            check_axis_name(name)
        kinds: tuple[Kind, ...] = ("inputs", "outputs", "sensors")
        for kind in kinds:
            for loc, block in self._blocks(kind):
                block.check(kind, _name(loc))
        for loc, block in self.all_blocks():
            for entry in block.entries:
                if (entry.address_base or 0) != self.address_base:
                    raise ValueError(
                        f"{_name(loc)}: '{entry.label}' is numbered from "
                        f"{entry.address_base or 0}, the map from {self.address_base}"
                    )
        spans = sorted(
            (block.start, block.start + block.count, _name(loc))
            for loc, block in self.all_blocks()
            if block.start is not None and block.count is not None
        )
        for (_, end, name), (start, _, other) in itertools.pairwise(spans):
            if start < end:
                raise ValueError(f"{other}: block starts at {start}, inside {name}")
        for loc, block in self.all_blocks():
            if block.explicit:
                continue
            for entry in block.entries:
                for start, end, name in spans:
                    if (
                        entry.table == "holding"
                        and start < entry.at + entry.width
                        and entry.at < end
                    ):
                        raise ValueError(
                            f"{_name(loc)}: '{entry.label}' at {entry.address} lies inside {name}"
                        )
        check_overlaps((entry for _, block in self.all_blocks() for entry in block.entries), "map")
        if self.read_with_write and self.write == "single":
            raise ValueError(
                "read_with_write (FC23) writes registers together: not with write = 'single'"
            )
        return self

    @property
    def default_order(self) -> WordOrder:
        """The byte order of a 32- or 64-bit entry that states none."""
        return WORD_ORDERS[self.word_order]

    def _blocks(self, kind: Literal["inputs", "outputs", "sensors"]) -> Blocks:
        found: Blocks = []
        owners: list[tuple[Loc, ModbusMap | ModbusAxisBlocks | None]] = [
            ((), self),
            (("bridge",), self.bridge),
            *((("axes", name), blocks) for name, blocks in self.axes.items()),
        ]
        for prefix, owner in owners:
            block = getattr(owner, kind) if owner is not None else None
            if block is not None:
                found.append(((*prefix, kind), block))
        return found

    def input_blocks(self) -> Blocks:
        """Every block the gateway reads inputs from, with its location in the map."""
        return self._blocks("inputs")

    def output_blocks(self) -> Blocks:
        return self._blocks("outputs")

    def sensor_blocks(self) -> Blocks:
        return self._blocks("sensors")

    def all_blocks(self) -> Blocks:
        return [*self.input_blocks(), *self.output_blocks(), *self.sensor_blocks()]

    def signals(self) -> set[str]:
        """Every signal the map carries."""
        return {e.signal for _, b in self.all_blocks() for e in b.entries if e.signal}

    def signals_of(self, kind: Kind) -> set[str]:
        """The signals of one kind the map carries."""
        return {e.signal for _, b in self._blocks(kind) for e in b.entries if e.signal}

    def output_entry(self, signal: str) -> tuple[Loc, RegisterEntry] | None:
        """The output entry of ``signal`` and where it is in the map, or None."""
        for loc, block in self.output_blocks():
            for index, entry in enumerate(block.entries):
                if entry.signal == signal:
                    return (*loc, "entries", index), entry
        return None


def _name(loc: Loc) -> str:
    return ".".join(str(part) for part in loc)


OpcUaType = Literal["Boolean", "Double", "Float", "Int16", "UInt16", "Int32", "UInt32"]
NODE_RANGES: dict[OpcUaType, tuple[int, int]] = {
    "Int16": (-0x8000, 0x7FFF),
    "UInt16": (0, 0xFFFF),
    "Int32": (-0x8000_0000, 0x7FFF_FFFF),
    "UInt32": (0, 0xFFFF_FFFF),
}


NodeKind = Literal["i", "s", "g", "b"]
_NODE = re.compile(r"^(?:nsu=(?P<uri>[^;]+);)?(?:(?P<kind>[isgb])=(?P<ident>.+)|(?P<plain>.+))$")


def node_parts(node: str) -> tuple[str | None, NodeKind, str]:
    """(namespace URI or None for the map's, identifier type, identifier) of a NodeId as a
    map writes it: ``i=1001`` (numeric), ``s=Crane.Run`` or plain ``Crane.Run`` (string),
    ``g=<uuid>``, ``b=<base64>``, each optionally after ``nsu=<namespace URI>;``. A
    namespace index (``ns=2;``) is refused: a PLC may renumber its namespaces after a
    program download, its URIs stay."""
    if node.startswith("ns="):
        raise ValueError(
            f"node '{node}': name the namespace by its URI (nsu=<uri>;...), not its index"
        )
    match = _NODE.match(node)
    if match is None:
        raise ValueError(f"node '{node}' is not a NodeId")
    uri, kind, ident = match["uri"], match["kind"], match["ident"]
    if kind is None:
        return uri, "s", match["plain"]
    if kind == "i" and not (ident.isdigit() and int(ident) <= 0xFFFF_FFFF):
        raise ValueError(f"node '{node}': a numeric identifier is 0..4294967295")
    if kind == "g":
        try:
            uuid.UUID(ident)
        except ValueError:
            raise ValueError(f"node '{node}': not a GUID") from None
    if kind == "b":
        try:
            base64.b64decode(ident, validate=True)
        except ValueError:
            raise ValueError(f"node '{node}': not base64") from None
    return uri, kind, ident  # type: ignore[return-value]


class NodeEntry(BaseModel):
    """One signal as an OPC UA variable: any NodeId (``node_parts``), in the map's namespace
    unless it names another by URI."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    signal: str
    node: str = Field(min_length=1)
    type: OpcUaType = "Double"
    scale: Real = SCALE.field("value_in_units = raw * scale", 1.0)

    @model_validator(mode="after")
    def _node_id(self) -> Self:
        node_parts(self.node)
        return self

    def raw_integer(self, value: float | int | bool) -> int:
        """The integer an integer node holds for ``value``; ValueError if it does not fit."""
        bounds = NODE_RANGES[self.type]
        return scaled_integer(self.signal, value, self.scale, self.type, bounds, "node")

    def saturated(self, value: float | int | bool) -> float:
        """``value`` clamped to what the node can carry, in units; one that is not a number
        as the full scale (see ``RegisterEntry.saturated``)."""
        bounds = NODE_RANGES.get(self.type)
        if bounds is not None:
            low, high = float(bounds[0]), float(bounds[1])
        else:
            low, high = -FLOAT32_MAX, FLOAT32_MAX
        return _clamped(float(value), low, high, self.scale, 0.0)

    def check_value(self, value: float) -> None:
        """Raise ValueError unless the codec can write ``value`` (in units) to this node."""
        if self.type == "Boolean":
            raise ValueError(f"'{self.signal}' is a Boolean node: it cannot carry {value}")
        if self.type == "Double":
            scaled(self.signal, value, self.scale)
        elif self.type == "Float":
            _check_float32(self.signal, value, self.scale)
        else:
            self.raw_integer(value)


class OpcUaSecurity(BaseModel):
    """Client security: a secure policy that authenticates the server, or None on loopback.

    Encryption alone proves nothing about who is at the other end: a secure policy needs
    the server's certificate pinned (``server_certificate``, matched byte for byte) or a
    ``trust_list`` folder of trusted CA or server certificates it must validate against;
    otherwise any server with any certificate would get the user name and password. Policy
    None sends everything in the clear, so it never carries a user name or password, and
    it is for a loopback endpoint unless ``allow_insecure`` says the network is trusted
    (``OpcUaMap`` checks the endpoint; a host name counts as loopback only if every address
    it resolves to is, ``gateway.loopback``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    policy: Literal["None", "Basic256Sha256"] = "None"
    mode: Literal["None", "Sign", "SignAndEncrypt"] = "None"
    certificate: str | None = None
    private_key: str | None = None
    server_certificate: str | None = Field(
        default=None, description="the server's certificate (DER or PEM), pinned"
    )
    trust_list: str | None = Field(
        default=None, description="folder of trusted CA or server certificates (DER or PEM)"
    )
    allow_insecure: bool = Field(
        default=False, description="allow policy None off loopback (a trusted, isolated network)"
    )
    username: str | None = None
    password_env: str | None = Field(
        default=None, description="environment variable holding the password (never the password)"
    )

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if (self.policy == "None") != (self.mode == "None"):
            raise ValueError("policy None goes with mode None, and only with it")
        if self.policy == "None":
            if self.username is not None or self.password_env is not None:
                raise ValueError(
                    "username / password_env: policy None would send them in the clear; "
                    "use a secure policy"
                )
            return self
        if not (self.certificate and self.private_key):
            raise ValueError(f"certificate and private_key are required for policy {self.policy}")
        if not (self.server_certificate or self.trust_list):
            raise ValueError(
                f"server_certificate or trust_list is required for policy {self.policy}: "
                "without one, any server's certificate would be accepted"
            )
        return self

    @property
    def secure(self) -> bool:
        return self.policy != "None"


class OpcUaMap(BaseModel):
    """OPC UA endpoint and node map of one PLC."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    endpoint: str = Field(default="opc.tcp://127.0.0.1:4840/crane", pattern=r"^opc\.tcp://")
    namespace: str = "urn:crane-gateway:softplc"
    security: OpcUaSecurity = OpcUaSecurity()
    inputs: tuple[NodeEntry, ...]
    outputs: tuple[NodeEntry, ...]
    sensors: tuple[NodeEntry, ...] = ()

    @model_validator(mode="after")
    def _check_nodes(self) -> Self:
        seen: set[str] = set()
        nodes: tuple[tuple[tuple[NodeEntry, ...], Kind], ...] = (
            (self.inputs, "inputs"),
            (self.outputs, "outputs"),
            (self.sensors, "sensors"),
        )
        for entries, what in nodes:
            for entry in entries:
                try:
                    parse(entry.signal, what)
                except ValueError as error:
                    raise ValueError(f"{what}: {error}") from None
                uri, kind, ident = node_parts(entry.node)
                key = f"{uri or self.namespace};{kind}={ident}"
                if key in seen:
                    raise ValueError(f"{what}: node '{entry.node}' is mapped twice")
                seen.add(key)
        host = urlsplit(self.endpoint).hostname or ""
        if not self.security.secure and not self.security.allow_insecure and not is_loopback(host):
            raise ValueError(
                f"security.policy None is refused for endpoint host {host} (not loopback, "
                "or a name not every address of which is): "
                "use a secure policy, or set security.allow_insecure = true on an isolated network"
            )
        return self

    def signals(self) -> set[str]:
        """Every signal the map carries."""
        return {entry.signal for entry in (*self.inputs, *self.outputs, *self.sensors)}

    def signals_of(self, kind: Kind) -> set[str]:
        """The signals of one kind the map carries."""
        entries: tuple[NodeEntry, ...] = getattr(self, kind)
        return {entry.signal for entry in entries}

    def output_entry(self, signal: str) -> tuple[Loc, NodeEntry] | None:
        """The output node of ``signal`` and where it is in the map, or None."""
        for index, entry in enumerate(self.outputs):
            if entry.signal == signal:
                return ("outputs", index), entry
        return None
