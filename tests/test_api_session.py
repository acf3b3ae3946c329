"""Dashboard sessions: log in once, Stop and Reset with the cookie, cross-site refused.

No PLC is needed to be refused or let through, so these run against a gateway service
that was never started: a stop let through answers 503 ("the control cycle has not
started"), one refused answers 401 or 403 before the service is asked. Expiry runs in
virtual time: the session store's and the login limit's clocks are a counter the test
moves.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI

from gateway.api.login_limit import FAILURES, WINDOW_S
from gateway.api.sessions import COOKIE, CSRF_HEADER, IDLE_S, LIFETIME_S
from gateway.audit import read_audit
from gateway.tokens import Role, add_token, rotate_token
from tests.api_support import AUTH, TOKEN, offline_service, running_app

ORIGIN = "http://gateway"  # the test client's base URL: the gateway's own origin
NOT_STARTED = 503  # past the credential checks, the service has no cycle to stop


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@dataclass
class Gateway:
    app: FastAPI
    client: httpx.AsyncClient
    clock: FakeClock
    users: Path
    audit: Path
    tokens: dict[str, str]  # by name: vic (viewer), ann (operator)


@dataclass(frozen=True)
class Login:
    session_id: str
    csrf: str

    def headers(self, origin: str | None = ORIGIN, csrf: str | None = "own") -> dict[str, str]:
        """A browser's request of this session: its cookie, Origin and CSRF header."""
        headers = {"Cookie": f"{COOKIE}={self.session_id}"}
        if origin is not None:
            headers["Origin"] = origin
        if csrf is not None:
            headers[CSRF_HEADER] = self.csrf if csrf == "own" else csrf
        return headers


@pytest.fixture
async def gateway(tmp_path: Path) -> AsyncIterator[Gateway]:
    users = tmp_path / "users.json"
    tokens = {
        "vic": add_token(users, "vic", Role.VIEWER),
        "ann": add_token(users, "ann", Role.OPERATOR),
    }
    audit = tmp_path / "audit.jsonl"
    service = offline_service(tmp_path)
    options = {"users_file": users, "audit_file": audit}
    async with running_app(service, TOKEN, tmp_path, **options) as (app, client):
        clock = FakeClock()
        app.state.api.sessions.clock = clock
        app.state.api.login_limit.clock = clock
        yield Gateway(app, client, clock, users, audit, tokens)


async def log_in(gateway: Gateway, token: str) -> Login:
    response = await gateway.client.post(
        "/api/v1/session", json={"token": token}, headers={"Origin": ORIGIN}
    )
    assert response.status_code == 200, response.text
    gateway.client.cookies.clear()  # every request below says which cookie it sends
    return Login(response.cookies[COOKIE], response.json()["csrf_token"])


async def stop(gateway: Gateway, headers: dict[str, str]) -> httpx.Response:
    return await gateway.client.post("/api/v1/stop", headers=headers)


async def test_a_login_gives_a_strict_http_only_cookie_and_lets_the_operator_stop(
    gateway: Gateway,
) -> None:
    response = await gateway.client.post(
        "/api/v1/session", json={"token": gateway.tokens["ann"]}, headers={"Origin": ORIGIN}
    )
    assert response.status_code == 200, response.text
    cookie = response.headers["set-cookie"]
    assert cookie.startswith(f"{COOKIE}=")
    flags = {part.strip().lower() for part in cookie.split(";")[1:]}
    assert {"httponly", "samesite=strict", "path=/"} <= flags
    assert "secure" not in flags, "plain HTTP: a Secure cookie would never come back"
    assert not any(flag.startswith(("max-age", "expires")) for flag in flags)
    info = response.json()
    assert (info["name"], info["role"]) == ("ann", "operator")
    assert info["expires_in_s"] == IDLE_S and info["lifetime_s"] == LIFETIME_S
    gateway.client.cookies.clear()
    login = Login(response.cookies[COOKIE], info["csrf_token"])
    assert login.session_id != login.csrf
    assert (await stop(gateway, login.headers())).status_code == NOT_STARTED
    assert (await gateway.client.post("/api/v1/reset", headers=login.headers())).status_code == (
        NOT_STARTED
    )
    # The dashboard asks who is logged in after a reload: the same CSRF token.
    current = await gateway.client.get("/api/v1/session", headers=login.headers(csrf=None))
    assert current.status_code == 200 and current.json()["session"]["csrf_token"] == login.csrf
    assert (await gateway.client.get("/api/v1/session")).json() == {"session": None}
    lines = read_audit(gateway.audit)
    intent, login_done = lines[0], lines[1]
    assert (intent.action, intent.outcome, intent.request) == (
        "session",
        "intent",
        login_done.request,
    )
    assert (login_done.who, login_done.action, login_done.target, login_done.outcome) == (
        "ann",
        "session",
        "login",
        "done",
    )
    assert gateway.tokens["ann"] not in gateway.audit.read_text(), "a login's token is never echoed"


