"""GET health (liveness), ready (readiness) and state; no auth, for probes and dashboards."""

from __future__ import annotations

from fastapi import APIRouter, Response, status
from pydantic import Field

from gateway.api.context import Api
from gateway.api.models import Health, Ready
from gateway.health import cycle_alive, readiness
from gateway.link_view import LinkView
from gateway.service import ServiceSnapshot

router = APIRouter(tags=["status"])


@router.get(
    "/health",
    response_model=Health,
    responses={503: {"model": Health, "description": "the control cycle has stopped"}},
)
async def health(api: Api, response: Response) -> Health:
    """Liveness: the control cycle runs (200), or it has stopped (503: restart the gateway).

    Reads what the cycle process wrote into shared memory, so a probe never waits for (or
    delays) a cycle's decision. The PLC link and faults do not count: see ``ready``.
    """
    service = api.service
    snapshot = service.snapshot()
    alive = cycle_alive(snapshot)
    if not alive:
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
    return Health(
        status="ok" if alive else "down",
        cycle_alive=alive,
        last_cycle_age_s=snapshot.cycle.last_cycle_age_s,
        link=snapshot.link.state,
        state=_state(snapshot),
        restart_required=service.restart_required,
    )


@router.get(
    "/ready",
    response_model=Ready,
    responses={
        503: {
            "model": Ready,
            "description": "not ready: cycle down, PLC link not connected or a fault latched",
        }
    },
)
async def ready(api: Api, response: Response) -> Ready:
    """Readiness: alive, PLC link connected, no latched fault (200); else 503 and why."""
    snapshot = api.service.snapshot()
    verdict = readiness(snapshot)
    if not verdict.ready:
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
    return Ready(
        ready=verdict.ready,
        reasons=verdict.reasons,
        link=snapshot.link.state,
        state=_state(snapshot),
        fault=int(snapshot.supervisor.fault),
        fault_axis=snapshot.supervisor.fault_axis,
        present=list(snapshot.supervisor.present),
    )


def _state(snapshot: ServiceSnapshot) -> str | None:
    return snapshot.supervisor.state.name if snapshot.cycle.last_cycle_age_s is not None else None


class StateView(ServiceSnapshot):
    link_view: LinkView = Field(
        description="the PLC link as it is (connection, latched link fault, failing "
        "requests) and since when: what the dashboard shows (gateway.link_view)"
    )


@router.get("/state", response_model=StateView)
async def state(api: Api) -> StateView:
    """Supervisor status, PLC link counters and cycle statistics."""
    snapshot = api.service.snapshot()
    view = api.state_events.link.latest(snapshot)
    return StateView(**dict(snapshot), link_view=view)
