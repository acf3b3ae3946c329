"""POST session (log in), GET session (who is logged in), DELETE session (log out).

The dashboard's way to Stop and Reset without pasting the token for each press
(``gateway.api.sessions`` says what a session is and why it takes the token). A login is
checked like a bearer token, by the token store, and rate-limited per client address
(``gateway.api.login_limit``); every login, refused login and logout is a line in the
audit log, a refused one under the name "unknown" with the lowest role, viewer (the
caller is nobody the gateway knows). Machine clients need none of this: their bearer
token works on every call as it is.
"""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from pydantic import BaseModel, ConfigDict, Field

from gateway.api.auth import Caller, require_token, session_cookie
from gateway.api.context import Api, ApiContext, request_log
from gateway.api.login_limit import retry_header
from gateway.api.responses import CHANGES, problem
from gateway.api.sessions import COOKIE, CSRF_HEADER, Session
from gateway.tokens import Identity, Role, digest

router = APIRouter(tags=["session"])
NOBODY = Role.VIEWER  # the role audited for a login that named no known token
ACTION = "session"


class Login(BaseModel):
    model_config = ConfigDict(extra="forbid")

    token: str = Field(min_length=1, max_length=512, description="the caller's API token")


class SessionInfo(BaseModel):
    """Who the session belongs to, its CSRF token, and when it ends unless used."""

    name: str = Field(description="the token's name")
    role: Role
    csrf_token: str = Field(
        description=f"send it in {CSRF_HEADER} with every state-changing request"
    )
    expires_in_s: float = Field(description="ends after this long without use (or sooner)")
    idle_s: float = Field(description="a session ends after this long without use")
    lifetime_s: float = Field(description="and this long after its login, whatever its use")


def _info(api: ApiContext, identity: Identity, session: Session) -> SessionInfo:
    sessions = api.sessions
    return SessionInfo(
        name=identity.name,
        role=identity.role,
        csrf_token=session.csrf,
        expires_in_s=round(sessions.remaining_s(session), 1),
        idle_s=sessions.idle_s,
        lifetime_s=sessions.lifetime_s,
    )


def _address(request: Request) -> str:
    return request.client.host if request.client is not None else "unknown"


def _refused(api: ApiContext, address: str, why: str) -> None:
    api.actions.audit.append(
        Identity("unknown", NOBODY), ACTION, "login", "refused", detail=f"{why} (from {address})"
    )


@router.post(
    "/session",
    response_model=SessionInfo,
    responses={
        401: problem("the token is not one the gateway knows"),
        403: problem(
            "the gateway was started without an API token, or the login came from another "
            "origin (Origin / Referer)"
        ),
        413: CHANGES[413],
        429: problem("too many failed logins from this address: wait Retry-After seconds"),
    },
)
async def login(api: Api, request: Request, response: Response, body: Login) -> SessionInfo:
    """Trade the token for a session cookie (HttpOnly, SameSite=Strict, Secure over TLS)."""
    address = _address(request)
    wait_s = api.login_limit.retry_after_s(address)
    if wait_s > 0:
        request_log.warning("refused 429: login from %s (rate-limited)", address)
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            "too many failed logins from this address",
            headers=retry_header(wait_s),
        )
    if not api.tokens.configured:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            "logins are disabled: the gateway was started without an API token",
        )
    token_digest = digest(body.token.strip())
    identity = api.tokens.identify_digest(token_digest)
    if identity is None:
        locked = api.login_limit.failed(address)
        why = "wrong token" + ("; further logins from there wait a minute" if locked else "")
        _refused(api, address, why)
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "wrong token", headers={"WWW-Authenticate": "Bearer"}
        )
    opened = api.sessions.open(token_digest)
    response.set_cookie(
        COOKIE,
        opened.session_id,
        path="/",
        httponly=True,
        samesite="strict",
        secure=request.url.scheme == "https",
    )
    api.actions.audit.append(identity, ACTION, "login", "done", new=address)
    session = api.sessions.find(opened.session_id)
    assert session is not None
    return _info(api, identity, session)


class SessionState(BaseModel):
    session: SessionInfo | None = Field(description="null: this browser is not logged in")


@router.get("/session", response_model=SessionState)
async def current(api: Api, request: Request) -> SessionState:
    """The session of this browser's cookie, if any (the dashboard asks on load, and then
    each minute); asking counts as use, so an open dashboard keeps its session until its
    lifetime ends. No session is an answer (``null``), not an error: it is a read."""
    session_id = session_cookie(request.headers)
    session = api.sessions.find(session_id) if session_id is not None else None
    identity = api.tokens.identify_digest(session.token_digest) if session is not None else None
    if session_id is None or session is None or identity is None:
        return SessionState(session=None)
    api.sessions.used(session_id)
    return SessionState(session=_info(api, identity, session))


@router.delete(
    "/session",
    status_code=status.HTTP_204_NO_CONTENT,
    dependencies=[Depends(require_token)],
    responses=CHANGES,
)
async def logout(api: Api, request: Request, who: Caller) -> Response:
    """End this browser's session (its cookie is cleared); a bearer client has none."""
    session_id = session_cookie(request.headers)
    if session_id is not None and api.sessions.close(session_id):
        api.actions.audit.append(who, ACTION, "logout", "done")
    answer = Response(status_code=status.HTTP_204_NO_CONTENT)
    answer.delete_cookie(COOKIE, path="/", httponly=True, samesite="strict")
    return answer
