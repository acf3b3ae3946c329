"""The stop door: a second listener, on an event loop and a thread of its own, that serves
only ``POST /api/v1/stop`` and ``GET /api/v1/health``.

Why, measured (docs/benchmarks.md): the main listener's reserved way
(``gateway.api.admission``) keeps stop from being refused under a flood, but not from
waiting. One event loop serves its callbacks in the order they come, so stop's read,
parse and answer queued behind every accept, read and 503 the flood made it do: with 100
half-open connections and 200 GET/s every stop was answered 202, but only 97.1 % within
100 ms (p99 186 ms, max 324 ms) on an idle host. A loop of its own has no such queue: a
flood on the main port fills the main loop, never this one. Both loops run in one
interpreter, and CPython hands the GIL to a thread that waits for it within the switch
interval however busy the other thread is. The door's thread gives the GIL up at every
system call (an accept, a read, each of the two writes of an answer, an audit line), and
while the main thread is busy each time costs it up to one switch interval to get the
GIL back: at Python's 5 ms, several such waits per request. So while the door serves, the
process's switch interval is ``SWITCH_INTERVAL_S``: under 100 half-open connections and
200 GET/s on the main port (bench/api_siege.py, two runs each, alternated, load average
4-7 on the shared 2-core host), stop through the door was within 100 ms 55 % and 88 %
of the time at 5 ms (p50 93 and 36 ms), 98 % and 96 % at 1 ms (p50 31 and 31 ms). A
thread that does not wait for the GIL is not switched more often, so the main loop pays
for it only when another thread asks.

What it shares with the main listener:

- the same app, so the same routes, the same auth (``gateway.api.auth``: a bearer token;
  a dashboard session too, but only from the door's own origin, and it serves no page),
  the same audit lines and the same answers; wrapped so that
  nothing else reaches it (``DoorApp``: 404 at once, the app not called). It runs no
  lifespan: the main server's runs the app's (the state-event watcher, the streams), and
  has built the app's middleware stack before the door starts, so the two threads never
  both build it;
- the same protocol and bounds (``GuardedH11Protocol``: head and body deadlines, the
  bound on heads in progress, TCP_NODELAY), with a state of its own: its connections and
  its counts are the door's;
- the objects behind the two routes, each safe from two threads: the audit log (its
  appends under a lock, ``gateway.audit``), the event log (a lock, ``gateway.events``),
  the command pipe to the cycle (``CycleHost.send``, under its send lock), the snapshot
  (the record feed under its lock; the rest single reads, the restart fields kept as
  one tuple assigned at once, ``GatewayService.restart_fields``), the token store and the
  session store (a lock each, for a re-read of the token file and for expiry), the log
  rate limiters (a lock each). Each audit request is the current one of its own task
  (a context variable), whichever loop runs it.

It is no barrier to a flood aimed at the door itself: that gets the door's bounds, which
are the main port's. Hence loopback by default, where a supervisory client, a container's
health check and a local operator panel reach it and a neighbour on the plant network
does not (``gateway.settings``: ``--stop-api``).
"""

from __future__ import annotations

import asyncio
import logging
import sys
import threading

import uvicorn
from starlette.types import ASGIApp, Receive, Scope, Send

from gateway.api import admission
from gateway.api.http_protocol import GuardedH11Protocol
from gateway.api.server import KEEP_ALIVE_S, MAX_HEAD_BYTES, GuardedServer, bind

# A container's health check, a supervisory client, an operator panel or two: 16 open
# connections leave room for each (stop and health are served past it anyway, on a
# connection closed after the answer, up to admission.RESERVED_SLOTS of them).
MAX_CONNECTIONS = 16
GRACE_S = 1  # int: uvicorn annotates it so; its requests answer at once
JOIN_TIMEOUT_S = 5.0
SWITCH_INTERVAL_S = 0.001
NOT_HERE = b'{"detail":"this listener serves only POST /api/v1/stop and GET /api/v1/health"}'
log = logging.getLogger(__name__)


class DoorApp:
    """``app`` for stop and health; anything else 404 without calling it."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and admission.reserved(scope):
            await self.app(scope, receive, send)
            return
        if scope["type"] != "http":
            return  # no lifespan (off) and no websockets (none) here
        await send(
            {
                "type": "http.response.start",
                "status": 404,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(NOT_HERE)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": NOT_HERE, "more_body": False})


class StopDoor:
    """The door's socket, bound at once (a taken port fails before anything starts), and
    its uvicorn server, served on a thread of its own from ``start`` until ``stop``."""

    def __init__(self, app: ASGIApp, host: str, port: int) -> None:
        self.socket = bind(host, port)
        self.host = host
        self.port: int = self.socket.getsockname()[1]
        config = uvicorn.Config(
            DoorApp(app),
            http=GuardedH11Protocol,
            ws="none",
            lifespan="off",
            h11_max_incomplete_event_size=MAX_HEAD_BYTES,
            limit_concurrency=MAX_CONNECTIONS,
            timeout_keep_alive=KEEP_ALIVE_S,
            log_level="warning",
            log_config=None,
            access_log=False,
            timeout_graceful_shutdown=GRACE_S,
        )
        self.server = GuardedServer(config)
        self._thread: threading.Thread | None = None
        self._switch_interval_before: float | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    def start(self) -> None:
        """Serve from a thread of its own (with an event loop of its own); returns at once."""
        if self._thread is None:
            self._switch_interval_before = sys.getswitchinterval()
            sys.setswitchinterval(min(SWITCH_INTERVAL_S, self._switch_interval_before))
            self._thread = threading.Thread(target=self._run, name="stop-door", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        try:
            asyncio.run(self.server.serve(sockets=[self.socket]))
        except Exception:
            log.exception("the stop door on %s stopped; the main API still serves stop", self.url)
        finally:
            self.socket.close()

    def stop(self) -> None:
        """End the door (the flag its loop polls) and wait for its thread; safe to repeat."""
        self.server.should_exit = True
        if self._thread is not None:
            self._thread.join(JOIN_TIMEOUT_S)
        if self._switch_interval_before is not None:
            sys.setswitchinterval(self._switch_interval_before)
            self._switch_interval_before = None
        self.socket.close()
