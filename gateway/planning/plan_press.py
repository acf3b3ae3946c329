"""The `plan` use case: one press of the forward button, for the CLI and GET plan alike.

Checks in the order a user fixes them (payload, tables, rope length, speed, method), each
failure a ``PlanError`` naming the request field, so the CLI prints one line and the API
answers 422 with the same text.
"""

from __future__ import annotations

from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field

from gateway.payloads import MAX_PAYLOAD_ID, Payload
from gateway.physics.robust_spec import RobustSpec
from gateway.planning.freshness import SOLVE_HINT, table_problem
from gateway.plc.signal_names import AxisName
from gateway.profiles import Profile
from gateway.shaping.methods import Shaper
from gateway.shaping.plan import Plan, press_hold_release
from gateway.shaping.registry import TABLE_OF_METHOD, ShaperName, make_shaper


class PlanRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    l1: float = Field(description="hoist rope length, m")
    v_max: float | None = Field(default=None, description="cruise speed, m/s (default: v_max)")
    hold_s: float = Field(default=6.0, ge=0, le=600, description="button held, s")
    method: ShaperName | None = Field(default=None, description="default: the profile's")
    dt: float = Field(default=0.01, ge=0.001, le=1.0, description="sample step, s")
    payload_id: int = Field(default=0, ge=0, le=MAX_PAYLOAD_ID)
    axis: AxisName = Field(default="trolley", description="the axis that moves (its plane)")


class PlanError(ValueError):
    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class PlannedPress:
    method: str
    v_max: float
    plan: Plan


def payload_of(profile: Profile, payload_id: int, axis: AxisName = "trolley") -> Payload:
    """The payload as ``axis`` swings it; PlanError naming the axis or the payload."""
    try:
        payload = profile.payload(payload_id, axis)
    except ValueError as error:
        raise PlanError("axis", str(error)) from None
    if payload is None:
        known = ", ".join(str(i) for i in profile.payload_ids)
        raise PlanError("payload_id", f"no payload {payload_id} in the profile (known: {known})")
    return payload


def shaper_for(payload: Payload, method: str, robust_spec: RobustSpec) -> Shaper:
    """The shaper ``method`` for ``payload``, refusing a table that no longer fits it."""
    key = TABLE_OF_METHOD.get(method)
    problem = None if key is None else table_problem(payload, key, robust_spec)
    if problem is not None:
        raise PlanError("method", f"{payload.location}{key}: {problem}; {SOLVE_HINT}")
    try:
        return make_shaper(method, payload.crane, **payload.tables)
    except ValueError as error:
        raise PlanError("method", str(error)) from None


def plan_press(profile: Profile, request: PlanRequest, max_rows: int | None = None) -> PlannedPress:
    payload = payload_of(profile, request.payload_id, request.axis)
    shaping = profile.axis(request.axis).shaping
    crane = payload.crane
    try:
        crane.check_rope_length(request.l1)
    except ValueError as error:
        raise PlanError("l1", str(error)) from None
    v_max = crane.v_max if request.v_max is None else request.v_max
    if not 0 < v_max <= crane.v_max:
        raise PlanError("v_max", f"v_max {v_max} must lie in (0, {crane.v_max}] m/s")
    method = request.method or shaping.method
    shaper = shaper_for(payload, method, shaping.robust)
    try:
        duration = request.hold_s + 2 * shaper.transition(request.l1).duration
    except ValueError as error:  # outside the table's range
        raise PlanError("l1", f"method {method}: {error}") from None
    if max_rows is not None and duration / request.dt > max_rows:
        raise PlanError("dt", f"more than {max_rows} rows: use a larger dt")
    plan = press_hold_release(shaper, request.l1, v_max, request.hold_s, request.dt)
    return PlannedPress(method=method, v_max=v_max, plan=plan)
