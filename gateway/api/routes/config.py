"""GET config (the running profile), PUT and PATCH config/{crane,shaping,inverter,control,observer}.

A PUT replaces that section of the profile with its body, like rewriting the table in
the file: the body is the whole section, as GET config shows it. A field it leaves out
that the saved section sets is refused (422, each such field named) rather than reset to
its default: the defaults are the lab rig's, and an integrator who sends
``{"max_frequency_hz": 55}`` means to change one value, not to put a 50 Hz rig's scaling
on their drive. A field left out that the file does not set takes its default, as it
did before (nothing changes); a field whose default is none (the crane's ``l_h`` beside
``l_2``) left out means none.

A PATCH is a JSON merge patch (RFC 7396) of the section as saved: a field given is set,
a null removes it from the file (it takes its default; a field without one is then
missing, 422), a field not given stays as it is. Its content type is
``application/merge-patch+json``; ``application/json`` is taken too, because most HTTP
clients send that for a JSON body and a section's patch has no other meaning here (a
JSON Patch, RFC 6902, is ``application/json-patch+json``, an array, and refused with
415 like any other type). The merged section is validated with the same validators as
a PUT's body, as part of the whole profile.

Either way the whole profile is then validated and planned, refused during a move
(409), taken by the control cycle at a cycle boundary and only then written atomically
with the file's comments kept, all by ``GatewayService.update_profile`` under one lock
(a PATCH reads the section it merges into under it too): a change that is refused is
never written, and none is half applied. Changes to the PLC link or cycle timing apply only
after a restart (until then the cycle runs as it started); the answer names each changed
field with "live" or "after restart" in ``applies``, and ``restart_fields`` lists every
saved field still waiting for a restart.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, HTTPException, Request, status
from pydantic import BaseModel

from gateway.api.auth import Caller, Identity, require_token
from gateway.api.context import Api
from gateway.api.models import ConfigUpdated
from gateway.api.responses import CHANGES, MOVING, NOT_SAVED, problem
from gateway.physics.params import CraneParams
from gateway.profiles import (
    ControlConfig,
    EditMode,
    InverterConfig,
    ObserverConfig,
    Profile,
    ShapingConfig,
)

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


MERGE_PATCH = "application/merge-patch+json"
PATCH_TYPES = (MERGE_PATCH, "application/json")
SECTIONS: dict[str, type[BaseModel]] = {
    "crane": CraneParams,
    "shaping": ShapingConfig,
    "inverter": InverterConfig,
    "control": ControlConfig,
    "observer": ObserverConfig,
}


@router.get("/config", response_model=Profile)
async def running_profile(api: Api) -> Profile:
    return api.service.profile


def _sent(body: BaseModel) -> dict[str, Any]:
    """What a PUT replaces its section with: the fields sent (derived values, such as the
    crane's l_2 from l_h, stay derived in the file), and None for a field not sent whose
    default is none, which says "none" rather than "left out"."""
    sent = body.model_dump(mode="json", exclude_unset=True)
    for name, field in type(body).model_fields.items():
        if name not in body.model_fields_set and field.default is None:
            sent[name] = None
    return sent


async def _change(
    api: Api, who: Identity, section: str, asked: dict[str, Any], how: EditMode
) -> ConfigUpdated:
    action = f"config/{section}"
    with api.actions.attempt(who, "config", action, new=asked):
        change = await api.writer.update({section: asked}, how)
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
    return await _change(api, who, "crane", _sent(body), "full")


@router.put("/config/shaping", **PUT_SECTION)
async def put_shaping(api: Api, who: Caller, body: ShapingConfig) -> ConfigUpdated:
    return await _change(api, who, "shaping", _sent(body), "full")


@router.put("/config/inverter", **PUT_SECTION)
async def put_inverter(api: Api, who: Caller, body: InverterConfig) -> ConfigUpdated:
    return await _change(api, who, "inverter", _sent(body), "full")


@router.put("/config/control", **PUT_SECTION)
async def put_control(api: Api, who: Caller, body: ControlConfig) -> ConfigUpdated:
    """Cycle and supervision times: the cycle's timing and the link keep running as they
    started until a restart; heartbeat timeout and hoist limits apply live."""
    return await _change(api, who, "control", _sent(body), "full")


@router.put("/config/observer", **PUT_SECTION)
async def put_observer(api: Api, who: Caller, body: ObserverConfig) -> ConfigUpdated:
    """The sway observer's model accuracy and swing sensor noise: taken at rest, the swing
    the observer follows carried over."""
    return await _change(api, who, "observer", _sent(body), "full")


def merge_patch_type(request: Request) -> None:
    """415 for a body that is not declared a JSON merge patch (or plain JSON)."""
    declared = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if declared not in PATCH_TYPES:
        raise HTTPException(
            status.HTTP_415_UNSUPPORTED_MEDIA_TYPE,
            f"a PATCH body is a JSON merge patch: Content-Type {MERGE_PATCH} "
            f"(or application/json), not {declared or 'none'}",
        )


def _patch_route(section: str, model: type[BaseModel]) -> None:
    schema = {"$ref": f"#/components/schemas/{model.__name__}"}
    description = (
        f"A JSON merge patch (RFC 7396) of the {section} section as saved: each field given "
        "is set, a null removes it (it takes its default, or 422 where it has none), the "
        f"others stay. The merged section is validated like a PUT's body ({model.__name__}, "
        "every field optional here) and as part of the whole profile; nothing is applied "
        "unless all of it is. Content-Type application/merge-patch+json or application/json."
    )

    @router.patch(
        f"/config/{section}",
        name=f"patch_{section}",
        summary=f"Patch {section}",
        description=description,
        dependencies=[Depends(require_token), Depends(merge_patch_type)],
        response_model=ConfigUpdated,
        responses={
            **CHANGES,
            **MOVING,
            **NOT_SAVED,
            415: problem("the body is not declared application/merge-patch+json or JSON"),
            503: problem("no control cycle process runs (restarting)"),
        },
        openapi_extra={
            "requestBody": {
                "required": True,
                "content": {
                    MERGE_PATCH: {"schema": schema},
                    "application/json": {"schema": schema},
                },
            }
        },
    )
    async def patch(
        api: Api, who: Caller, patch: Annotated[dict[str, Any], Body()]
    ) -> ConfigUpdated:
        return await _change(api, who, section, patch, "merge")


for _section, _model in SECTIONS.items():
    _patch_route(_section, _model)
