"""What every route needs, kept on ``app.state.api``: one per app, so tests can run several."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from fastapi import Depends, Request

from gateway.api.actions import Actions
from gateway.api.auth import Identity
from gateway.api.login_limit import LoginLimit
from gateway.api.profile_writer import ProfileWriter
from gateway.api.sessions import SessionStore
from gateway.api.stream import TelemetryStreams
from gateway.events import EventLog
from gateway.jobs.solve_jobs import ErlJobRunner
from gateway.logs import rate_limit
from gateway.service import GatewayService
from gateway.state_events import StateEvents
from gateway.tokens import TokenStore

# Warnings about single requests (refusals): a client can repeat a request in a loop, so
# they are rate-limited, and the counts still held back are told when the app shuts down.
request_log = logging.getLogger("gateway.api")
request_log_limit = rate_limit(request_log)


@dataclass
class ApiContext:
    service: GatewayService
    tokens: TokenStore
    profiles_dir: Path
    streams: TelemetryStreams
    jobs: ErlJobRunner
    writer: ProfileWriter
    events: EventLog
    state_events: StateEvents
    actions: Actions
    job_owners: dict[str, Identity]  # who started each ERL job (its apply is theirs)
    sessions: SessionStore  # the dashboard's logins (gateway.api.sessions)
    login_limit: LoginLimit


async def get_api(request: Request) -> ApiContext:
    """Async so that FastAPI calls it on the event loop: a plain ``def`` dependency is run
    in a worker thread, a hand-over there and back that cost a request up to a few ms."""
    api: ApiContext = request.app.state.api
    return api


Api = Annotated[ApiContext, Depends(get_api)]
