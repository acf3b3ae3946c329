"""POST stop (decelerate with the anti-sway profile), POST reset (clear a latched fault) and
PUT payload (select the payload where the PLC map carries no payload id).

All only queue a request that the supervisor takes at its next cycle (a payload change
at rest), so they answer 202; 503 while no control cycle process runs (it is being
restarted, and a request for the one that died would be lost or, for a reset, would
acknowledge a restart before it happened).
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Depends, HTTPException, status

from gateway.api.auth import Caller, require_token
from gateway.api.context import Api
from gateway.api.errors import invalid
from gateway.api.models import CommandAccepted, PayloadSelection
from gateway.api.responses import CHANGES, problem
from gateway.control.cycle_host import CycleUnavailable
from gateway.service import PayloadSelectedByPlc

router = APIRouter(
    tags=["commands"],
    dependencies=[Depends(require_token)],
    responses={**CHANGES, 503: problem("no control cycle process runs (restarting)")},
)


def _unavailable(error: CycleUnavailable) -> HTTPException:
    return HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(error))


def _accepted(api: Api, command: Literal["stop", "reset", "payload"]) -> CommandAccepted:
    state = api.service.snapshot().supervisor.state
    return CommandAccepted(command=command, state=state.name)


@router.post("/stop", status_code=status.HTTP_202_ACCEPTED, response_model=CommandAccepted)
async def stop(api: Api, who: Caller) -> CommandAccepted:
    """Software stop: every axis decelerates to rest with its anti-sway profile."""
    before = api.service.snapshot().supervisor.state.name
    with api.actions.attempt(who, "command", "stop"):
        try:
            api.service.request_stop()
        except CycleUnavailable as error:
            raise _unavailable(error) from None
    api.actions.command(who, "stop", "stop requested", old=before)
    return _accepted(api, "stop")


@router.post("/reset", status_code=status.HTTP_202_ACCEPTED, response_model=CommandAccepted)
async def reset(api: Api, who: Caller) -> CommandAccepted:
    """Clear a latched fault once its cause is gone; motion then needs a fresh press."""
    status = api.service.snapshot().supervisor
    before = f"fault {status.fault.value}: {status.fault_text}"
    with api.actions.attempt(who, "command", "reset"):
        try:
            api.service.request_reset()
        except CycleUnavailable as error:
            raise _unavailable(error) from None
    api.state_events.reset_asked(who.name)
    api.actions.command(who, "reset", "fault reset requested", old=before)
    return _accepted(api, "reset")


@router.put(
    "/payload",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=CommandAccepted,
    responses={409: problem("the PLC selects the payload")},
)
async def select_payload(api: Api, who: Caller, body: PayloadSelection) -> CommandAccepted:
    """Plan for payload ``id`` from the next time the trolley is at rest (422 if the profile
    has no such payload)."""
    before = api.service.snapshot().supervisor.payload_requested
    with api.actions.attempt(who, "command", "payload", new=body.id):
        try:
            api.service.request_payload(body.id)
        except PayloadSelectedByPlc as error:
            raise HTTPException(status.HTTP_409_CONFLICT, str(error)) from None
        except ValueError as error:
            raise invalid(("body", "id"), str(error), body.id) from None
        except CycleUnavailable as error:
            raise _unavailable(error) from None
    api.state_events.payload_asked(body.id, who.name)
    text = f"payload {body.id} selected (taken at rest)"
    api.actions.command(who, "payload", text, old=before, new=body.id)
    return _accepted(api, "payload")
