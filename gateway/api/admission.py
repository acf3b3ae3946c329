"""Which requests are still served past the connection limit: the stop button and liveness.

A flood of other connections, even from the same host, must not be able to make the
operator's stop or the orchestrator's health check answer 503: the stop is the last thing
that may go, and a failed health check restarts a gateway that may be holding a latched
fault. Both are cheap and answer at once, so serving a few of them past the limit costs
the event loop next to nothing. ``RESERVED_SLOTS`` bounds how many run at once past it.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Mapping
from typing import Any

from gateway.api.auth import API_PREFIX

RESERVED = frozenset({("POST", f"{API_PREFIX}/stop"), ("GET", f"{API_PREFIX}/health")})
RESERVED_SLOTS = 8
MAX_IN_FLIGHT = 8
RETRY_AFTER_S = 1
BUSY = b"Busy: too many requests in flight"

Send = Callable[[dict[str, Any]], Awaitable[None]]


def reserved(scope: Mapping[str, Any]) -> bool:
    """An HTTP request for stop or liveness (path as routed, without a trailing slash)."""
    return (scope.get("method"), scope.get("path")) in RESERVED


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
