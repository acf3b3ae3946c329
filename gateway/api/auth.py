"""Bearer tokens and roles for every call that changes state (PUT, POST, and any DELETE/PATCH).

Reads stay open on the loopback-by-default listener (an operator's dashboard, Prometheus);
anything that could change what the crane does needs a token whose role allows it
(``gateway.tokens``): ``operator`` for stop, reset, settle and payload selection
(``OPERATOR_PATHS``), ``engineer`` for everything else, so a route added later needs the
most privileged role until someone decides otherwise. Tokens are compared as SHA-256
digests with ``hmac.compare_digest``, so the time taken depends neither on where a wrong
token first differs nor on its length.

- **401** without a token or with one the gateway does not know ("authenticate and try
  again");
- **403** when the token's role does not allow the call (the answer names both roles),
  and when the gateway was started without any token: then no credential can succeed.

A browser on the dashboard may send a session cookie instead (``gateway.api.sessions``):
the caller is then whoever the session's token belongs to, with that token's role, and
the request must also come from the gateway's own page (``gateway.api.cross_site``:
Origin, else Referer) and carry the session's CSRF token in ``X-CSRF-Token``; else 403.
A request with a bearer token is judged by the token alone, cookie or none, so machine
clients work exactly as before. The login (``POST session``) needs no credential, only
the same-origin check.

The rule is ``authorize``, applied twice: first by ``gateway.api.guard`` from the request's
headers, before any byte of the body is read, and again by the ``require_token``
dependency, which puts the bearer and cookie schemes and the 401/403 answers into the
OpenAPI schema of each route that changes state and hands the route the caller's
``Identity``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import APIKeyCookie, HTTPAuthorizationCredentials, HTTPBearer
from starlette.datastructures import Headers
from starlette.requests import cookie_parser

from gateway.api.cross_site import cross_site_reason
from gateway.api.sessions import COOKIE, CSRF_HEADER, SessionStore, csrf_matches
from gateway.tokens import Identity, Role, TokenStore

__all__ = [
    "Caller",
    "Identity",
    "Role",
    "Verdict",
    "authorize",
    "check",
    "needed_role",
    "require_token",
]

API_PREFIX = "/api/v1"
OPERATOR_PATHS = frozenset(
    f"{API_PREFIX}/{name}" for name in ("stop", "reset", "settle", "payload")
)
SESSION_PATH = f"{API_PREFIX}/session"  # log in (POST), log out (DELETE): any role
_bearer = HTTPBearer(auto_error=False, description="an API token (its role decides what it may)")
_cookie = APIKeyCookie(
    name=COOKIE,
    auto_error=False,
    description=f"a dashboard session (POST {SESSION_PATH}); needs {CSRF_HEADER} and Origin",
)
REALM = 'Bearer realm="crane-gateway"'


def needed_role(path: str) -> Role:
    path = path.rstrip("/")
    if path == SESSION_PATH:
        return Role.VIEWER
    return Role.OPERATOR if path in OPERATOR_PATHS else Role.ENGINEER


def bearer_token(authorization: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header, read as ``HTTPBearer``
    reads it (scheme case-insensitive, token stripped); None for any other header."""
    scheme, _, token = (authorization or "").partition(" ")
    token = token.strip()
    return token if scheme.lower() == "bearer" and token else None


def check(tokens: TokenStore, token: str | None, path: str) -> Identity | HTTPException:
    """Who may make this call to ``path`` with ``token``, or the answer why not."""
    if not tokens.configured:
        return HTTPException(
            status.HTTP_403_FORBIDDEN,
            "state-changing calls are disabled: the gateway was started without an API token",
        )
    if token is None:
        return HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "this call needs 'Authorization: Bearer <token>'",
            headers={"WWW-Authenticate": REALM},
        )
    identity = tokens.identify(token)
    if identity is None:
        return HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "wrong API token",
            headers={"WWW-Authenticate": f'{REALM}, error="invalid_token"'},
        )
    return _role_allows(identity, path)


