"""GET config (the running profile) and PUT config/{crane,shaping,inverter,control}.

A PUT replaces that section of the profile with its body (fields left out take their
defaults), like editing the table in the file: the body is checked against the section's
model first, then the whole profile is validated and planned, refused during a move
(409), taken by the control cycle at a cycle boundary and only then written atomically
with the file's comments kept, all by ``GatewayService.update_profile``: a change that is
refused is never written. Changes to the PLC link or cycle timing apply only
after a restart (until then the cycle runs as it started); the answer names each changed
field with "live" or "after restart" in ``applies``, and ``restart_fields`` lists every
saved field still waiting for a restart.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from pydantic import BaseModel

from gateway.api.auth import Caller, Identity, require_token
from gateway.api.context import Api
from gateway.api.models import ConfigUpdated
from gateway.api.responses import CHANGES, MOVING, NOT_SAVED, problem
from gateway.physics.params import CraneParams
from gateway.profiles import ControlConfig, InverterConfig, Profile, ShapingConfig

router = APIRouter(tags=["config"])
PUT_SECTION: dict[str, Any] = {  # keyword arguments of router.put, each of its own type
    "dependencies": [Depends(require_token)],
    "response_model": ConfigUpdated,
    "responses": {
        **CHANGES,
        **MOVING,
        **NOT_SAVED,
        503: problem("no control cycle process runs (restarting)"),
    },
}


@router.get("/config", response_model=Profile)
async def running_profile(api: Api) -> Profile:
    return api.service.profile


async def _replace(api: Api, who: Identity, section: str, body: BaseModel) -> ConfigUpdated:
    # Only what the client sent goes into the file: derived values (the crane's l_2 from
    # l_h) and defaults stay derived and defaulted there.
    action = f"config/{section}"
    asked = body.model_dump(mode="json", exclude_unset=True)
    with api.actions.attempt(who, "config", action, new=asked):
        change = await api.writer.update({section: asked})
    api.actions.config_changed(who, action, change)
    # Constructed, not validated: the profile was validated once, when it was saved, and
    # a Profile field runs the profile's cross-field validators again even on an instance.
    return ConfigUpdated.model_construct(
        profile=change.profile,
        restart_required=bool(change.restart_fields),
        applies=change.applies,
        restart_fields=change.restart_fields,
    )


@router.put("/config/crane", **PUT_SECTION)
async def put_crane(api: Api, who: Caller, body: CraneParams) -> ConfigUpdated:
    """Crane geometry and limits (the ERL table is not re-solved: POST erl/solve)."""
    return await _replace(api, who, "crane", body)


@router.put("/config/shaping", **PUT_SECTION)
async def put_shaping(api: Api, who: Caller, body: ShapingConfig) -> ConfigUpdated:
    return await _replace(api, who, "shaping", body)


@router.put("/config/inverter", **PUT_SECTION)
async def put_inverter(api: Api, who: Caller, body: InverterConfig) -> ConfigUpdated:
    return await _replace(api, who, "inverter", body)


@router.put("/config/control", **PUT_SECTION)
async def put_control(api: Api, who: Caller, body: ControlConfig) -> ConfigUpdated:
    """Cycle and supervision times: the cycle's timing and the link keep running as they
    started until a restart; heartbeat timeout and hoist limits apply live."""
    return await _replace(api, who, "control", body)
