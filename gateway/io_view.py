"""What ``GET /api/v1/io`` and the dashboard's I/O page show: every mapped input and
output of the running gateway, raw and scaled, with its quality and last change.

Built in the API process from the newest cycle record (``gateway.control.io_image``), so
it costs the cycle nothing and opens no second connection to the PLC; it only reads, and
nothing here can force an output.

``raw`` is the value on the wire, computed back from the decoded value through the
tag's scaling: exact for integer registers, bit fields and integer nodes (the decode is
``raw * scale + offset`` of an integer, and ``round`` undoes it, as ``raw_integer``
does for a write); for a bit, coil or discrete input the bit as the PLC holds it (before
``invert``); for a float register or node the float computed back, exact where the
scaling is 1 and 0 (the usual case for floats), else within a float's rounding. A 64-bit
integer beyond 2**53 is carried as a float and loses its low bits.

``quality``: ``good``; ``implausible`` with why (a raw value outside the entry's ``raw``
range, which the link decodes as no value rather than clamping it; a float that is not
a number); ``stale`` when the value is not live (the PLC link is not connected, no cycle
runs or it has stalled, nothing read or written yet), the last value still shown.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, Field

from gateway.plc.tag_list import Direction, Tag, TagTable
from gateway.service import ServiceSnapshot

Quality = Literal["good", "implausible", "stale"]
_BITS = ("bool", "bit", "Boolean")
_FLOATS = ("float32", "float64", "Double", "Float")
Scalar = float | int | bool


class IoRow(BaseModel):
    signal: str
    direction: Direction
    axis: str | None = Field(description="None for the crane's own signals (e-stop, heartbeat)")
    table: TagTable
    address: str = Field(description="as the profile numbers it (the NodeId for OPC UA)")
    wire_address: int | None = Field(description="0-based, as a Modbus request carries it")
    bit: int | None = Field(None, description="a bit's, or a bit field's lowest, in its register")
    bits: int | None = Field(None, description="a bit field's width")
    type: str
    unit: str | None
    raw: Scalar | None = Field(description="the value on the wire (see the module's notes)")
    value: Scalar | None = Field(description="in engineering units, as the gateway uses it")
    quality: Quality
    why: str = Field("", description="why it is not good")
    last_change_s: float | None = Field(
        description="seconds before the newest cycle that the value last changed (None: never)"
    )


class IoView(BaseModel):
    transport: str
    link_state: str
    cycle_t_s: float | None = Field(description="the newest cycle's time since the start")
    axes: list[str]
    tags: list[IoRow]


def _raw(tag: Tag, value: float) -> Scalar:
    if tag.type in _BITS:
        return int(bool(value) != tag.invert)
    back = (value - tag.offset) / tag.scale
    return back if tag.type in _FLOATS else round(back)


def _value(tag: Tag, value: float) -> Scalar:
    if tag.type in _BITS:
        return bool(value)
    return value if tag.type in _FLOATS or tag.scale != 1.0 or tag.offset else round(value)


def _unlive(snapshot: ServiceSnapshot) -> str:
    """Why no value is live now, or "" while the cycle runs connected."""
    if not snapshot.process.running:
        return "no control cycle runs"
    if snapshot.cycle.stalled:
        return "the control cycle has stalled"
    if snapshot.link.state != "connected":
        return f"PLC link {snapshot.link.state}"
    return ""


def _row(
    tag: Tag, value: float | None, changed: float | None, now: float | None, unlive: str
) -> IoRow:
    raw: Scalar | None = None
    scaled: Scalar | None = None
    quality: Quality = "good"
    why = ""
    if tag.constant is not None:
        raw = scaled = tag.constant
    elif value is not None and not math.isnan(value):
        raw, scaled = _raw(tag, value), _value(tag, value)
    if unlive:
        quality, why = "stale", unlive
    elif scaled is None and tag.direction == "output":
        quality, why = "stale", "not written yet"
    elif scaled is None and tag.raw is not None:
        quality, why = "implausible", f"raw value outside raw = {list(tag.raw)}"
    elif scaled is None and tag.type in _FLOATS:
        quality, why = "implausible", "not a number"
    elif scaled is None:
        quality, why = "stale", "not read yet"
    age = None if changed is None or now is None else max(now - changed, 0.0)
    return IoRow(
        signal=tag.signal,
        direction=tag.direction,
        axis=tag.axis,
        table=tag.table,
        address=tag.address,
        wire_address=tag.wire_address,
        bit=tag.bit,
        bits=tag.bits,
        type=tag.type,
        unit=tag.unit,
        raw=raw,
        value=scaled,
        quality=quality,
        why=why,
        last_change_s=age,
    )


def io_view(
    tags: list[Tag],
    values: tuple[float, ...],
    changes: list[float | None],
    now: float | None,
    snapshot: ServiceSnapshot,
) -> IoView:
    """The rows of ``tags`` from the newest record's ``values`` (empty before the first
    cycle), ``changes`` (the ``t`` each last changed) and that record's ``t``, ``now``."""
    unlive = _unlive(snapshot) if values else "no cycle yet"
    rows = [
        _row(tag, values[i] if values else None, changes[i] if changes else None, now, unlive)
        for i, tag in enumerate(tags)
    ]
    return IoView(
        transport=snapshot.link.transport,
        link_state=snapshot.link.state,
        cycle_t_s=now,
        axes=list(snapshot.axes),
        tags=rows,
    )
