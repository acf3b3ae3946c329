"""CSV recording of a simulation run, one row per record period.

Columns are the fields of `RecordRow`, in that order, with a header line:

- ``t_s``: simulated time, s
- ``setpoint_hz``: the gateway's frequency setpoint, signed by its reverse bit, Hz
- ``drive_output_hz``: the drive's output frequency (ramp-function generator), signed, Hz
- ``trolley_speed_mps``, ``trolley_position_m``: the trolley as the motor moves it
- ``theta1_rad``, ``theta2_rad``: hook-rope angle and DMP angle relative to it
- ``rope_length_m``: true hoist rope length l1 (not the encoder reading)
- ``hook_x_m``, ``dmp_x_m``: absolute positions of the hook and the DMP centre
- states, 0/1 unless noted: ``gateway_run``, ``gateway_state`` (code of docs/DESIGN.md section 6.3),
  ``forward``, ``reverse`` (operator buttons), ``estop_ok``, ``remote_enable``,
  ``drive_ready``, ``drive_fault``, ``watchdog_tripped``, ``hoist_moving``

A recording of a two-axis crane (``Recorder(path, bridge=True)``) adds the bridge plane's
columns after those, the fields of `BridgeRecordRow`: the bridge's signed setpoint, drive
output, speed and position, its plane's angles and positions (``bridge_theta1_rad`` ...;
the rope length is the one column above, shared by both planes), the gateway's run and
state for the bridge, its buttons and its drive's status.

Rows are buffered in memory and written once a couple of seconds' worth are pending, and
on ``close``: the run loop hands them to a worker thread (``flush_async``) so that disk
writes never block the event loop; stepping mode writes them synchronously.
"""

from __future__ import annotations

import asyncio
import csv
from pathlib import Path
from typing import NamedTuple


class RecordRow(NamedTuple):
    t_s: float
    setpoint_hz: float
    drive_output_hz: float
    trolley_speed_mps: float
    trolley_position_m: float
    theta1_rad: float
    theta2_rad: float
    rope_length_m: float
    hook_x_m: float
    dmp_x_m: float
    gateway_run: bool
    gateway_state: int
    forward: bool
    reverse: bool
    estop_ok: bool
    remote_enable: bool
    drive_ready: bool
    drive_fault: bool
    watchdog_tripped: bool
    hoist_moving: bool


class BridgeRecordRow(NamedTuple):
    bridge_setpoint_hz: float
    bridge_drive_output_hz: float
    bridge_speed_mps: float
    bridge_position_m: float
    bridge_theta1_rad: float
    bridge_theta2_rad: float
    bridge_hook_x_m: float
    bridge_dmp_x_m: float
    bridge_gateway_run: bool
    bridge_gateway_state: int
    bridge_forward: bool
    bridge_reverse: bool
    bridge_drive_ready: bool
    bridge_drive_fault: bool


COLUMNS: tuple[str, ...] = RecordRow._fields
BRIDGE_COLUMNS: tuple[str, ...] = BridgeRecordRow._fields
Row = tuple[float | int | bool, ...]  # a RecordRow, or a RecordRow + BridgeRecordRow


def _cell(value: float | int | bool) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    return f"{value:.9g}"


class Recorder:
    """Writes `RecordRow`s to a CSV file, with the bridge plane's columns if ``bridge``."""

    def __init__(self, path: str | Path, *, bridge: bool = False) -> None:
        self.path = Path(path)
        self.bridge = bridge
        self._file = self.path.open("w", encoding="utf-8", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(COLUMNS + BRIDGE_COLUMNS if bridge else COLUMNS)
        self._rows: list[Row] = []

    def add(self, row: Row) -> None:
        self._rows.append(row)

    @property
    def pending(self) -> int:
        return len(self._rows)

    def _take(self) -> list[Row]:
        rows, self._rows = self._rows, []
        return rows

    def _write(self, rows: list[Row]) -> None:
        self._writer.writerows([_cell(value) for value in row] for row in rows)
        self._file.flush()

    def flush(self) -> None:
        self._write(self._take())

    async def flush_async(self) -> None:
        """Write the buffered rows in a worker thread."""
        await asyncio.to_thread(self._write, self._take())

    def close(self) -> None:
        self.flush()
        self._file.close()
