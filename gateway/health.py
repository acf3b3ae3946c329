"""Liveness and readiness of a gateway, judged from one snapshot of its newest cycle.

*Liveness* is whether the process should be restarted: the control cycle runs (its process
is up and has decided within ``stale_after_s``). A dead cycle cannot heal itself past the
host's restart budget, so restarting the whole gateway is the remedy, and the systemd
watchdog pings and the container health check follow it.

*Readiness* is whether the crane can be used through the gateway right now: alive, the PLC
link connected and no fault latched. A latched fault (e-stop, drive fault, a lost link)
waits for an operator's reset on purpose; restarting the gateway would clear it without
one, so readiness must never drive a restart: it is for a load balancer, a supervisory
system or a commissioning script, each of which gets the reasons in words. On a two-axis
crane the reason for a latched fault names the axis it came from (the supervisor's fault
text carries it, "drive fault (bridge)"), and /ready's ``fault_axis`` says it for machines.

Both read the snapshot the API already serves (shared memory, no cycle waits for it).
"""

from __future__ import annotations

from dataclasses import dataclass

from gateway.codes import FaultCode, GatewayState
from gateway.control.present_causes import describe
from gateway.service import ServiceSnapshot

STALE_CYCLES = 10
STALE_MIN_S = 0.5  # a loaded machine may delay a few cycles; that is not a dead cycle


def stale_after_s(cycle_s: float) -> float:
    """No cycle for this long: the cycle counts as dead."""
    return max(STALE_CYCLES * cycle_s, STALE_MIN_S)


def cycle_alive(snapshot: ServiceSnapshot) -> bool:
    age = snapshot.cycle.last_cycle_age_s
    limit = stale_after_s(snapshot.cycle.cycle_s)
    return snapshot.process.running and age is not None and age < limit


@dataclass(frozen=True)
class Readiness:
    ready: bool
    reasons: list[str]


def readiness(snapshot: ServiceSnapshot) -> Readiness:
    """Ready, or every reason why not (cycle, link, latched fault), in that order."""
    reasons: list[str] = []
    if not cycle_alive(snapshot):
        last_exit = snapshot.process.last_exit
        reasons.append("control cycle not running" + (f" ({last_exit})" if last_exit else ""))
    link = snapshot.link
    if link.state != "connected":
        detail = f": {link.last_error}" if link.last_error else ""
        reasons.append(f"PLC link {link.state}{detail}")
    status = snapshot.supervisor
    fault = FaultCode(status.fault)
    if status.state == GatewayState.FAULT and fault.latched:
        reason = f"fault {int(fault)} latched: {status.fault_text} (needs a reset)"
        if status.present:
            reason += f"; present now: {describe(status.present)}"
        reasons.append(reason)
    return Readiness(not reasons, reasons)
