"""The Modbus requests a map costs each cycle, derived once from its entries.

A block that declares ``start``/``count`` is one request, as the map says. The entries of
every other block are pooled by table and read in the fewest requests the protocol allows
(125 registers or 2 000 bits per read), a request spanning at most ``max_gap`` unmapped
addresses between two entries: many PLCs answer exception 2 for an unmapped address, so
``max_gap = 0`` never reads one. Writes never span an unmapped address (a request would
overwrite PLC memory the map does not own) and carry at most 123 registers or 1 968 coils.
With ``write = "single"`` every register or coil of a write goes in a request of its own
(FC6 / FC5): ``requests_per_cycle`` counts those. With ``read_with_write`` a holding-register
write reads an input request's registers in the same request (FC23, ``reads_with_writes``).

The gateway's link and the in-memory link both work through these requests, so both see
the same requests, and the profile's timing check counts them.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from gateway.bounds import Loc
from gateway.plc.maps import BIT_TABLES, TABLE_NAMES, ModbusMap, RegisterEntry, Table, WordOrder
from gateway.plc.register_codec import Codec, SignalValues

READ_LIMIT = {"registers": 125, "bits": 2000}
WRITE_LIMIT = {"registers": 123, "bits": 1968}
FC23_WRITE_LIMIT = 121  # registers an FC23 request writes at most
TABLE_ORDER: tuple[Table, ...] = ("discrete", "coil", "input", "holding")
HEARTBEAT = "heartbeat"


@dataclass(frozen=True)
class Request:
    """One read or write: ``count`` registers or bits of ``table`` from ``start`` (0-based);
    ``what`` names it in errors ("read inputs", "read inputs: input registers 1..4")."""

    table: Table
    start: int
    count: int
    entries: tuple[RegisterEntry, ...]
    what: str
    _codec: Codec = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # what the codec works out per entry, once: a request is decoded or encoded every cycle
        object.__setattr__(self, "_codec", Codec(self.entries, self.table, self.start, self.count))

    def __getstate__(self) -> dict[str, object]:
        return {name: value for name, value in self.__dict__.items() if name != "_codec"}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self.__post_init__()

    @property
    def bits(self) -> bool:
        """Whether the request carries bits (coils, discrete inputs) rather than registers."""
        return self.table in BIT_TABLES

    def carries(self, signal: str) -> bool:
        return any(entry.signal == signal for entry in self.entries)

    def decode(self, data: Sequence[int] | Sequence[bool], order: WordOrder) -> SignalValues:
        return self._codec.decode(data, order)

    def encode(self, values: SignalValues, order: WordOrder) -> list[int] | list[bool]:
        return self._codec.encode(values, order)


def _name(verb: str, loc: Loc) -> str:
    """A block's request as errors name it: "read inputs", "write bridge outputs"."""
    return " ".join((verb, *(str(part) for part in loc)))


def _spans(
    entries: Iterable[RegisterEntry], max_gap: int, limits: dict[str, int]
) -> list[tuple[Table, int, int, tuple[RegisterEntry, ...]]]:
    """(table, start, count, entries) covering ``entries`` in the fewest requests: greedy
    over each table's entries by address, which is optimal for one line of addresses."""
    found: list[tuple[Table, int, int, tuple[RegisterEntry, ...]]] = []
    for table in TABLE_ORDER:
        limit = limits["bits" if table in BIT_TABLES else "registers"]
        mine = sorted((e for e in entries if e.table == table), key=lambda e: e.at)
        start, end, members = -1, -1, list[RegisterEntry]()
        for entry in mine:
            last = entry.at + entry.width
            if members and entry.at - end <= max_gap and max(end, last) - start <= limit:
                end = max(end, last)
                members.append(entry)
                continue
            if members:
                found.append((table, start, end - start, tuple(members)))
            start, end, members = entry.at, last, [entry]
        if members:
            found.append((table, start, end - start, tuple(members)))
    return found


def _plan(modbus_map: ModbusMap, kind: str, verb: str, reading: bool) -> tuple[Request, ...]:
    blocks = {
        "inputs": modbus_map.input_blocks,
        "outputs": modbus_map.output_blocks,
        "sensors": modbus_map.sensor_blocks,
    }[kind]()
    requests: list[Request] = []
    pooled: list[RegisterEntry] = []
    for loc, block in blocks:
        if block.start is not None and block.count is not None:
            requests.append(
                Request("holding", block.start, block.count, block.entries, _name(verb, loc))
            )
        else:
            pooled += block.entries
    base = modbus_map.address_base
    gap = modbus_map.max_gap if reading else 0
    for table, start, count, entries in _spans(pooled, gap, READ_LIMIT if reading else WRITE_LIMIT):
        where = f"{TABLE_NAMES[table]}s {start + base}..{start + count - 1 + base}"
        requests.append(Request(table, start, count, entries, f"{verb} {kind}: {where}"))
    return tuple(requests)


def input_reads(modbus_map: ModbusMap) -> tuple[Request, ...]:
    """The requests that read every input of the map, every axis's."""
    return _plan(modbus_map, "inputs", "read", reading=True)


def sensor_reads(modbus_map: ModbusMap) -> tuple[Request, ...]:
    return _plan(modbus_map, "sensors", "read", reading=True)


def output_writes(modbus_map: ModbusMap) -> tuple[Request, ...]:
    """The requests that write every output of the map (one or more per block), the one
    that carries the gateway's heartbeat first: a PLC that gives its outputs to the client
    whose heartbeat moves (the soft-PLC does) sees the claim before the commands."""
    writes = _plan(modbus_map, "outputs", "write", reading=False)
    return tuple(sorted(writes, key=lambda request: not request.carries(HEARTBEAT)))


def single_writes(request: Request, data: list[int] | list[bool]) -> list[tuple[int, int | bool]]:
    """(address, register or coil) of each FC6 / FC5 request of ``request``, the
    heartbeat's register first (see ``output_writes``)."""
    items = list(enumerate(data, start=request.start))
    first = {
        entry.at + offset
        for entry in request.entries
        if entry.signal == HEARTBEAT
        for offset in range(entry.width)
    }
    return sorted(items, key=lambda item: item[0] not in first)


def reads_with_writes(modbus_map: ModbusMap) -> tuple[Request | None, ...]:
    """Per output write (``output_writes``' order), the input read its FC23 request
    carries, or None: with ``read_with_write``, the holding-register writes and the
    holding-register reads paired in their orders (a two-axis map's outputs block with
    its inputs block, the bridge's with the bridge's), as far as both go."""
    writes = output_writes(modbus_map)
    if not modbus_map.read_with_write:
        return (None,) * len(writes)
    reads = iter(r for r in input_reads(modbus_map) if r.table == "holding")
    return tuple(
        next(reads, None) if w.table == "holding" and w.count <= FC23_WRITE_LIMIT else None
        for w in writes
    )


def requests_per_cycle(modbus_map: ModbusMap) -> int:
    """Requests one cycle sends: its input reads and its output writes (with
    ``write = "single"``, one per register or coil), an input read that rides on a write
    (``reads_with_writes``) not counted again."""
    writes = output_writes(modbus_map)
    if modbus_map.write == "single":
        written = sum(request.count for request in writes)
    else:
        written = len(writes)
    carried = sum(read is not None for read in reads_with_writes(modbus_map))
    return len(input_reads(modbus_map)) - carried + written
