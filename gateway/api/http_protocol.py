"""uvicorn's h11 protocol with the bounds a hostile neighbour needs: read deadlines, a bound
on heads in progress, a reserved way for stop and liveness, and TCP_NODELAY.

Why each, in uvicorn's h11 protocol as it is:

- Its keep-alive timer is armed only after a response and cancelled by any byte, so a
  connection that sends half a head (or one byte after a response) and then nothing is
  held for ever. Here a connection must send its first byte within uvicorn's
  ``timeout_keep_alive``, a head must be complete within ``HEAD_TIMEOUT_S`` of its first
  byte and a body within ``BODY_TIMEOUT_S`` of the head's end: deadlines, not idle timers,
  so a byte now and then does not extend them. Past a head deadline the client gets 408.
  A real client's head is one segment and its body (at most 64 KiB, the guard's limit)
  takes 5 s only below about 100 kbit/s.
- Every open connection counts against ``limit_concurrency``, so 64 half-open ones made
  every request 503, stop and liveness included. Here heads in progress (part of a head
  received, not yet a whole one) do not count against the limit, and past
  ``MAX_PENDING_HEADS`` of them a new one closes the oldest, if that one has been in
  progress for ``EVICT_AFTER_S`` and the kernel holds none of its bytes unread (a head a
  busy server has not read yet). A real client's head comes whole in one read, so it is
  never the one closed; the age keeps an attacker who reconnects at once from turning
  100 held connections into a flood of accepts and closes (at most ``MAX_PENDING_HEADS``
  closed per ``EVICT_AFTER_S``; the head deadline closes the rest). A connection that
  sends nothing is left to the first-byte deadline, so a burst of real clients that a
  busy event loop accepts before they could write is not cut short.
- Past the limit uvicorn answers 503 before the app, whatever the request. Here the limit
  is applied by path (``gateway.api.admission``): stop and liveness are still served past
  it, up to ``admission.RESERVED_SLOTS`` of them at once, on a connection closed after
  its answer.
- A saturated event loop serves requests in the order they come, so stop waited behind
  every read in flight. Here any other request is admitted only while fewer than
  ``admission.MAX_IN_FLIGHT`` ordinary requests are inside the app, and gets 503 with
  Retry-After at once past it, before the app is called; stop and liveness are never
  counted nor refused by this bound (``admission`` says why the number).
- asyncio sets TCP_NODELAY only on sockets created with ``proto=IPPROTO_TCP``; a socket
  bound with ``socket.create_server`` has proto 0 and so do the connections it accepts.
  uvicorn writes a response's head and body in two sends, and Nagle's algorithm held the
  second until the client's delayed ACK: 40-50 ms for every request after the first on a
  kept-alive connection. Set here on each accepted connection, whatever bound it.
"""

from __future__ import annotations

import asyncio
import fcntl
import socket
import struct
import termios
import time
from typing import Any

from uvicorn.config import Config
from uvicorn.protocols.http.flow_control import service_unavailable
from uvicorn.protocols.http.h11_impl import H11Protocol, RequestResponseCycle
from uvicorn.server import ServerState

from gateway.api import admission

HEAD_TIMEOUT_S = 2.0
BODY_TIMEOUT_S = 5.0
MAX_PENDING_HEADS = 32
EVICT_AFTER_S = 0.5
REQUEST_TIMEOUT = b"HTTP/1.1 408 Request Timeout\r\ncontent-length: 0\r\nconnection: close\r\n\r\n"


class GuardedState(ServerState):
    """uvicorn's state shared by a server's connections, with its ordinary requests in flight."""

    def __init__(self) -> None:
        super().__init__()
        self.in_flight = admission.InFlight()


