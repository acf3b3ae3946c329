"""GET io: every mapped input and output of the running gateway, live (``gateway.io_view``).

Read-only and open like ``state``: it shows what the cycle last read and wrote, from
shared memory, and can force nothing.
"""

from __future__ import annotations

from fastapi import APIRouter

from gateway.api.context import Api
from gateway.io_view import IoView, io_view

router = APIRouter(tags=["status"])


@router.get("/io", response_model=IoView)
async def io(api: Api) -> IoView:
    """Inputs and outputs as the PLC map names them (signal, table, address, type, unit),
    each with its raw wire value and its value in units, its quality (good, implausible
    with why, stale while the link is down) and how long ago it last changed; per axis by
    each row's ``axis``. Polled by the dashboard's I/O page."""
    service = api.service
    values, changes, now = service.io_values()
    return io_view(service.io_tags, values, changes, now, service.snapshot())