async def test_the_cookie_is_secure_over_tls(tmp_path: Path) -> None:
    service = offline_service(tmp_path)
    async with running_app(service, TOKEN, tmp_path) as (app, _client):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="https://gateway") as client:
            response = await client.post(
                "/api/v1/session", json={"token": TOKEN}, headers={"Origin": "https://gateway"}
            )
    assert response.status_code == 200, response.text
    assert "secure" in response.headers["set-cookie"].lower()


@pytest.mark.parametrize(
    ("origin", "csrf", "why"),
    [
        pytest.param(ORIGIN, None, "X-CSRF-Token", id="no-csrf-header"),
        pytest.param(ORIGIN, "not-the-token", "X-CSRF-Token", id="wrong-csrf-token"),
        pytest.param("http://evil.example", "own", "Origin 'http://evil.example'", id="foreign"),
        pytest.param("http://gateway:8081", "own", "is not http://gateway", id="other-port"),
        pytest.param("null", "own", "Origin 'null'", id="origin-null"),
        pytest.param(None, "own", "neither Origin nor Referer", id="no-origin"),
    ],
)
async def test_a_cross_site_request_with_the_cookie_is_refused(
    gateway: Gateway, origin: str | None, csrf: str | None, why: str
) -> None:
    login = await log_in(gateway, gateway.tokens["ann"])
    for path in ("/api/v1/stop", "/api/v1/reset"):
        response = await gateway.client.post(path, headers=login.headers(origin, csrf))
        assert response.status_code == 403, response.text
        assert why in response.json()["detail"]
    # The session itself is still good: the page's own request goes through.
    assert (await stop(gateway, login.headers())).status_code == NOT_STARTED


async def test_a_refused_csrf_token_is_audited_under_the_sessions_name(gateway: Gateway) -> None:
    login = await log_in(gateway, gateway.tokens["ann"])
    assert (await stop(gateway, login.headers(csrf=None))).status_code == 403
    last = read_audit(gateway.audit)[-1]
    assert (last.who, last.action, last.outcome) == ("ann", "stop", "refused")
    assert "X-CSRF-Token" in last.detail


async def test_a_same_origin_referer_stands_in_for_a_missing_origin(gateway: Gateway) -> None:
    login = await log_in(gateway, gateway.tokens["ann"])
    headers = login.headers(origin=None) | {"Referer": f"{ORIGIN}/"}
    assert (await stop(gateway, headers)).status_code == NOT_STARTED
    headers["Referer"] = "http://evil.example/gateway"
    assert (await stop(gateway, headers)).status_code == 403


async def test_bearer_clients_are_unaffected(gateway: Gateway) -> None:
    """No Origin, no CSRF header, a foreign Origin, another session's cookie beside it:
    a bearer token is judged by itself, as before sessions existed."""
    assert (await stop(gateway, AUTH)).status_code == NOT_STARTED
    foreign = AUTH | {"Origin": "http://evil.example"}
    assert (await stop(gateway, foreign)).status_code == NOT_STARTED
    viewer = await log_in(gateway, gateway.tokens["vic"])
    with_cookie = AUTH | viewer.headers(origin=None, csrf=None)
    assert (await stop(gateway, with_cookie)).status_code == NOT_STARTED
    wrong = {"Authorization": f"Bearer {TOKEN}x"} | viewer.headers()
    assert (await stop(gateway, wrong)).status_code == 401


async def test_roles_are_the_tokens(gateway: Gateway) -> None:
    viewer = await log_in(gateway, gateway.tokens["vic"])
    refused = await stop(gateway, viewer.headers())
    assert refused.status_code == 403
    assert "role viewer; this call needs operator" in refused.json()["detail"]
    operator = await log_in(gateway, gateway.tokens["ann"])
    assert (await stop(gateway, operator.headers())).status_code == NOT_STARTED
    shaping = await gateway.client.put(
        "/api/v1/config/shaping", json={"method": "zv-zv"}, headers=operator.headers()
    )
    assert shaping.status_code == 403


