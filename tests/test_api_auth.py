"""Every state-changing endpoint needs the bearer token; reads do not.

No PLC is needed to be refused, so these run against a gateway service that was never
started (its profile exists, its cycle process does not).
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest

from gateway.api import guard
from gateway.api.app import API_PREFIX
from gateway.service import GatewayService
from tests.api_support import AUTH, TOKEN, running_app
from tests.sim_support import LAB_RIG_MODBUS

CHANGES = [
    ("PUT", "/api/v1/config/crane", {"m2": 6.0}),
    ("PUT", "/api/v1/config/shaping", {"method": "erl"}),
    ("PUT", "/api/v1/config/inverter", {}),
    ("PUT", "/api/v1/config/control", {}),
    ("PUT", "/api/v1/config/observer", {}),
    ("PATCH", "/api/v1/config/crane", {"m2": 6.0}),
    ("PATCH", "/api/v1/config/shaping", {"method": "erl"}),
    ("PATCH", "/api/v1/config/inverter", {}),
    ("PATCH", "/api/v1/config/control", {}),
    ("PATCH", "/api/v1/config/observer", {}),
    ("POST", "/api/v1/erl/solve", {"grid": [0.5, 0.8, 1.1]}),
    ("POST", "/api/v1/erl/jobs/nope/apply", None),
    ("POST", "/api/v1/stop", None),
    ("POST", "/api/v1/reset", None),
    ("POST", "/api/v1/settle", None),
    ("PUT", "/api/v1/payload", {"id": 1}),
    ("POST", "/api/v1/restart", None),
    ("DELETE", "/api/v1/session", None),
]
# The login takes the token in its body: the one state-changing route without a credential
# (tests/test_api_session.py).
LOGIN = ("POST", "/api/v1/session")
WRONG = [
    pytest.param({}, 'Bearer realm="crane-gateway"', id="no-token"),
    pytest.param({"Authorization": "Basic dXNlcjpwYXNz"}, "Bearer", id="not-bearer"),
    pytest.param({"Authorization": f"Bearer {TOKEN}x"}, 'error="invalid_token"', id="wrong-token"),
]


@pytest.fixture
def service(tmp_path: Path) -> GatewayService:
    profile = tmp_path / "rig.toml"
    profile.write_bytes(LAB_RIG_MODBUS.read_bytes())
    return GatewayService(profile)


@pytest.fixture
async def client(service: GatewayService) -> AsyncIterator[httpx.AsyncClient]:
    async with running_app(service, TOKEN, service.profile_path.parent) as (_app, client):
        yield client


async def test_every_put_and_post_route_is_in_the_list(
    tmp_path: Path, service: GatewayService
) -> None:
    """A new state-changing endpoint must join CHANGES (and so these tests)."""
    async with running_app(service, TOKEN, tmp_path) as (app, _client):
        routes = {
            (method.upper(), path)
            for path, operations in app.openapi()["paths"].items()
            for method in operations
            if method in ("put", "post", "delete", "patch")
        }
    listed = {(method, path.replace("nope", "{job_id}")) for method, path, _ in CHANGES}
    assert routes == listed | {LOGIN}


async def test_every_state_changing_route_is_guarded_and_says_so(
    tmp_path: Path, service: GatewayService
) -> None:
    """Under the prefix the guard covers, with its 401/403/413 in the OpenAPI schema."""
    async with running_app(service, TOKEN, tmp_path) as (app, _client):
        for path, operations in app.openapi()["paths"].items():
            for method, operation in operations.items():
                if method.upper() in guard.CHANGES:
                    assert path.startswith(f"{API_PREFIX}/"), path
                    assert {"401", "403", "413"} <= set(operation["responses"]), (method, path)
                    if (method.upper(), path) != LOGIN:
                        security = [{"HTTPBearer": []}, {"APIKeyCookie": []}]
                        assert operation["security"] == security, (method, path)


@pytest.mark.parametrize(("method", "path", "body"), CHANGES)
@pytest.mark.parametrize(("headers", "challenge"), WRONG)
async def test_state_changes_need_the_token(
    client: httpx.AsyncClient,
    service: GatewayService,
    method: str,
    path: str,
    body: object,
    headers: dict[str, str],
    challenge: str,
) -> None:
    before = service.profile_path.read_bytes()
    response = await client.request(method, path, json=body, headers=headers)
    assert response.status_code == 401, response.text
    assert challenge in response.headers["WWW-Authenticate"]
    assert service.profile_path.read_bytes() == before


async def test_the_right_token_is_let_through(client: httpx.AsyncClient) -> None:
    # Past the token check, the stop reaches the service, which has no cycle to stop.
    response = await client.post("/api/v1/stop", headers=AUTH)
    assert response.status_code == 503, response.text
    assert response.json()["detail"] == "the control cycle has not started"
    unknown_job = await client.post("/api/v1/erl/jobs/nope/apply", headers=AUTH)
    assert unknown_job.status_code == 404


async def test_without_a_configured_token_changes_are_forbidden(
    tmp_path: Path, service: GatewayService
) -> None:
    async with running_app(service, None, tmp_path) as (_app, client):
        response = await client.post("/api/v1/stop", headers=AUTH)
        assert response.status_code == 403
        assert "without an API token" in response.json()["detail"]
        assert (await client.get("/api/v1/config")).status_code == 200


@pytest.mark.parametrize(
    "path",
    [
        *("/api/v1/health", "/api/v1/ready", "/api/v1/state", "/api/v1/config", "/api/v1/erl"),
        *("/metrics", "/docs", "/redoc"),
    ],
)
async def test_reads_need_no_token(client: httpx.AsyncClient, path: str) -> None:
    response = await client.get(path)
    # A service that never started has no cycle: health and ready answer, with 503.
    expected = 503 if path.endswith(("health", "ready")) else 200
    assert response.status_code == expected, response.text


async def test_profiles_are_listed_and_validated(tmp_path: Path, service: GatewayService) -> None:
    (tmp_path / "broken.toml").write_text('name = "broken"\n[crane]\nm2 = -1\n', encoding="utf-8")
    (tmp_path / "notes.txt").write_text("not a profile", encoding="utf-8")
    async with running_app(service, TOKEN, tmp_path) as (_app, client):
        assert (await client.get("/api/v1/profiles")).json() == {"names": ["broken", "rig"]}
        rig = await client.get("/api/v1/profiles/rig")
        assert rig.status_code == 200 and rig.json()["crane"]["m2"] == 5.5
        broken = await client.get("/api/v1/profiles/broken")
        assert broken.status_code == 422
        assert broken.json()["detail"][0]["msg"].startswith("crane.")
        assert (await client.get("/api/v1/profiles/missing")).status_code == 404
        for name in ("..%2Frig", "%2E%2E", ".hidden", "rig.toml%00", "..%5Crig"):
            response = await client.get(f"/api/v1/profiles/{name}")
            assert response.status_code in (404, 422), (name, response.status_code)
