"""POST stop (decelerate with the anti-sway profile), POST reset (clear a latched fault),
POST settle (damp the swing present at rest) and PUT payload (select the payload where the
PLC map carries no payload id).

All only queue a request that the supervisor takes at its next cycle (a payload change
at rest), so they answer 202; 503 while no control cycle process runs (it is being
restarted, and a request for the one that died would be lost or, for a reset, would
acknowledge a restart before it happened). A reset that cannot clear the latched fault
answers 409 naming the causes still present (``reset``); a settle asked while an axis moves
or the gateway is not ready answers 409 with the reason (``settle``).
"""

from __future__ import annotations

import asyncio
import time
from typing import Literal

from fastapi import APIRouter, Depends, HTTPException, status
from fastapi.responses import JSONResponse

from gateway.api.auth import Caller, Identity, require_token
from gateway.api.context import Api
from gateway.api.errors import invalid
from gateway.api.models import CommandAccepted, PayloadSelection, ResetRefused
from gateway.api.responses import CHANGES, problem
from gateway.codes import FaultCode, GatewayState
from gateway.control.cycle_host import CycleUnavailable
from gateway.control.present_causes import ACKNOWLEDGED_BY_RESET, PresentCause, describe
from gateway.control.supervisor import RESET_PULSE_S, SupervisorStatus
from gateway.health import readiness
from gateway.service import PayloadSelectedByPlc, ServiceSnapshot

router = APIRouter(
    tags=["commands"],
    dependencies=[Depends(require_token)],
    responses={**CHANGES, 503: problem("no control cycle process runs (restarting)")},
)


def _unavailable(error: CycleUnavailable) -> HTTPException:
    return HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(error))


def _accepted(api: Api, command: Literal["stop", "reset", "settle", "payload"]) -> CommandAccepted:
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


@router.post(
    "/settle",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=CommandAccepted,
    responses={409: problem("an axis is not at rest, or the gateway is not ready: the reason")},
)
async def settle(api: Api, who: Caller) -> CommandAccepted:
    """Damp the swing present at rest with the shortest move inside the travel window.

    Asked of the newest snapshot: every axis at rest (idle, setpoint 0) and the gateway
    ready (cycle, link, no latched fault, remote enable on and the e-stop healthy), else
    409 naming what is not, and nothing is sent. The cycle takes it as it takes the
    pendant's settle button (``settle_request``); what it then moves is the cycle's
    decision, shown in ``/state``.
    """
    snapshot = api.service.snapshot()
    before = snapshot.supervisor.state.name
    with api.actions.attempt(who, "command", "settle"):
        refusal = _settle_refusal(snapshot)
        if refusal is not None:
            raise HTTPException(status.HTTP_409_CONFLICT, refusal)
        try:
            api.service.request_settle()
        except CycleUnavailable as error:
            raise _unavailable(error) from None
    api.actions.command(who, "settle", "settle requested", old=before)
    return _accepted(api, "settle")


def _settle_refusal(snapshot: ServiceSnapshot) -> str | None:
    """Why a settle cannot be asked now (None: it can): not ready, or not at rest."""
    if not snapshot.process.running:
        return None  # the send answers 503, as every command's does while restarting
    reasons = readiness(snapshot).reasons
    for axis, own in snapshot.supervisor.axes.items():
        if own.state is GatewayState.DISABLED:
            reasons.append(f"{axis} disabled (remote enable off or the e-stop not healthy)")
        elif own.state is not GatewayState.FAULT and (
            own.state is not GatewayState.IDLE or own.setpoint_mps != 0.0
        ):
            reasons.append(f"{axis} not at rest ({own.state.name.lower()})")
    return "; ".join(reasons) or None


# How long a reset waits for its pulse's verdict: the pulse, and a loaded host's delay of
# the cycle and of the record that reports it.
RESET_VERDICT_S = RESET_PULSE_S + 1.0
VERDICT_POLL_S = 0.02


@router.post(
    "/reset",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=CommandAccepted,
    responses={
        409: {
            "model": ResetRefused,
            "description": "a cause is present that the reset cannot clear: the fault stays",
        }
    },
)
async def reset(api: Api, who: Caller) -> CommandAccepted | JSONResponse:
    """Clear a latched fault once its cause is gone; motion then needs a fresh press.

    Decided from the newest snapshot's present causes. One that no reset acts on (an open
    e-stop, a lost link, a PLC that stopped counting) answers 409 at once and nothing is
    sent. One that the fault-reset pulse acknowledges (the drive's latched fault, the PLC's
    watchdog trip) may be gone after it, or its cause may still be there: the pulse is sent
    and the answer waits for its verdict (``RESET_VERDICT_S`` at most), 409 if the fault is
    still latched with a cause present. A 409 is audited as refused, naming every cause.
    A cause that appears after the check is still the cycle's to judge: it keeps the
    fault latched whatever this route answered, as it always does.
    """
    now = api.service.snapshot().supervisor
    before = f"fault {now.fault.value}: {now.fault_text}"
    latched = now.fault is not FaultCode.NONE
    blocking = [cause for cause in now.present if cause.code not in ACKNOWLEDGED_BY_RESET]
    if latched and blocking:
        return _reset_refused(api, who, now, list(now.present), sent=False)
    with api.actions.attempt(who, "command", "reset"):
        try:
            api.service.request_reset()
        except CycleUnavailable as error:
            raise _unavailable(error) from None
    api.state_events.reset_asked(who.name)
    api.actions.command_sent(who, "reset", "fault reset requested")
    if latched and now.present:
        after = await _reset_verdict(api, now.resets_blocked)
        if after is not None:
            return _reset_refused(api, who, after, list(after.present), sent=True)
    api.actions.command_done(who, "reset", old=before)
    return _accepted(api, "reset")


async def _reset_verdict(api: Api, blocked_before: int) -> SupervisorStatus | None:
    """The status once the pulse ended with the fault still latched and a cause there,
    or None: cleared, or no verdict in time (the cycle goes on judging it)."""
    deadline = time.monotonic() + RESET_VERDICT_S
    while time.monotonic() < deadline:
        await asyncio.sleep(VERDICT_POLL_S)
        now = api.service.snapshot().supervisor
        if now.fault is FaultCode.NONE:
            return None
        if now.resets_blocked > blocked_before and now.present:
            return now
    return None


def _reset_refused(
    api: Api, who: Identity, now: SupervisorStatus, present: list[PresentCause], sent: bool
) -> JSONResponse:
    """409: the fault stays, and why; audited as refused."""
    pulsed = " (the PLC got the fault-reset pulse)" if sent else ""
    detail = f"fault {now.fault.value} stays latched{pulsed}: still present: {describe(present)}"
    api.actions.refused(who, "command", "reset", detail, status=status.HTTP_409_CONFLICT)
    body = ResetRefused(detail=detail, fault=int(now.fault), present=present)
    return JSONResponse(body.model_dump(mode="json"), status_code=status.HTTP_409_CONFLICT)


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