def _role_allows(identity: Identity, path: str) -> Identity | HTTPException:
    needed = needed_role(path)
    if not identity.role.allows(needed):
        return HTTPException(
            status.HTTP_403_FORBIDDEN,
            f"the token '{identity.name}' has the role {identity.role}; "
            f"this call needs {needed} or above",
        )
    return identity


@dataclass(frozen=True)
class Verdict:
    """Who is calling (None: unknown, or the login, which needs nobody) and the refusal,
    if any. A refusal of a known caller is one the audit log records."""

    identity: Identity | None
    refusal: HTTPException | None = None


def session_cookie(headers: Headers) -> str | None:
    return cookie_parser(headers.get("cookie", "")).get(COOKIE) or None


def authorize(
    tokens: TokenStore,
    sessions: SessionStore,
    headers: Headers,
    scheme: str,
    method: str,
    path: str,
) -> Verdict:
    """May this state-changing request go on: by its bearer token, else its session."""
    token = bearer_token(headers.get("authorization"))
    session_id = session_cookie(headers)
    login = method == "POST" and path.rstrip("/") == SESSION_PATH
    if token is not None or (session_id is None and not login):
        outcome = check(tokens, token, path)
        if isinstance(outcome, HTTPException):
            known = tokens.identify(token) if token is not None else None
            return Verdict(known, outcome)
        return Verdict(outcome)
    reason = cross_site_reason(headers, scheme)
    if reason is not None:
        return Verdict(None, HTTPException(status.HTTP_403_FORBIDDEN, reason))
    if login:
        return Verdict(None)  # the login: the route checks the token it is given
    return _by_session(tokens, sessions, headers, session_id, path)


def caller(tokens: TokenStore, sessions: SessionStore, headers: Headers) -> Identity | None:
    """Who a request says it is, by its bearer token, else its session cookie, without
    judging whether it may do what it asks: the audit names the caller of a refusal too."""
    token = bearer_token(headers.get("authorization"))
    if token is not None:
        return tokens.identify(token)
    session_id = session_cookie(headers)
    session = sessions.find(session_id) if session_id is not None else None
    return tokens.identify_digest(session.token_digest) if session is not None else None


def _by_session(
    tokens: TokenStore, sessions: SessionStore, headers: Headers, session_id: str | None, path: str
) -> Verdict:
    disabled = check(tokens, None, path) if not tokens.configured else None
    if isinstance(disabled, HTTPException):
        return Verdict(None, disabled)
    session = sessions.find(session_id) if session_id is not None else None
    if session is None:
        return Verdict(None, _session_over("no open session: log in again"))
    identity = tokens.identify_digest(session.token_digest)
    if identity is None:
        assert session_id is not None
        sessions.close(session_id)
        return Verdict(None, _session_over("the session's token was removed or rotated"))
    if not csrf_matches(session, headers.get(CSRF_HEADER)):
        refusal = HTTPException(
            status.HTTP_403_FORBIDDEN, f"a session's request needs its {CSRF_HEADER} header"
        )
        return Verdict(identity, refusal)
    outcome = _role_allows(identity, path)
    if isinstance(outcome, HTTPException):
        return Verdict(identity, outcome)
    assert session_id is not None
    sessions.used(session_id)
    return Verdict(identity)


def _session_over(why: str) -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, why, headers={"WWW-Authenticate": REALM})


async def require_token(
    request: Request,
    _credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    _session: Annotated[str | None, Depends(_cookie)],
) -> Identity:
    """FastAPI dependency: who the caller is, or ``authorize``'s refusal raised (async, so
    that it runs on the event loop, as the guard's ``authorize`` does, not in a worker
    thread)."""
    api = request.app.state.api
    verdict = authorize(
        api.tokens,
        api.sessions,
        request.headers,
        request.url.scheme,
        request.method,
        request.scope["path"],
    )
    if verdict.refusal is not None:
        raise verdict.refusal
    if verdict.identity is None:  # the login route does not depend on this
        raise _session_over("this call needs a caller")
    return verdict.identity


Caller = Annotated[Identity, Depends(require_token)]
