"""The I/O checkout's table, as text for a terminal and as CSV for a commissioning sheet.

``io check`` prints it once, ``io watch`` redraws it in place; the CSV carries every field
of the tag list (``gateway.plc.tag_list.Tag``) and, where the tags were read, the reading.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence

from gateway.plc.maps import TABLE_NAMES
from gateway.plc.tag_list import Tag
from gateway.plc.tag_reader import TagReading

COLUMNS = ("signal", "dir", "table", "address", "type", "raw", "value", "unit", "status")


def _number(value: float | int | bool | None) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def _row(reading: TagReading) -> tuple[str, ...]:
    tag = reading.tag
    status = reading.status if reading.status == "ok" else f"{reading.status}: {reading.answer}"
    return (
        tag.signal,
        tag.direction,
        "node" if tag.table == "node" else TABLE_NAMES[tag.table],
        tag.address,
        tag.type,
        _number(reading.raw),
        _number(reading.value),
        tag.unit or "",
        status,
    )


def text_table(readings: Sequence[TagReading]) -> str:
    """The readings as aligned columns, one tag a line, under a header."""
    rows = [COLUMNS, *(_row(reading) for reading in readings)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS) - 1)]
    return "\n".join(
        "  ".join(
            [*(cell.ljust(width) for cell, width in zip(row[:-1], widths, strict=True)), row[-1]]
        )
        for row in rows
    )


def csv_table(tags: Sequence[Tag], readings: Sequence[TagReading] | None = None) -> str:
    """The tag list as CSV (``raw`` and ``value`` are the scaling's ranges, "lo hi"), with
    each tag's reading (``read_raw``, ``read_value``, ``status``) where it was read."""
    read = {(r.tag.direction, r.tag.signal): r for r in readings or ()}
    fields = [*Tag.model_fields, "read_raw", "read_value", "status", "answer"]
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for tag in tags:
        row: dict[str, object] = {
            name: "" if value is None else value for name, value in tag.model_dump().items()
        }
        for name in ("raw", "value"):
            pair = getattr(tag, name)
            row[name] = "" if pair is None else f"{pair[0]:g} {pair[1]:g}"
        reading = read.get((tag.direction, tag.signal))
        if reading is not None:
            row.update(
                read_raw=_number(reading.raw) if reading.raw is not None else "",
                read_value=_number(reading.value) if reading.value is not None else "",
                status=reading.status,
                answer=reading.answer,
            )
        writer.writerow(row)
    return out.getvalue()
