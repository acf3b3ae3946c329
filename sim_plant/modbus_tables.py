"""The four Modbus tables of one device, as a PLC has them: the soft-PLC's datastore.

pymodbus 3.16's ``SimDevice`` keeps coils and discrete inputs in whole 16-bit groups (a bit
next to a mapped one reads, where a PLC answers exception 2) and cannot leave a table empty,
so the soft-PLC keeps its own: each table holds exactly the addresses of the spans it is
given, every other address is exception 2 (illegal data address), and so is a write to a
read-only span (as pymodbus's own rule has it: to a client the address is simply not
writable). Its two coroutines are the ones a pymodbus request's ``datastore_update`` calls
(``async_getValues`` / ``async_setValues``), so pymodbus decodes requests and builds
answers, and this module only stores.

``action`` runs before the values are used, as pymodbus's device hook does: it may
update the stored values (a read's live inputs) or refuse the request with an exception
code, and it sees the values a write brings before they are stored.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass

from pymodbus.constants import ExcCodes

from gateway.plc.maps import Table

FUNCTION_TABLES: dict[int, Table] = {
    1: "coil",
    5: "coil",
    15: "coil",
    2: "discrete",
    3: "holding",
    6: "holding",
    16: "holding",
    22: "holding",
    23: "holding",
    4: "input",
}

# (table, address, count, values written or None for a read) -> an exception code or None
Action = Callable[[Table, int, int, list[int] | list[bool] | None], Awaitable[ExcCodes | None]]


@dataclass(frozen=True)
class Span:
    """Addresses ``start``..``start + count - 1`` of ``table``, writable unless ``readonly``."""

    table: Table
    start: int
    count: int
    readonly: bool


class ModbusTables:
    """One device's tables over ``spans``; ``values[table][address]`` is what they hold."""

    def __init__(self, unit_id: int, spans: Sequence[Span], action: Action) -> None:
        self.unit_id = unit_id
        self._action = action
        self.values: dict[Table, dict[int, int | bool]] = {
            "holding": {},
            "input": {},
            "coil": {},
            "discrete": {},
        }
        self._readonly: dict[Table, set[int]] = {table: set() for table in self.values}
        for span in spans:
            zero: int | bool = False if span.table in ("coil", "discrete") else 0
            for address in range(span.start, span.start + span.count):
                self.values[span.table][address] = zero
                if span.readonly:
                    self._readonly[span.table].add(address)

    def _check(self, func_code: int, address: int, count: int, writing: bool) -> Table | ExcCodes:
        table = FUNCTION_TABLES.get(func_code)
        if table is None:
            return ExcCodes.ILLEGAL_FUNCTION
        held, readonly = self.values[table], self._readonly[table]
        for at in range(address, address + count):
            if at not in held or (writing and at in readonly):
                return ExcCodes.ILLEGAL_ADDRESS
        return table

    async def async_getValues(
        self, device_id: int, func_code: int, address: int, count: int = 1
    ) -> list[int] | list[bool] | ExcCodes:
        del device_id  # the server answers other unit ids itself
        table = self._check(func_code, address, count, writing=False)
        if isinstance(table, ExcCodes):
            return table
        if refused := await self._action(table, address, count, None):
            return refused
        held = self.values[table]
        return [held[at] for at in range(address, address + count)]

    async def async_setValues(
        self, device_id: int, func_code: int, address: int, values: list[int] | list[bool]
    ) -> ExcCodes | None:
        del device_id
        table = self._check(func_code, address, len(values), writing=True)
        if isinstance(table, ExcCodes):
            return table
        if refused := await self._action(table, address, len(values), values):
            return refused
        held = self.values[table]
        for offset, value in enumerate(values):
            held[address + offset] = bool(value) if table == "coil" else int(value)
        return None