class GuardedH11Protocol(H11Protocol):
    """One HTTP/1.1 connection; see the module docstring for what it adds and why."""

    def __init__(
        self,
        config: Config,
        server_state: ServerState,
        app_state: dict[str, Any],
        _loop: asyncio.AbstractEventLoop | None = None,
    ) -> None:
        super().__init__(config, server_state, app_state, _loop)
        # The limit is applied here, by path; uvicorn's own check would refuse everything.
        self.max_connections = self.limit_concurrency
        self.limit_concurrency = None
        self.inner_app = self.app
        self.app = self._admit
        self.waiting_since = time.monotonic()
        self.head_started = False  # bytes of a head received, not yet a whole head
        self.head_timer: asyncio.TimerHandle | None = None
        self.body_timer: asyncio.TimerHandle | None = None
        self.in_flight = server_state.in_flight if isinstance(server_state, GuardedState) else None

    @property
    def waiting_for_head(self) -> bool:
        """No request in progress, and part of the next head received."""
        return self.cycle_done and self.head_started

    @property
    def cycle_done(self) -> bool:
        return self.cycle is None or self.cycle.response_complete

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        sock = transport.get_extra_info("socket")
        if sock is not None and sock.family in (socket.AF_INET, socket.AF_INET6):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        # uvicorn's keep-alive timer doubles as the deadline for a first byte.
        self.timeout_keep_alive_task = self.loop.call_later(
            self.timeout_keep_alive, self.timeout_keep_alive_handler
        )

    def data_received(self, data: bytes) -> None:
        starts_head = self.cycle_done and self.head_timer is None
        if starts_head:
            self.head_started = True
            self.waiting_since = time.monotonic()
            self.head_timer = self.loop.call_later(HEAD_TIMEOUT_S, self._head_too_slow)
        cycle = self.cycle
        super().data_received(data)
        self._after_events(cycle)
        if starts_head and self.waiting_for_head:
            self._evict()

    def on_response_complete(self) -> None:
        self.head_started = False
        self.waiting_since = time.monotonic()
        cycle = self.cycle
        super().on_response_complete()
        self._after_events(cycle)

    def connection_lost(self, exc: Exception | None) -> None:
        super().connection_lost(exc)
        self._cancel_timers()

    def _after_events(self, before: RequestResponseCycle | None) -> None:
        """A head completed (a new request cycle): its deadline ends, the body's begins."""
        if self.cycle is not before and self.cycle is not None:
            if self.head_timer is not None:
                self.head_timer.cancel()
                self.head_timer = None
            self.head_started = False
            if self.cycle.more_body and self.body_timer is None:
                self.body_timer = self.loop.call_later(BODY_TIMEOUT_S, self._body_too_slow)
        if self.body_timer is not None and self.cycle is not None and not self.cycle.more_body:
            self.body_timer.cancel()
            self.body_timer = None

    def _head_too_slow(self) -> None:
        self.head_timer = None
        if not self.transport.is_closing():
            self.logger.warning("Request head not complete within %s s: closed.", HEAD_TIMEOUT_S)
            self.transport.write(REQUEST_TIMEOUT)
            self.transport.close()

    def _body_too_slow(self) -> None:
        self.body_timer = None
        if not self.transport.is_closing():
            self.logger.warning("Request body not complete within %s s: closed.", BODY_TIMEOUT_S)
            if self.cycle is not None and not self.cycle.response_started:
                self.transport.write(REQUEST_TIMEOUT)
            self.transport.close()

    def _cancel_timers(self) -> None:
        for timer in (self.head_timer, self.body_timer):
            if timer is not None:
                timer.cancel()
        self.head_timer = self.body_timer = None

    def _heads_in_progress(self) -> list[GuardedH11Protocol]:
        return [
            c
            for c in self.connections
            if isinstance(c, GuardedH11Protocol)
            and c.waiting_for_head
            and not c.transport.is_closing()
        ]

    def _evict(self) -> None:
        """Past ``MAX_PENDING_HEADS`` heads in progress, close the oldest old enough."""
        waiting = self._heads_in_progress()
        if len(waiting) <= MAX_PENDING_HEADS:
            return
        old_enough = time.monotonic() - EVICT_AFTER_S
        evictable = [c for c in waiting if c.waiting_since <= old_enough and not _unread(c)]
        if evictable:
            victim = min(evictable, key=lambda c: c.waiting_since)
            victim.logger.warning("Too many heads in progress: the oldest closed.")
            victim.transport.close()

    async def _admit(self, scope: Any, receive: Any, send: Any) -> None:
        """Stop and liveness always (past the connection limit on a connection closed after
        the answer); any other request only within the connection limit and the bound on
        requests in flight, else 503 at once, without calling the app."""
        limit = self.max_connections
        if limit is None:  # no limits configured: the app's own bounds only
            await self.inner_app(scope, receive, send)
            return
        if admission.reserved(scope):
            if len(self.tasks) > limit + admission.RESERVED_SLOTS:
                self.logger.warning("Exceeded concurrency limit.")
                await service_unavailable(scope, receive, send)
                return
            if self._held() > limit or len(self.tasks) > limit:
                self.cycle.keep_alive = False
            await self.inner_app(scope, receive, send)
            return
        if self._held() > limit or len(self.tasks) > limit:
            self.logger.warning("Exceeded concurrency limit.")
            await service_unavailable(scope, receive, send)
            return
        if self.in_flight is None:
            await self.inner_app(scope, receive, send)
            return
        ticket = self.in_flight.admit()
        if ticket is None:
            self.logger.warning("Too many requests in flight.")
            await admission.busy(send)
            return
        try:
            await self.inner_app(scope, receive, ticket.watching(send))
        finally:
            ticket.release()

    def _held(self) -> int:
        """Open connections, heads in progress not counted (they have a bound of their own)."""
        return len(self.connections) - len(self._heads_in_progress())


def _unread(connection: GuardedH11Protocol) -> int:
    """Bytes the client sent that the kernel holds and the event loop has not read yet."""
    sock = connection.transport.get_extra_info("socket")
    if sock is None:
        return 0
    try:
        answer = fcntl.ioctl(sock.fileno(), termios.FIONREAD, b"\0\0\0\0")
    except OSError:
        return 0
    count: int = struct.unpack("i", answer)[0]
    return count
