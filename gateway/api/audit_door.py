"""Every state-changing request audited, whoever answers it: a pure ASGI middleware
outside ``guard.RequestGuard``.

A request's outcome is decided in several places: the guard (401, 403, 413, before the
body is read), FastAPI's validation of the body (422, before any route runs), the route
itself (409, 422, 503 and the change) and, for a bug, nobody (500). The door sees all of
them, so none can be left out:

- it opens the request's audit record (``gateway.audit.AuditRequest``) and makes it the
  current one for everything inside, so a route, the guard's 403 and the 422 handler
  write their outcome under its id;
- it writes the intent line the moment the body has been received whole (the guard reads
  it through the door), before the app sees it, so before any change can land;
- after the answer, a request whose outcome nobody wrote gets one from its status:
  ``refused`` for 4xx and 503, ``failed`` for another 5xx or an exception, ``done``
  otherwise, with the answer's ``detail`` (clipped) as the reason.

A client that leaves before its body is complete was never answered and gets no line:
nothing was read, nothing decided.
"""

from __future__ import annotations

import json

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gateway.api.actions import failed_or_refused
from gateway.api.auth import caller
from gateway.api.guard import CHANGES
from gateway.api.sessions import SessionStore
from gateway.audit import AuditLog, AuditRequest, Outcome, handling
from gateway.echo import ECHO_CHARS, clip_text
from gateway.tokens import TokenStore

REQUEST_ID_HEADER = b"x-request-id"  # the audit id, answered, so a client can quote it
UNECHOED = ("session",)  # actions whose body is a credential (the dashboard's login token)
DETAIL_BYTES = 1024  # of an answer's body kept to name the reason of a refusal


class AuditDoor:
    def __init__(
        self,
        app: ASGIApp,
        audit: AuditLog,
        tokens: TokenStore,
        sessions: SessionStore,
        prefix: str,
    ) -> None:
        self.app = app
        self._audit = audit
        self._tokens = tokens
        self._sessions = sessions
        self._prefix = prefix

    def _audits(self, scope: Scope) -> bool:
        if scope["type"] != "http" or scope["method"] not in CHANGES:
            return False
        path: str = scope["path"]
        return path == self._prefix or path.startswith(self._prefix + "/")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if not self._audits(scope):
            await self.app(scope, receive, send)
            return
        who = caller(self._tokens, self._sessions, Headers(scope=scope))
        action = scope["path"].removeprefix(self._prefix).strip("/")
        request = self._audit.begin(who, action)
        answer = _Answer()
        with handling(request):
            try:
                receive = _intent_on_body(request, receive, echo=action not in UNECHOED)
                await self.app(scope, receive, answer.wrap(send, request))
            except BaseException as error:
                if not request.concluded:
                    request.outcome("failed", status=500, detail=f"{type(error).__name__}")
                raise
        if not request.concluded and answer.status is not None:
            request.outcome(answer.verdict(), status=answer.status, detail=answer.detail())


def _intent_on_body(request: AuditRequest, receive: Receive, echo: bool) -> Receive:
    """``receive``, writing the intent with the body's clipped prefix once it is whole
    (only its size where the body is a credential, ``echo`` False)."""
    prefix = bytearray()
    size = 0

    async def received() -> Message:
        nonlocal size
        message = await receive()
        if message["type"] == "http.request" and not request.intended:
            part: bytes = message.get("body", b"")
            size += len(part)
            if len(prefix) <= 4 * ECHO_CHARS:  # enough bytes for ECHO_CHARS characters
                prefix.extend(part[: 4 * ECHO_CHARS + 1 - len(prefix)])
            if not message.get("more_body", False):
                if not size:
                    request.intent(None)
                elif echo:
                    request.intent(_body_text(bytes(prefix), size))
                else:
                    request.intent(f"({size} bytes, a credential: not recorded)")
        return message

    return received


def _body_text(prefix: bytes, size: int) -> str:
    text = prefix.decode("utf-8", errors="replace")
    if len(text) <= ECHO_CHARS and size == len(prefix):
        return text
    return f"{text[:ECHO_CHARS]}…({size} bytes)"


class _Answer:
    """The status and the first bytes of the answer's body, as they are sent."""

    def __init__(self) -> None:
        self.status: int | None = None
        self._body = bytearray()

    def wrap(self, send: Send, request: AuditRequest) -> Send:
        async def sent(message: Message) -> None:
            if message["type"] == "http.response.start":
                self.status = int(message["status"])
                headers = [*message.get("headers", []), (REQUEST_ID_HEADER, request.id.encode())]
                message = {**message, "headers": headers}
            elif message["type"] == "http.response.body" and len(self._body) < DETAIL_BYTES:
                self._body.extend(message.get("body", b"")[: DETAIL_BYTES - len(self._body)])
            await send(message)

        return sent

    def verdict(self) -> Outcome:
        assert self.status is not None
        return failed_or_refused(self.status) if self.status >= 400 else "done"

    def detail(self) -> str:
        """The answer's ``detail`` when it is a JSON problem, else the start of its text
        (nothing for an answer that is not a refusal)."""
        if self.status is not None and self.status < 400:
            return ""
        text = self._body.decode("utf-8", errors="replace")
        try:
            detail = json.loads(text).get("detail", text)
        except (ValueError, AttributeError):
            detail = text
        return clip_text(detail if isinstance(detail, str) else json.dumps(detail))