async def test_logout_ends_the_session(gateway: Gateway) -> None:
    login = await log_in(gateway, gateway.tokens["ann"])
    # Logging out is a state change like any: without the CSRF header it is refused.
    refused = await gateway.client.delete("/api/v1/session", headers=login.headers(csrf=None))
    assert refused.status_code == 403
    out = await gateway.client.delete("/api/v1/session", headers=login.headers())
    assert out.status_code == 204
    assert f'{COOKIE}=""' in out.headers["set-cookie"] and "Max-Age=0" in out.headers["set-cookie"]
    after = await stop(gateway, login.headers())
    assert after.status_code == 401 and "log in again" in after.json()["detail"]
    after_logout = await gateway.client.get("/api/v1/session", headers=login.headers())
    assert after_logout.json() == {"session": None}
    lines = read_audit(gateway.audit)
    logout = next(r for r in lines if r.target == "logout")
    assert (logout.who, logout.action, logout.outcome) == ("ann", "session", "done")
    assert (lines[-1].who, lines[-1].action, lines[-1].status) == ("anonymous", "stop", 401)


async def test_a_session_ends_after_its_idle_time_and_its_lifetime(gateway: Gateway) -> None:
    idle = await log_in(gateway, gateway.tokens["ann"])
    used = await log_in(gateway, gateway.tokens["ann"])
    gateway.clock.t += IDLE_S - 1
    assert (await stop(gateway, used.headers())).status_code == NOT_STARTED  # use restarts it
    gateway.clock.t += 1
    assert (await stop(gateway, idle.headers())).status_code == 401
    assert (await stop(gateway, used.headers())).status_code == NOT_STARTED
    # Used every IDLE_S / 2, the session still ends LIFETIME_S after its login.
    opened = gateway.clock.t - IDLE_S
    while gateway.clock.t + IDLE_S / 2 < opened + LIFETIME_S:
        gateway.clock.t += IDLE_S / 2
        current = await gateway.client.get("/api/v1/session", headers=used.headers(csrf=None))
        assert current.json()["session"]["name"] == "ann"
    gateway.clock.t = opened + LIFETIME_S
    assert (await stop(gateway, used.headers())).status_code == 401
    assert len(gateway.app.state.api.sessions) == 0


async def test_a_rotated_token_ends_its_sessions(gateway: Gateway) -> None:
    login = await log_in(gateway, gateway.tokens["ann"])
    rotate_token(gateway.users, "ann")
    refused = await stop(gateway, login.headers())
    assert refused.status_code == 401 and "removed or rotated" in refused.json()["detail"]


async def test_failed_logins_are_audited_and_rate_limited(gateway: Gateway) -> None:
    async def attempt(token: str) -> httpx.Response:
        return await gateway.client.post(
            "/api/v1/session", json={"token": token}, headers={"Origin": ORIGIN}
        )

    for _ in range(FAILURES):
        assert (await attempt("guess")).status_code == 401
    locked = await attempt(gateway.tokens["ann"])  # even the right token waits
    assert locked.status_code == 429
    assert int(locked.headers["Retry-After"]) == WINDOW_S
    gateway.clock.t += 10
    assert (await attempt("guess")).status_code == 429
    records = read_audit(gateway.audit)
    outcomes = [r for r in records if r.outcome != "intent"]
    assert len(records) == 2 * len(outcomes), "every attempt: its intent and its outcome"
    assert [(r.who, r.role, r.target, r.outcome) for r in outcomes[:FAILURES]] == [
        ("unknown", "viewer", "login", "refused")
    ] * FAILURES
    assert "wait a minute" in outcomes[FAILURES - 1].detail
    assert "127.0.0.1" in outcomes[FAILURES - 1].detail
    assert [(r.outcome, r.status) for r in outcomes[FAILURES:]] == [("refused", 429)] * 2, (
        "an attempt during the lockout is a refusal, audited like any"
    )
    gateway.clock.t += WINDOW_S
    assert (await attempt(gateway.tokens["ann"])).status_code == 200


async def test_a_login_from_another_origin_is_refused(gateway: Gateway) -> None:
    response = await gateway.client.post(
        "/api/v1/session",
        json={"token": gateway.tokens["ann"]},
        headers={"Origin": "http://evil.example"},
    )
    assert response.status_code == 403 and COOKIE not in response.headers.get("set-cookie", "")


async def test_without_a_configured_token_nobody_logs_in(tmp_path: Path) -> None:
    service = offline_service(tmp_path)
    async with running_app(service, None, tmp_path) as (_app, client):
        response = await client.post(
            "/api/v1/session", json={"token": TOKEN}, headers={"Origin": ORIGIN}
        )
    assert response.status_code == 403 and "without an API token" in response.json()["detail"]
