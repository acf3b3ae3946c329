"""Pack and unpack a register block according to its map.

Pure functions over lists of 16-bit words: the gateway's Modbus client and the soft-PLC's
Modbus server both go through these, so scaling, sign and word order cannot drift apart.
"""

from __future__ import annotations

import math
import struct

from gateway.plc.maps import REGISTER_RANGES, RegisterBlock, RegisterEntry

SignalValues = dict[str, float | int | bool]


def _join(high_first: bool, first: int, second: int) -> int:
    high, low = (first, second) if high_first else (second, first)
    return (high << 16) | low


def _split(high_first: bool, value: int) -> tuple[int, int]:
    high, low = (value >> 16) & 0xFFFF, value & 0xFFFF
    return (high, low) if high_first else (low, high)


def _field(entry: RegisterEntry) -> tuple[int, int]:
    """Lowest bit and mask of a 'bits' entry (an unsigned field inside one word)."""
    return entry.bit or 0, (1 << (entry.bits or 1)) - 1


def _decode_entry(entry: RegisterEntry, words: list[int], offset: int, high_first: bool):
    raw_word = words[offset]
    if entry.type == "bit":
        return bool((raw_word >> (entry.bit or 0)) & 1) != entry.invert
    if entry.type == "bits":
        shift, mask = _field(entry)
        raw = (raw_word >> shift) & mask
    elif entry.type == "uint16":
        raw = raw_word
    elif entry.type == "int16":
        raw = raw_word - 0x10000 if raw_word & 0x8000 else raw_word
    else:
        joined = _join(high_first, raw_word, words[offset + 1])
        if entry.type == "uint32":
            raw = joined
        elif entry.type == "int32":
            raw = joined - 0x1_0000_0000 if joined & 0x8000_0000 else joined
        else:
            raw = struct.unpack(">f", joined.to_bytes(4, "big"))[0]
    return raw * entry.scale if entry.scale != 1.0 else raw


def full_scale(entry: RegisterEntry) -> float:
    """The largest value ``entry`` can carry, in units (inf for float32): what a sensor
    stuck at its maximum reads."""
    if entry.type == "bits":
        return _field(entry)[1] * entry.scale
    if entry.type in REGISTER_RANGES:
        return REGISTER_RANGES[entry.type][1] * entry.scale
    return math.inf  # float32 (and a single bit, which carries no length)


def decode_block(block: RegisterBlock, words: list[int], high_first: bool = True) -> SignalValues:
    """Values of every signal in ``block`` from its ``block.count`` words."""
    if len(words) != block.count:
        raise ValueError(f"expected {block.count} registers, got {len(words)}")
    return {
        entry.signal: _decode_entry(entry, words, entry.address - block.start, high_first)
        for entry in block.entries
        if entry.signal is not None
    }


def encode_block(block: RegisterBlock, values: SignalValues, high_first: bool = True) -> list[int]:
    """The block's words for ``values``; unmapped words are 0, constants always written."""
    words = [0] * block.count
    for entry in block.entries:
        offset = entry.address - block.start
        value = entry.constant if entry.signal is None else values[entry.signal]
        assert value is not None  # RegisterEntry's check: a constant where there is no signal
        if entry.type == "bit":
            if bool(value) != entry.invert:
                words[offset] |= 1 << (entry.bit or 0)
            continue
        if entry.type == "bits":
            words[offset] |= entry.raw_integer(value) << _field(entry)[0]
            continue
        if entry.type == "float32":
            joined = int.from_bytes(struct.pack(">f", float(value) / entry.scale), "big")
        else:
            raw = entry.raw_integer(value)
            joined = raw & (0xFFFF if entry.width == 1 else 0xFFFF_FFFF)
        if entry.width == 1:
            words[offset] = joined
        else:
            words[offset], words[offset + 1] = _split(high_first, joined)
    return words
