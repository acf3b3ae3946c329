"""Liveness and readiness (gateway.health) on the snapshots a gateway serves.

The snapshot of a real (never started) service, changed the way a running one changes:
the cycle process up or down, the link connected or not, a fault latched or a refusal.
tests/test_sd_notify.py shows the same over HTTP on a running gateway losing its PLC.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.control.cycle_host import CycleProcessStatus
from gateway.health import cycle_alive, readiness, stale_after_s
from gateway.service import ServiceSnapshot
from tests.api_support import offline_service


def snapshot(tmp_path: Path, **changes: Any) -> ServiceSnapshot:
    base = offline_service(tmp_path).snapshot()
    running = CycleProcessStatus(running=True, pid=1, restarts=0, last_exit="", realtime=None)
    fresh = base.model_copy(
        update={
            "process": running,
            "cycle": base.cycle.model_copy(update={"last_cycle_age_s": 0.01}),
            "link": base.link.model_copy(update={"state": "connected"}),
            "supervisor": base.supervisor.model_copy(update={"state": GatewayState.IDLE}),
        }
    )
    for part, values in changes.items():
        fresh = fresh.model_copy(update={part: getattr(fresh, part).model_copy(update=values)})
    return fresh


def fault(code: FaultCode, state: GatewayState) -> dict[str, Any]:
    return {"state": state, "fault": code, "fault_text": FAULT_TEXT[code]}


def test_ready_only_when_alive_connected_and_no_fault_latched(tmp_path: Path) -> None:
    ok = snapshot(tmp_path)
    assert cycle_alive(ok) and readiness(ok).ready and readiness(ok).reasons == []

    down = snapshot(tmp_path, link={"state": "disconnected", "last_error": "refused"})
    assert cycle_alive(down), "a lost PLC is no reason to restart the gateway"
    assert readiness(down).reasons == ["PLC link disconnected: refused"]

    estop = snapshot(tmp_path, supervisor=fault(FaultCode.ESTOP, GatewayState.FAULT))
    assert cycle_alive(estop)
    assert readiness(estop).reasons == ["fault 3 latched: e-stop opened (needs a reset)"]

    refused = snapshot(
        tmp_path, supervisor=fault(FaultCode.NOT_ENABLED, GatewayState.IDLE)
    )  # a refusal waits for no reset: the crane is usable once the PLC enables it
    assert readiness(refused).ready

    stale = snapshot(tmp_path, cycle={"last_cycle_age_s": stale_after_s(0.02) + 0.01})
    assert not cycle_alive(stale) and not readiness(stale).ready
    gone = snapshot(tmp_path, process={"running": False, "last_exit": "killed by SIGKILL"})
    assert not cycle_alive(gone)
    assert readiness(gone).reasons[0] == "control cycle not running (killed by SIGKILL)"
