"""GET plan: the offline velocity plan of one press, as `crane-gateway plan` prints it.

The same use case as the CLI (``gateway.planning.plan_press``): same defaults, same checks,
the same one-line errors as 422 naming the query parameter. Computed for the running
profile in a worker thread (a sync handler): numpy work, a few milliseconds, bounded by
``MAX_ROWS``.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Query

from gateway.api.context import Api
from gateway.api.errors import invalid
from gateway.api.models import PlanResponse
from gateway.planning.plan_press import PlanError, PlanRequest, plan_press
from gateway.plc.signal_names import AxisName
from gateway.shaping.registry import ShaperName

router = APIRouter(tags=["erl"])
MAX_ROWS = 20_000  # serialising holds the GIL, which the control thread shares
QUERY_NAME = {"hold_s": "hold"}


@router.get("/plan", response_model=PlanResponse)
def plan(
    api: Api,
    l1: Annotated[float, Query(description="hoist rope length, m")],
    hold: Annotated[float, Query(ge=0, le=600, description="button held, s")] = 6.0,
    method: Annotated[ShaperName | None, Query(description="default: the profile's")] = None,
    dt: Annotated[float, Query(ge=0.001, le=1.0, description="sample step, s")] = 0.01,
    payload: Annotated[int, Query(ge=0, le=15, description="payload id")] = 0,
    axis: Annotated[AxisName, Query(description="the axis that moves")] = "trolley",
) -> PlanResponse:
    request = PlanRequest(l1=l1, hold_s=hold, method=method, dt=dt, payload_id=payload, axis=axis)
    try:
        press = plan_press(api.service.profile, request, max_rows=MAX_ROWS)
    except PlanError as error:
        name = QUERY_NAME.get(error.field, error.field.removesuffix("_id"))
        raise invalid(("query", name), str(error), getattr(request, error.field)) from None
    return PlanResponse(
        method=press.method,
        axis=axis,
        payload_id=payload,
        l1=l1,
        v_max=press.v_max,
        hold_s=hold,
        dt=dt,
        t=np.round(press.plan.t, 9).tolist(),
        v=press.plan.v.tolist(),
    )
