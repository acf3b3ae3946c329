"""The FastAPI application of one crane: ``create_app(service, token, profiles_dir, ...)``.

A site of several cranes builds one per crane with ``create_crane_app``, all sharing the
site's tokens, logins and audit log (``gateway.api.access``), behind one dispatcher
(``gateway.api.site_app``).

The app does not own the service's lifecycle (``crane-gateway run`` starts and stops it);
it owns what it creates itself: the telemetry streams and the ERL solve jobs, both ended
on shutdown. Routes are split by topic under ``gateway/api/routes``; everything that
changes state depends on ``auth.require_token`` (for its OpenAPI schema and the caller's
name), and before any route sees a request, ``guard.RequestGuard`` checks the token, its
role and the body's size, and ``audit_door.AuditDoor``, outside it, audits the request
whoever answers it.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, HTTPException
from fastapi.exceptions import RequestValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from gateway.api import dashboard
from gateway.api.access import SiteAccess
from gateway.api.actions import Actions
from gateway.api.audit_door import AuditDoor
from gateway.api.auth import API_PREFIX, OPERATOR_PATHS
from gateway.api.context import ApiContext, request_log_limit
from gateway.api.docs import docs_router
from gateway.api.errors import body_not_json, validation_failed
from gateway.api.guard import RequestGuard
from gateway.api.profile_writer import ProfileWriter
from gateway.api.routes import (
    commands,
    config,
    erl,
    events,
    io,
    metrics,
    plan,
    profiles,
    restart,
    session,
    status,
    telemetry,
)
from gateway.api.stream import TelemetryStreams
from gateway.audit import DEFAULT_NAME as AUDIT_NAME
from gateway.control.from_profile import payload_from_plc
from gateway.events import EventLog
from gateway.jobs.solve_jobs import ErlJob, ErlJobRunner
from gateway.service import GatewayService
from gateway.state_events import StateEvents
from gateway.tokens import Identity, Role

__all__ = ["API_PREFIX", "create_app", "create_crane_app"]
UNKNOWN = Identity("unknown", Role.ENGINEER)  # a job whose starter was not kept


def create_app(
    service: GatewayService,
    token: str | None,
    profiles_dir: Path,
    users_file: Path | None = None,
    audit_file: Path | None = None,
) -> FastAPI:
    """The REST API of one gateway service.

    ``token``: the single token of an engineer named "admin"; ``users_file``: named tokens
    with roles (``gateway.tokens``), re-read when it changes. Neither = read-only (PUT/POST
    get 403). ``audit_file``: the audit log (``gateway.audit``), by default next to the
    profile.
    """
    audit_path = audit_file or service.profile_path.with_name(AUDIT_NAME)
    return create_crane_app(service, profiles_dir, SiteAccess.open(token, users_file, audit_path))


def create_crane_app(
    service: GatewayService, profiles_dir: Path, access: SiteAccess, crane: str = ""
) -> FastAPI:
    """The REST API of the site's crane ``crane`` ('': a gateway of one crane), with the
    site's ``access``; its audit lines name the crane."""
    audit = access.audit.for_crane(crane) if crane else access.audit
    writer = ProfileWriter(service, audit)

    async def apply_when_passed(job: ErlJob) -> None:
        """A job asked to apply writes its tables at once (a request of its own in the
        audit log, not the solve's); a refusal is the job's error."""
        who = api.job_owners.get(job.id, UNKNOWN)
        target = f"erl/jobs/{job.id}/apply"
        try:
            with audit.request(who, target), api.actions.attempt(who, "config", target):
                change = await writer.update(job.changes())
                job.applied = True
                api.actions.config_changed(who, target, change, status=None)
        except HTTPException as refusal:
            job.error = f"solved but not applied: {refusal.detail}"
        except RequestValidationError as refusal:
            job.error = f"solved but not applied: {refusal.errors()[0]['msg']}"

    event_log = EventLog()
    transport = service.profile.plc.transport if service.profile.plc else "none"
    api = ApiContext(
        service=service,
        tokens=access.tokens,
        profiles_dir=Path(profiles_dir),
        streams=TelemetryStreams(service.telemetry),
        jobs=ErlJobRunner(on_done=apply_when_passed),
        writer=writer,
        events=event_log,
        state_events=StateEvents(event_log, payload_from_plc(service.profile), transport),
        actions=Actions(event_log, audit),
        job_owners={},
        sessions=access.sessions,
        login_limit=access.login_limit,
    )

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        watcher = asyncio.create_task(
            api.state_events.watch(service.snapshot, key=service.event_key)
        )
        yield
        watcher.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watcher
        api.state_events.update(service.snapshot())  # what changed since the last poll
        api.streams.close()
        await api.jobs.close()
        request_log_limit.flush()

    app = FastAPI(
        title="crane-gateway",
        summary="Anti-sway gateway for a bridge crane: state, telemetry, configuration, ERL.",
        version="1",
        docs_url=None,  # served by gateway.api.docs from vendored files (offline)
        redoc_url=None,
        lifespan=lifespan,
        exception_handlers={
            RequestValidationError: validation_failed,
            StarletteHTTPException: body_not_json,
        },
    )
    app.state.api = api
    app.add_middleware(
        RequestGuard,
        tokens=api.tokens,
        sessions=api.sessions,
        prefix=API_PREFIX,
        on_forbidden=lambda who, _method, path, why: api.actions.refused(
            who,
            "command" if path in OPERATOR_PATHS else "config",
            path.removeprefix(f"{API_PREFIX}/"),
            why,
            status=403,
        ),
    )
    app.add_middleware(  # outermost
        AuditDoor, audit=audit, tokens=api.tokens, sessions=api.sessions, prefix=API_PREFIX
    )
    for module in (
        status,
        io,
        telemetry,
        config,
        profiles,
        erl,
        plan,
        commands,
        restart,
        events,
        session,
    ):
        app.include_router(module.router, prefix=API_PREFIX)
    app.include_router(metrics.router)
    app.include_router(dashboard.router)  # `/` and `/dashboard/*`: the operator page
    app.include_router(docs_router(app))  # `/docs`, `/redoc`
    return app
