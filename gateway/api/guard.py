"""Token and size before the body: a pure ASGI middleware in front of the whole app.

FastAPI reads and parses a request's body before it resolves the route's dependencies,
``require_token`` among them. So a 10 MB JSON body from anyone was parsed before it was
refused, holding the GIL that the control thread needs for 434 ms (the PLC's 200 ms
watchdog tripped), and one with the token took 7 s to be answered 422. This guard answers
every state-changing request (``CHANGES`` under the API prefix) from its headers first:

1. the token or the dashboard session, and its role, by ``auth.authorize``: 401 or 403,
   the body left unread (a 403 for a known caller, a role too low or a session's request
   without its CSRF token, is also reported to ``on_forbidden``, for the audit log);
2. a ``Content-Length`` above ``max_body``: 413, the body left unread;
3. then it reads the body itself, counting as it comes, so that one sent without a
   length (chunked) is cut off with 413 as soon as it passes ``max_body``; a body within
   the limit is handed to the app as it was read.

Reading the body here rather than counting inside the app's own reads keeps a refusal
from ever racing a response the app has begun, and costs at most ``max_body`` per request
in flight (uvicorn's ``limit_concurrency`` bounds those). It is pure ASGI because a
``BaseHTTPMiddleware`` would read the body itself before anything could refuse it.

A refusal is answered as an ``HTTPException`` would be (``{"detail": ...}`` as JSON) and
logged as a warning, rate-limited: a client retrying in a loop must not flood the log.
What is left unread, uvicorn discards after the answer without parsing it. Closing the
connection instead would be cheaper, but a client still sending then gets a reset, and
most (httpx among them) lose the answer with it.
"""

from __future__ import annotations

from collections.abc import Callable

from fastapi import HTTPException, status
from starlette.datastructures import Headers
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gateway.api.auth import authorize
from gateway.api.context import request_log
from gateway.api.sessions import SessionStore
from gateway.tokens import Identity, TokenStore

Forbidden = Callable[[Identity, str, str, str], None]  # who, method, path, why

CHANGES = frozenset({"POST", "PUT", "PATCH", "DELETE"})
# The largest legitimate body, an ERL solve for a proposed crane on the longest grid, is
# under 2 KB even indented (tests/test_api_limits.py measures it); parsing 64 KiB costs
# about 3 ms of GIL.
MAX_BODY_BYTES = 64 * 1024


class _ClientGone(Exception):
    """The client disconnected before its body was complete."""


class RequestGuard:
    def __init__(
        self,
        app: ASGIApp,
        tokens: TokenStore,
        sessions: SessionStore,
        prefix: str,
        max_body: int = MAX_BODY_BYTES,
        on_forbidden: Forbidden | None = None,
    ) -> None:
        self.app = app
        self._tokens = tokens
        self._sessions = sessions
        self._prefix = prefix
        self._max_body = max_body
        self._on_forbidden = on_forbidden

    def _guards(self, scope: Scope) -> bool:
        if scope["type"] != "http" or scope["method"] not in CHANGES:
            return False  # the lifespan scope, for one, has no path
        path: str = scope["path"]
        return path == self._prefix or path.startswith(self._prefix + "/")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if not self._guards(scope):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        method, path = scope["method"], scope["path"]
        verdict = authorize(self._tokens, self._sessions, headers, scope["scheme"], method, path)
        if verdict.refusal is not None:
            if verdict.identity is not None and self._on_forbidden is not None:
                self._on_forbidden(verdict.identity, method, path, str(verdict.refusal.detail))
            await _refuse(verdict.refusal, scope, receive, send)
            return
        problem = self._too_large() if _length(headers) > self._max_body else None
        if problem is not None:
            await _refuse(problem, scope, receive, send)
            return
        try:
            body = await self._read_body(receive)
        except _ClientGone:
            return  # nobody is left to answer
        if body is None:
            await _refuse(self._too_large(), scope, receive, send)
            return
        await self.app(scope, _replay(body, receive), send)

    def _too_large(self) -> HTTPException:
        return HTTPException(
            status.HTTP_413_CONTENT_TOO_LARGE,
            f"request body over {self._max_body} bytes (the largest this API takes)",
        )

    async def _read_body(self, receive: Receive) -> bytes | None:
        """The whole body, or None as soon as it passes the limit."""
        parts: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                raise _ClientGone
            part: bytes = message.get("body", b"")
            size += len(part)
            if size > self._max_body:
                return None
            parts.append(part)
            if not message.get("more_body", False):
                return b"".join(parts)


def _length(headers: Headers) -> int:
    """The declared Content-Length; 0 when absent or not a number (uvicorn refuses a bad
    one before the app sees it; the body is counted while read either way)."""
    value = headers.get("content-length", "")
    return int(value) if value.isascii() and value.isdigit() else 0


def _replay(body: bytes, receive: Receive) -> Receive:
    """The app's ``receive``: the body read, in one message, then the connection's own
    (which waits for the client to disconnect)."""
    pending = True

    async def replayed() -> Message:
        nonlocal pending
        if pending:
            pending = False
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replayed


async def _refuse(problem: HTTPException, scope: Scope, receive: Receive, send: Send) -> None:
    client = scope.get("client") or ("?", 0)
    # One kind per status, so that a flood of one does not hide the first of another.
    request_log.warning(
        f"refused {problem.status_code}: %s %s from %s: %s",
        scope["method"],
        scope["path"],
        client[0],
        problem.detail,
    )
    answer = JSONResponse({"detail": problem.detail}, problem.status_code, problem.headers)
    await answer(scope, receive, send)
