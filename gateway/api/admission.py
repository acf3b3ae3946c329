"""Which requests reach the app when the API is full: stop and liveness always, others bounded.

A flood of other connections, even from the same host, must not be able to make the
operator's stop or the orchestrator's health check answer 503: the stop is the last thing
that may go, and a failed health check restarts a gateway that may be holding a latched
fault. Both are cheap and answer at once, so serving a few of them past the limit costs
the event loop next to nothing. ``RESERVED_SLOTS`` bounds how many run at once past it.
That they are not slowed either is the stop door's job (``gateway.api.stop_door``, a
listener with an event loop of its own); this is the main port's way.

When the API is saturated (more requests come than its event loop can serve) every
request waits in the same queue, stop included: 200 GET/s offered on a loaded host made
stop's median 109 ms. So ordinary requests are admitted only while fewer than
``MAX_IN_FLIGHT`` of them are in the app; past that they get 503 with Retry-After before
the app is called, which costs the loop a parse and a fixed answer, and stop waits behind
at most that many. A request is in flight from its head to its response's head: a
telemetry stream (answered at once, then open for hours) holds no place while it streams,
and its own bound (``gateway.api.stream``) stays the app's.

Why 8: a browser loading the dashboard asks for at most 6 files at once and the dashboard
polls its state every 0.5 s, so on a quiet host 8 refuses neither (bench/api_siege.py: 0
of 20 polls refused with the probe alone, 1 of 120 under the siege and 200 GET/s); fewer
would refuse a page load. A read costs the loop a few ms here (the state poll's median
9 ms with the probe alone on the shared host, 1 ms for a bare asyncio responder), so 8
ahead of stop cost it some tens of ms of its 100; more would let it wait longer. On the
shared host the bench could not tell 8 from 64 apart: its noise was larger
(docs/benchmarks.md).
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Mapping
from typing import Any

from gateway.api.auth import API_PREFIX
from gateway.api.crane_paths import routed_path

RESERVED = frozenset({("POST", f"{API_PREFIX}/stop"), ("GET", f"{API_PREFIX}/health")})
RESERVED_SLOTS = 8
MAX_IN_FLIGHT = 8
RETRY_AFTER_S = 1
BUSY = b"Busy: too many requests in flight"

Send = Callable[[dict[str, Any]], Awaitable[None]]


def reserved(scope: Mapping[str, Any]) -> bool:
    """An HTTP request for stop or liveness (path as routed, without a trailing slash),
    a site's crane's (``/api/v1/cranes/{name}/stop``) as much as a one-crane gateway's."""
    path = scope.get("path")
    return (scope.get("method"), routed_path(path) if isinstance(path, str) else path) in RESERVED


class Ticket:
    """One ordinary request's place in flight, given back once (its response head, or its end)."""

    def __init__(self, owner: InFlight) -> None:
        self._owner = owner
        self._held = True

    def release(self) -> None:
        if self._held:
            self._held = False
            self._owner.count -= 1

    def watching(self, send: Send) -> Send:
        """``send`` that gives the place back as the response starts: a telemetry stream
        (answered at once, then open for hours) is in flight only until its head."""

        async def sending(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                self.release()
            await send(message)

        return sending


class InFlight:
    """Ordinary requests of one server inside the app, not yet answered: at most
    ``MAX_IN_FLIGHT`` (read at each request, so that a test or a bench can set it)."""

    def __init__(self) -> None:
        self.count = 0

    def admit(self) -> Ticket | None:
        if self.count >= MAX_IN_FLIGHT:
            return None
        self.count += 1
        return Ticket(self)


async def busy(send: Send) -> None:
    """503 with Retry-After, the connection kept (a poller asks again on it, no new accept)."""
    await send(
        {
            "type": "http.response.start",
            "status": 503,
            "headers": [
                (b"content-type", b"text/plain; charset=utf-8"),
                (b"content-length", str(len(BUSY)).encode()),
                (b"retry-after", str(RETRY_AFTER_S).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": BUSY, "more_body": False})
