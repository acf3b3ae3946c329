"""Pack and unpack Modbus data according to the map's entries.

Pure functions over lists of 16-bit words (holding and input registers) or of bits (coils and
discrete inputs): the gateway's Modbus client, the soft-PLC's Modbus server and the in-memory
link all go through these, so scaling, sign and byte order cannot drift apart.

A 32- or 64-bit value's ``order`` names its bytes as the registers carry them, A the most
significant: ABCD is high word first, CDAB low word first, BADC and DCBA the same with the
two bytes of every word swapped. Both swaps are their own inverse, so one function turns a
value's big-endian bytes into words and back.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Sequence

from gateway.plc.maps import (
    BIT_TABLES,
    REGISTER_RANGES,
    RegisterBlock,
    RegisterEntry,
    Table,
    WordOrder,
)
from gateway.plc.raw_values import scaled_integer
from gateway.plc.signal_names import saturates

SignalValues = dict[str, float | int | bool]
_FLOATS = {"float32": ">f", "float64": ">d"}
_HIGH_FIRST: dict[bool, WordOrder] = {True: "ABCD", False: "CDAB"}


def _swapped(words: list[int], order: WordOrder) -> list[int]:
    """Words in ``order`` from words in ABCD order, and back (each swap undoes itself)."""
    if order in ("BADC", "DCBA"):
        words = [((word & 0xFF) << 8) | (word >> 8) for word in words]
    if order in ("CDAB", "DCBA"):
        words = words[::-1]
    return words


def _field(entry: RegisterEntry) -> tuple[int, int]:
    """Lowest bit and mask of a 'bits' entry (an unsigned field inside one word)."""
    return entry.bit or 0, (1 << (entry.bits or 1)) - 1


def _scaled(entry: RegisterEntry) -> bool:
    return entry.raw is not None or entry.linear != (1.0, 0.0)


def _order(entry: RegisterEntry, default: WordOrder) -> WordOrder:
    return entry.order or default


def decode_entry(
    entry: RegisterEntry, data: Sequence[int] | Sequence[bool], offset: int, order: WordOrder
) -> float | int | bool:
    """The value of ``entry`` whose first register or bit is ``data[offset]``."""
    if entry.type == "bool":
        return bool(data[offset]) != entry.invert
    raw_word = int(data[offset])
    if entry.type == "bit":
        return bool((raw_word >> (entry.bit or 0)) & 1) != entry.invert
    raw: float | int
    if entry.type == "bits":
        shift, mask = _field(entry)
        raw = (raw_word >> shift) & mask
    elif entry.type == "uint16":
        raw = raw_word
    elif entry.type == "int16":
        raw = raw_word - 0x10000 if raw_word & 0x8000 else raw_word
    else:
        words = _swapped(
            [int(w) for w in data[offset : offset + entry.width]], _order(entry, order)
        )
        joined = b"".join(word.to_bytes(2, "big") for word in words)
        if entry.type in _FLOATS:
            raw = struct.unpack(_FLOATS[entry.type], joined)[0]
        else:
            raw = int.from_bytes(joined, "big", signed=entry.type.startswith("int"))
    return entry.in_units(raw) if _scaled(entry) else raw


def _encoded_words(entry: RegisterEntry, value: float | int | bool, order: WordOrder) -> list[int]:
    if entry.type in _FLOATS:
        joined = struct.pack(_FLOATS[entry.type], entry.raw_float(value))
    else:
        raw = entry.raw_integer(value)
        joined = (raw & ((1 << (16 * entry.width)) - 1)).to_bytes(2 * entry.width, "big")
    words = [int.from_bytes(joined[i : i + 2], "big") for i in range(0, len(joined), 2)]
    return _swapped(words, _order(entry, order))


def _value_of(
    entry: RegisterEntry, values: SignalValues, saturating: bool | None = None
) -> float | int | bool:
    """The value ``entry`` carries: its constant, or its signal's (a report saturated);
    ``saturating``: whether its signal is such a report, if known already."""
    value = entry.constant if entry.signal is None else values[entry.signal]
    assert value is not None  # RegisterEntry's check: a constant where there is no signal
    if saturating is None:
        saturating = entry.signal is not None and saturates(entry.signal)
    return entry.saturated(value) if saturating else value


def decode(
    entries: Iterable[RegisterEntry],
    start: int,
    data: Sequence[int] | Sequence[bool],
    order: WordOrder,
) -> SignalValues:
    """Values of every signal in ``entries`` from ``data``, which begins at address ``start``."""
    return {
        entry.signal: decode_entry(entry, data, entry.at - start, order)
        for entry in entries
        if entry.signal is not None
    }


def encode(
    entries: Iterable[RegisterEntry],
    table: Table,
    start: int,
    count: int,
    values: SignalValues,
    order: WordOrder,
) -> list[int] | list[bool]:
    """``count`` registers or bits from address ``start`` for ``values``; unmapped ones are
    0 (False), constants always written. ValueError if a value does not fit its entry,
    except a report's (``signals.SATURATING``), which is written at the entry's limit."""
    plan = [(entry, entry.at - start, None, None) for entry in entries]
    return _encoded(plan, table, count, values, order)


# entry, its offset, whether it saturates (None: not known yet), its integer (None: work
# it out per call) as ``raw_integer`` gives it, for a 'bits', 'uint16' or 'int16' entry
_Placed = tuple[RegisterEntry, int, bool | None, Callable[[float | int | bool], int] | None]


def _encoded(
    plan: Iterable[_Placed], table: Table, count: int, values: SignalValues, order: WordOrder
) -> list[int] | list[bool]:
    """``encode`` over (entry, offset from start, ...) of every entry (see ``_Placed``)."""
    if table in BIT_TABLES:
        bits = [False] * count
        for entry, offset, saturating, _ in plan:
            bits[offset] = bool(_value_of(entry, values, saturating)) != entry.invert
        return bits
    words = [0] * count
    for entry, offset, saturating, integer in plan:
        value = _value_of(entry, values, saturating)
        if entry.type == "bit":
            if bool(value) != entry.invert:
                words[offset] |= 1 << (entry.bit or 0)
            continue
        if entry.type == "bits":
            raw = entry.raw_integer(value) if integer is None else integer(value)
            words[offset] |= raw << _field(entry)[0]
            continue
        if integer is not None:  # one word: its bytes swapped in a BADC or DCBA order
            word = integer(value) & 0xFFFF
            if _order(entry, order) in ("BADC", "DCBA"):
                word = ((word & 0xFF) << 8) | (word >> 8)
            words[offset] = word
            continue
        words[offset : offset + entry.width] = _encoded_words(entry, value, order)
    return words


def _integer(entry: RegisterEntry) -> Callable[[float | int | bool], int] | None:
    """``entry.raw_integer`` with the entry's scaling and bounds worked out, for a 'bits',
    'uint16' or 'int16' entry; None for the others."""
    if entry.type not in ("bits", "uint16", "int16"):
        return None
    label = entry.label
    kind, bounds = entry.integer_bounds()
    scale, offset = entry.linear
    return lambda value: scaled_integer(label, value, scale, kind, bounds, "register", offset)


class Codec:
    """``decode`` and ``encode`` for one request's entries from ``start``, with what they
    work out per entry (its offset, whether it is scaled, its scaling, whether its signal
    is a saturated report) worked out once: the same values as the two functions, for the
    requests the link sends every cycle. Entries are frozen models, so nothing cached here
    goes stale."""

    def __init__(self, entries: Iterable[RegisterEntry], table: Table, start: int, count: int):
        self._entries = tuple(entries)
        self._table = table
        self._count = count
        self._decoders = tuple(
            (entry.signal, entry.at - start, entry, _decoder(entry))
            for entry in self._entries
            if entry.signal is not None
        )
        self._placed: tuple[_Placed, ...] = tuple(
            (
                entry,
                entry.at - start,
                entry.signal is not None and saturates(entry.signal),
                _integer(entry),
            )
            for entry in self._entries
        )

    def decode(self, data: Sequence[int] | Sequence[bool], order: WordOrder) -> SignalValues:
        """``decode(entries, start, data, order)``."""
        values: SignalValues = {}
        for signal, offset, entry, fast in self._decoders:
            values[signal] = (
                fast(data[offset]) if fast is not None else decode_entry(entry, data, offset, order)
            )
        return values

    def encode(self, values: SignalValues, order: WordOrder) -> list[int] | list[bool]:
        """``encode(entries, table, start, count, values, order)``."""
        return _encoded(self._placed, self._table, self._count, values, order)


def _decoder(entry: RegisterEntry) -> Callable[[int | bool], float | int | bool] | None:
    """``decode_entry`` for an entry of one register or bit, given that register or bit, as
    a function of it alone; None for a wider entry (decode_entry does those)."""
    invert = entry.invert
    if entry.type == "bool":
        return lambda item: bool(item) != invert
    if entry.type == "bit":
        bit = entry.bit or 0
        return lambda item: bool((int(item) >> bit) & 1) != invert
    if entry.type not in ("bits", "uint16", "int16"):
        return None
    if entry.type == "bits":
        shift, mask = _field(entry)

        def raw(item: int | bool) -> int:
            return (int(item) >> shift) & mask
    elif entry.type == "uint16":

        def raw(item: int | bool) -> int:
            return int(item)
    else:

        def raw(item: int | bool) -> int:
            word = int(item)
            return word - 0x10000 if word & 0x8000 else word

    if not _scaled(entry):
        return raw
    scale, offset = entry.linear
    bounds = entry.raw
    if bounds is None:
        return lambda item: raw(item) * scale + offset
    low, high = bounds

    def in_units(item: int | bool) -> float:
        value = raw(item)
        return value * scale + offset if low <= value <= high else math.nan

    return in_units


def full_scale(entry: RegisterEntry) -> float:
    """The largest value ``entry`` can carry, in units: what a sensor stuck at its maximum
    reads. inf for floating point and for a ``raw`` range, whose every raw value beyond the
    range already decodes as implausible (NaN)."""
    scale, offset = entry.linear
    if entry.raw is not None or scale < 0:
        return math.inf
    if entry.type == "bits":
        return _field(entry)[1] * scale + offset
    if entry.type in REGISTER_RANGES:
        return REGISTER_RANGES[entry.type][1] * scale + offset
    return math.inf  # floating point (and a single bit, which carries no length)


def decode_block(block: RegisterBlock, words: list[int], high_first: bool = True) -> SignalValues:
    """Values of every signal in a declared block (``start``/``count``) from its words."""
    assert block.start is not None and block.count is not None, "a block without start/count"
    if len(words) != block.count:
        raise ValueError(f"expected {block.count} registers, got {len(words)}")
    return decode(block.entries, block.start, words, _HIGH_FIRST[high_first])


def encode_block(block: RegisterBlock, values: SignalValues, high_first: bool = True) -> list[int]:
    """A declared block's words for ``values``; unmapped words are 0, constants always written."""
    assert block.start is not None and block.count is not None, "a block without start/count"
    words = encode(
        block.entries, "holding", block.start, block.count, values, _HIGH_FIRST[high_first]
    )
    return [int(word) for word in words]
