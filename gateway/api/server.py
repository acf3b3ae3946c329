"""Serving the app with uvicorn, programmatically, on a socket bound before anything starts.

Binding first means a port that is taken fails at once, before the control cycle touches
the PLC, and port 0 works (the bound port is known before serving). uvicorn waits for open
responses when it shuts down, and a telemetry stream never ends by itself, so every way
of asking uvicorn to exit (a signal, ``request_exit``) ends the streams first; ``GRACE_S``
bounds the rest.

uvicorn's own limits, the layer below ``guard.RequestGuard`` (which bounds bodies):

- ``http=GuardedH11Protocol``: uvicorn's h11 protocol (the one whose head limit is set
  here; with "auto", installing httptools would silently switch to a parser that ignores
  it) with read deadlines, a bound on heads in progress, stop and liveness served past
  the limit and TCP_NODELAY (``gateway.api.http_protocol`` says why each).
- ``MAX_HEAD_BYTES``: h11 buffers at most this much of a request head that is not yet
  complete, and refuses it (400) past that, before the app is called. A bearer token and
  a browser's headers with a few cookies come to 2-4 KiB; 16 KiB leaves room and bounds
  what a slow or endless head can make uvicorn hold per connection.
- ``MAX_CONNECTIONS`` (``limit_concurrency``): past this many open connections (heads in
  progress not counted: they have a bound of their own) or running requests a request gets
  503 at once, without calling the app, unless it is a stop or a health check
  (``gateway.api.admission``). 8 telemetry streams, a few dashboard tabs (a browser opens
  up to 6 connections each), Prometheus and a supervisory poller fit well under 64, and 64
  bounds both the memory of requests in flight (a head of at most 16 KiB, a body of at
  most 64 KiB in the guard and about as much buffered by uvicorn before it pauses reading)
  and how much work the event loop takes on at once beside the control cycle.
- ``KEEP_ALIVE_S``: an idle connection (a new one that has sent nothing, or one between
  requests) is closed after this long. Longer than the dashboard's 0.5 s state poll, so
  its connection is reused, and short because an idle connection counts against
  ``MAX_CONNECTIONS``.

Why uvicorn with that protocol, measured against the others on this host (docs/
benchmarks.md): hypercorn 0.18 and granian 2.8 bound no connections by default, neither
can serve some paths past a limit, and granian still held 100 half-open heads after
10 s.

Why both a reserved way on this listener and a second listener for stop (the stop door,
``gateway.api.stop_door``): the reserved way keeps stop and health from being *refused*
by a flood (past the connection limit and the bound on requests in flight), but on one
event loop they still *wait* behind everything the flood makes that loop do: with 100
half-open connections and 200 GET/s, every stop was answered 202 but only 97.1 % within
100 ms (p50 23 ms, p99 186 ms, max 324 ms) on an idle host. The door serves only stop
and health from an event loop of its own, so a flood of this port never queues in front
of them (docs/benchmarks.md has both side by side). A second port is no barrier to a
flood aimed at it, so this port keeps its reserved way (the stop button of a client that
knows only the API's URL, and defence in depth) and the door listens on loopback unless
told otherwise.

uvicorn logs a warning per refused request (an invalid one, one past the limit); its
logger is rate-limited like the API's own (``gateway.logs``).
"""

from __future__ import annotations

import asyncio
import logging
import socket
from collections.abc import Callable
from types import FrameType
from typing import TYPE_CHECKING

import uvicorn
from fastapi import FastAPI

from gateway.api.context import ApiContext
from gateway.api.http_protocol import GuardedH11Protocol, GuardedState
from gateway.api.site_app import SiteApp
from gateway.logs import rate_limit

if TYPE_CHECKING:
    from gateway.api.stop_door import StopDoor

GRACE_S = 5  # int: uvicorn annotates it so
MAX_HEAD_BYTES = 16 * 1024
MAX_CONNECTIONS = 64
KEEP_ALIVE_S = 5


def bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    return socket.create_server((host, port), family=family)


class GuardedServer(uvicorn.Server):
    """uvicorn's server with the state ``GuardedH11Protocol`` counts in; ``on_exit`` is told
    when a signal asks it to exit, ``on_started`` once it listens (its lifespan run)."""

    def __init__(
        self,
        config: uvicorn.Config,
        on_exit: Callable[[], None] | None = None,
        on_started: Callable[[], None] | None = None,
    ) -> None:
        super().__init__(config)
        self.server_state = GuardedState()  # its connections' requests in flight
        self._on_exit = on_exit
        self._on_started = on_started

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        if self._on_started is not None and not self.should_exit:
            self._on_started()

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        if self._on_exit is not None:
            self._on_exit()
        super().handle_exit(sig, frame)


def _streams_of(app: FastAPI) -> Callable[[], None]:
    api: ApiContext = app.state.api
    return api.streams.close


class ApiServer:
    """One uvicorn server for one app; ``serve`` runs until ``request_exit`` or a signal.

    With a ``door`` (``gateway.api.stop_door``, given here or set before ``serve``), the
    door serves from once this server listens until after it has shut down: stop is the
    last thing to go."""

    def __init__(
        self, app: FastAPI | SiteApp, host: str, port: int, door: StopDoor | None = None
    ) -> None:
        """``app``: one crane's, or a site's (its cranes' apps behind one dispatcher)."""
        self._close_streams = app.close_streams if isinstance(app, SiteApp) else _streams_of(app)
        self.door = door
        self.socket = bind(host, port)
        self.host = host
        self.port: int = self.socket.getsockname()[1]
        config = uvicorn.Config(
            app,
            http=GuardedH11Protocol,
            h11_max_incomplete_event_size=MAX_HEAD_BYTES,
            limit_concurrency=MAX_CONNECTIONS,
            timeout_keep_alive=KEEP_ALIVE_S,
            log_level="warning",
            log_config=None,  # its loggers go through the gateway's handler (gateway.logs)
            access_log=False,  # 50 Hz pollers would flood it, and logging costs the GIL
            timeout_graceful_shutdown=GRACE_S,
        )
        self.server = GuardedServer(config, self._close_streams, self._start_door)
        self._log_limit = rate_limit(logging.getLogger("uvicorn.error"))

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    def _start_door(self) -> None:
        if self.door is not None:
            self.door.start()

    def request_exit(self) -> None:
        """Begin a graceful shutdown (safe in a signal handler: it only sets flags)."""
        self._close_streams()
        self.server.should_exit = True

    async def serve(self) -> None:
        try:
            await self.server.serve(sockets=[self.socket])
        finally:
            self.socket.close()
            if self.door is not None:
                await asyncio.to_thread(self.door.stop)
            self._log_limit.flush()

    def close(self) -> None:
        """Release the sockets of a server that never served."""
        self.socket.close()
        if self.door is not None:
            self.door.stop()
