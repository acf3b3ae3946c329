"""The site's own routes: ``GET /api/v1/cranes`` and the site page that shows it.

The list is what a shift lead or a fleet dashboard wants of every crane at a glance: its
state, its latched fault, the causes present now and whether it is ready, read from each
crane's newest cycle record (shared memory: no cycle waits for it), with the links to
the crane's own API and page. Open to every reader, as ``/state`` is.
"""

from __future__ import annotations

from collections.abc import Mapping

from fastapi import FastAPI, HTTPException, status
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field

from gateway.api.crane_paths import PAGE_PREFIX, SITE_CRANES
from gateway.api.dashboard.routes import STATIC, serve_file
from gateway.control.present_causes import PresentCause
from gateway.health import cycle_alive, readiness
from gateway.plc.signal_names import AxisName
from gateway.service import GatewayService

SITE_FILES = ("site.js", "site.css")


class SiteCrane(BaseModel):
    name: str = Field(description="the crane's name on the site (its URL segment)")
    profile: str = Field(description="its profile's name")
    axes: list[AxisName]
    state: str = Field(description="the gateway state's name: READY, MOVING, FAULT, ...")
    fault: int = Field(description="the latched fault code (0: none)")
    fault_text: str
    present: tuple[PresentCause, ...] = Field(description="latching causes present now")
    moving: bool = Field(description="an axis has a direction in the newest cycle")
    cycle_alive: bool
    link: str = Field(description="the PLC link's state")
    ready: bool
    reasons: list[str] = Field(description="why it is not ready, in order; empty when ready")
    api: str = Field(description="its API: GET {api}/state, POST {api}/stop, ...")
    page: str = Field(description="its dashboard")


def site_crane(name: str, service: GatewayService) -> SiteCrane:
    snapshot = service.snapshot()
    status_ = snapshot.supervisor
    verdict = readiness(snapshot)
    return SiteCrane(
        name=name,
        profile=snapshot.profile,
        axes=snapshot.axes,
        state=status_.state.name,
        fault=int(status_.fault),
        fault_text=status_.fault_text,
        present=status_.present,
        moving=status_.direction != 0 or any(a.direction for a in status_.axes.values()),
        cycle_alive=cycle_alive(snapshot),
        link=snapshot.link.state,
        ready=verdict.ready,
        reasons=verdict.reasons,
        api=f"{SITE_CRANES}/{name}",
        page=f"{PAGE_PREFIX}/{name}/",
    )


def create_site_index(services: Mapping[str, GatewayService]) -> FastAPI:
    """The site's routes over ``services`` (by crane name, in the site file's order)."""
    app = FastAPI(title="crane-gateway site", docs_url=None, redoc_url=None, openapi_url=None)

    @app.get(SITE_CRANES, response_model=list[SiteCrane])
    async def cranes() -> list[SiteCrane]:
        return [site_crane(name, service) for name, service in services.items()]

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return serve_file(STATIC / "site.html")

    @app.get("/site/{name}", include_in_schema=False)
    async def asset(name: str) -> FileResponse:
        if name not in SITE_FILES:
            raise HTTPException(status.HTTP_404_NOT_FOUND, "no such site file")
        return serve_file(STATIC / name)

    return app
