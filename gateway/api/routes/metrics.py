"""GET /metrics: the service's Prometheus registry in the text exposition format (no auth)."""

from __future__ import annotations

from fastapi import APIRouter, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from gateway.api.context import Api

router = APIRouter(tags=["status"])


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "Prometheus text"}},
)
async def metrics(api: Api) -> Response:
    """Cycle lateness and work histograms, late cycles, link errors, state, setpoint (the
    trolley's, and per axis with an ``axis`` label)."""
    return Response(generate_latest(api.service.metrics.registry), media_type=CONTENT_TYPE_LATEST)
