"""Which fault is latched when several causes are present in the same cycle: one list.

The supervisor collects every cause a reading shows (the shared ones and each axis's) and
latches the one highest in ``FAULT_PRIORITY``; two axes with the same cause go in the
profile's axis order. The order reads from the widest cause to the narrowest: without a
reading nothing else is known; an open e-stop chain stops the crane whatever else is
wrong; the PLC's watchdog trip, which withdraws every drive's run and which a PLC may
report as a drive fault as well, outranks the drive's fault; a drive that reports a fault
outranks a PLC that stopped counting (whose readings
may be stale); the causes that only a moving or starting drive can have come last, and
of those the drive against the plan last of all (``gateway.control.drive_watch``): the
gateway's own clamped setpoint first (a cause it knows), a wrong direction before an
overspeed (a reversed drive may run fast too), a stall last (a drive that tripped stalls
as well, and its own fault says more).

Causes found outside a reading (CYCLE_RESTARTED from a restarted cycle process, INTERNAL
from a computation that failed) are latched when they happen. Whatever latched first
stays latched until a reset: a later cause never replaces it (``CRANE_TABLE``'s
``LATCHED x CAUSE`` row).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TypeVar

from gateway.codes import FaultCode

Where = TypeVar("Where")

FAULT_PRIORITY: tuple[FaultCode, ...] = (
    FaultCode.LINK_LOST,
    FaultCode.ESTOP,
    FaultCode.PLC_WATCHDOG_TRIPPED,
    FaultCode.DRIVE_FAULT,
    FaultCode.PLC_HEARTBEAT,
    FaultCode.DRIVE_NOT_READY,
    FaultCode.DRIVE_ENABLE_TIMEOUT,
    FaultCode.DRIVE_DISABLED,
    FaultCode.SETPOINT_CLAMPED,
    FaultCode.WRONG_DIRECTION,
    FaultCode.OVERSPEED,
    FaultCode.STALL,
)

_RANK = {cause: rank for rank, cause in enumerate(FAULT_PRIORITY)}


def winning_cause(causes: Iterable[tuple[FaultCode, Where]]) -> tuple[FaultCode, Where] | None:
    """The cause highest in ``FAULT_PRIORITY`` (the first given among equals), or None.

    ``causes`` pairs each cause with where it came from; a cause not in the list (NONE, a
    refusal) is a programming error, not a lower rank.
    """
    best: tuple[FaultCode, Where] | None = None
    for cause in causes:
        if best is None or _RANK[cause[0]] < _RANK[best[0]]:
            best = cause
    return best
