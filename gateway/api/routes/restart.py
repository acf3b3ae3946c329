"""POST restart: this crane's control cycle process stopped in order and started again.

What the PLC link and the cycle timing say applies only after a restart
(``GatewayService.restart_fields``); on a site of several cranes that restart is this
crane's alone, the others' cycles untouched. An engineer's (it drops the PLC link for a
second or two), at rest only (409 while an axis moves), and answered once the new process
has run its first cycle, so a 200 means the crane runs again.
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Depends, HTTPException, status
from pydantic import BaseModel, Field

from gateway.api.auth import Caller, require_token
from gateway.api.context import Api
from gateway.api.responses import CHANGES, problem
from gateway.service import MoveInProgress

router = APIRouter(tags=["commands"], dependencies=[Depends(require_token)], responses=CHANGES)


class CycleRestarted(BaseModel):
    pid: int | None = Field(description="the new cycle process")
    state: str = Field(description="the gateway state after its first cycle")
    restart_fields: list[str] = Field(description="changes still waiting for a restart")


@router.post(
    "/restart",
    response_model=CycleRestarted,
    responses={
        409: problem("an axis moves, or the saved profile needs the gateway restarted"),
        503: problem("the new cycle process did not start: the crane is stopped"),
    },
)
async def restart(api: Api, who: Caller) -> CycleRestarted:
    """Restart this crane's control cycle with its saved profile (engineer; at rest)."""
    before = api.service.snapshot().process.pid
    with api.actions.attempt(who, "command", "restart"):
        try:
            # Seconds of a process's start: in a thread, so the loop serves everything else.
            await asyncio.to_thread(api.service.restart)
        except (MoveInProgress, ValueError) as error:
            raise HTTPException(status.HTTP_409_CONFLICT, str(error)) from None
        except RuntimeError as error:
            raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(error)) from None
    snapshot = api.service.snapshot()
    pid = snapshot.process.pid
    api.actions.command(
        who, "restart", f"cycle restarted (pid {before} -> {pid})", before, pid, 200
    )
    return CycleRestarted(
        pid=pid, state=snapshot.supervisor.state.name, restart_fields=api.service.restart_fields
    )
