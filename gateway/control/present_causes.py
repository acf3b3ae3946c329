"""The latching causes present now, beside the one latched: each with its code and since when.

A latched fault says what stopped the crane; it stays until a reset and says nothing of
what is wrong now. With LINK_LOST latched and a drive fault present, the operator must see
both, and a reset must be able to say why it cannot clear. So the supervisor keeps, every
cycle, the set of causes its reading shows (``CAUSE_BITS``: the link, the e-stop, the
drive's fault ...), each with the cycle time it was first seen, and the axes it is
present on (none for a shared cause).

The set travels as a bit mask over ``CAUSE_BITS`` (one bit per code: the mask fits one
16-bit PLC register, and the cycle record carries it with one since-time per bit), so
its per-cycle cost is an integer and, when a cause appears, one float. The bit table is
fixed: PLC programs decode it (``docs/operations.md`` lists it), so a bit, once given,
never changes.

Which of them a reset can act on: the drive's latched fault and the PLC's watchdog trip
are acknowledged by the gateway's fault-reset pulse (``ACKNOWLEDGED_BY_RESET``); an open
e-stop, a lost link or a PLC that stopped counting are not, and a reset cannot clear
while one is present.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from pydantic import BaseModel, ConfigDict, Field

from gateway.codes import FAULT_TEXT, FaultCode
from gateway.plc.signal_names import AxisName

CAUSE_BITS: tuple[FaultCode, ...] = (
    FaultCode.LINK_LOST,  # bit 0
    FaultCode.PLC_HEARTBEAT,  # bit 1
    FaultCode.ESTOP,  # bit 2
    FaultCode.DRIVE_FAULT,  # bit 3
    FaultCode.DRIVE_NOT_READY,  # bit 4
    FaultCode.DRIVE_ENABLE_TIMEOUT,  # bit 5
    FaultCode.DRIVE_DISABLED,  # bit 6
    FaultCode.OVERSPEED,  # bit 7
    FaultCode.SETPOINT_CLAMPED,  # bit 8
    FaultCode.WRONG_DIRECTION,  # bit 9
    FaultCode.STALL,  # bit 10
    FaultCode.PLC_WATCHDOG_TRIPPED,  # bit 11
)
"""Bit ``i`` of the present-causes mask is ``CAUSE_BITS[i]``."""

BIT_OF: dict[FaultCode, int] = {code: bit for bit, code in enumerate(CAUSE_BITS)}
ACKNOWLEDGED_BY_RESET = frozenset({FaultCode.DRIVE_FAULT, FaultCode.PLC_WATCHDOG_TRIPPED})


class PresentCause(BaseModel):
    """One latching cause present in the last cycle."""

    model_config = ConfigDict(frozen=True)

    code: FaultCode
    text: str
    axes: tuple[AxisName, ...] = Field(
        default=(), description="the axes it is present on; empty: a shared cause"
    )
    since_s: float = Field(description="the cycle time it was first seen (s since start)")
    age_s: float = Field(description="how long it has been present, as of the last cycle")


def mask_of(codes: Iterable[FaultCode]) -> int:
    """The mask with the bit of each of ``codes``."""
    mask = 0
    for code in codes:
        mask |= 1 << BIT_OF[code]
    return mask


def codes_of(mask: int) -> tuple[FaultCode, ...]:
    """The codes whose bits ``mask`` has, in bit order."""
    return tuple(code for bit, code in enumerate(CAUSE_BITS) if mask >> bit & 1)


def describe(causes: Iterable[PresentCause]) -> str:
    """'code 4: drive fault (bridge); code 3: e-stop opened': the operator's list."""
    parts = []
    for cause in causes:
        where = f" ({', '.join(cause.axes)})" if cause.axes else ""
        parts.append(f"code {cause.code.value}: {cause.text}{where}")
    return "; ".join(parts)


class PresentTracker:
    """The causes present and since when, kept across cycles (the cycle process's)."""

    def __init__(self) -> None:
        self.mask = 0
        self.since = [0.0] * len(CAUSE_BITS)
        self.axes: dict[FaultCode, tuple[AxisName, ...]] = {}

    def update(self, now: float, causes: Sequence[tuple[FaultCode, AxisName | None]]) -> None:
        """This cycle's causes (each with the axis it came from, None: shared)."""
        if not causes and not self.mask:
            return  # the usual cycle: nothing present before or now
        where: dict[FaultCode, list[AxisName]] = {}
        for code, axis in causes:
            found = where.setdefault(code, [])
            if axis is not None and axis not in found:
                found.append(axis)
        mask = mask_of(where)
        appeared = mask & ~self.mask
        bit = 0
        while appeared >> bit:
            if appeared >> bit & 1:
                self.since[bit] = now
            bit += 1
        self.mask = mask
        self.axes = {code: tuple(axes) for code, axes in where.items() if axes}

    def present(self, now: float) -> tuple[PresentCause, ...]:
        """The causes present, in bit order, aged as of ``now``."""
        if not self.mask:
            return ()
        return tuple(
            PresentCause(
                code=code,
                text=FAULT_TEXT[code],
                axes=self.axes.get(code, ()),
                since_s=self.since[BIT_OF[code]],
                age_s=now - self.since[BIT_OF[code]],
            )
            for code in codes_of(self.mask)
        )
