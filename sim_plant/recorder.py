"""CSV recording of a simulation run, one row per record period.

Columns, with a header line: the crane's and the trolley's (`COLUMNS`), then each further
travel axis's (`AXIS_COLUMNS`, each spelled as a map spells the axis's signals:
``<axis>_speed_mps``, ``<axis>_theta1_rad``; ``columns``):

- ``t_s``: simulated time, s
- ``setpoint_hz``: the gateway's frequency setpoint, signed by its reverse bit, Hz
- ``drive_output_hz``: the drive's output frequency (ramp-function generator), signed, Hz
- ``trolley_speed_mps``, ``trolley_position_m``: the trolley as the motor moves it
- ``theta1_rad``, ``theta2_rad``: hook-rope angle and DMP angle relative to it
- ``rope_length_m``: true hoist rope length l1 (not the encoder reading), one for every plane
- ``hook_x_m``, ``dmp_x_m``: absolute positions of the hook and the DMP centre
- states, 0/1 unless noted: ``gateway_run``, ``gateway_state`` (code of docs/DESIGN.md section 6.3),
  ``forward``, ``reverse`` (operator buttons), ``estop_ok``, ``remote_enable``,
  ``drive_ready``, ``drive_fault``, ``watchdog_tripped``, ``hoist_moving``
- ``swing_sensor_rad``: the swing sensor's reading (noise, quantisation and all;
  ``sim_plant.swing_sensor``), beside theta1's truth
- ``gateway_swing_estimate_deg``: the swing estimate as the gateway last wrote it, deg
- ``settle_request``: the pendant's settle button, 0/1

Rows are buffered in memory and written once a couple of seconds' worth are pending, and
on ``close``: the run loop hands them to a worker thread (``flush_async``) so that disk
writes never block the event loop; stepping mode writes them synchronously.
"""

from __future__ import annotations

import asyncio
import csv
from collections.abc import Mapping, Sequence
from pathlib import Path

from gateway.plc.signal_names import TROLLEY, AxisName, spell

# The crane's columns and the trolley's (by their generic names), in the one-axis order.
_LAYOUT: tuple[tuple[str, bool], ...] = (
    ("t_s", False),
    ("setpoint_hz", True),
    ("drive_output_hz", True),
    ("speed_mps", True),
    ("position_m", True),
    ("theta1_rad", True),
    ("theta2_rad", True),
    ("rope_length_m", False),
    ("hook_x_m", True),
    ("dmp_x_m", True),
    ("gateway_run", True),
    ("gateway_state", True),
    ("forward", True),
    ("reverse", True),
    ("estop_ok", False),
    ("remote_enable", False),
    ("drive_ready", True),
    ("drive_fault", True),
    ("watchdog_tripped", False),
    ("hoist_moving", False),
    ("swing_sensor_rad", True),
    ("gateway_swing_estimate_deg", True),
    ("settle_request", False),
)
CRANE_COLUMNS: tuple[str, ...] = tuple(name for name, per_axis in _LAYOUT if not per_axis)
AXIS_COLUMNS: tuple[str, ...] = tuple(name for name, per_axis in _LAYOUT if per_axis)
COLUMNS: tuple[str, ...] = tuple(
    spell(TROLLEY, name) if per_axis else name for name, per_axis in _LAYOUT
)
Value = float | int | bool
Row = tuple[Value, ...]


def columns(axes: Sequence[AxisName] = (TROLLEY,)) -> tuple[str, ...]:
    """The recording's columns for a crane with travel axes ``axes`` (the trolley first)."""
    return COLUMNS + tuple(spell(axis, name) for axis in axes[1:] for name in AXIS_COLUMNS)


def _cell(value: Value) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    return f"{value:.9g}"


class Recorder:
    """Writes rows to a CSV file, with the columns of travel axes ``axes`` (``columns``)."""

    def __init__(self, path: str | Path, *, axes: Sequence[AxisName] = (TROLLEY,)) -> None:
        self.path = Path(path)
        self.axes = tuple(axes)
        self.columns = columns(self.axes)
        self._file = self.path.open("w", encoding="utf-8", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(self.columns)
        self._rows: list[Row] = []

    def add(self, values: Mapping[str, Value]) -> None:
        """Buffer one row: ``values`` by column name, every column of the recording."""
        self._rows.append(tuple(values[name] for name in self.columns))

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
