"""A site of several cranes behind one API: each request reaches its crane's own app.

In memory (httpx's ASGI transport): the cranes' services are real but never started, which
is all routing, access and audit need. Two cranes of different geometry, the lab rig and
the industrial example, so that an answer from the wrong crane shows.
"""

from __future__ import annotations

import shutil
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest

from gateway.api import admission
from gateway.api.access import SiteAccess
from gateway.api.app import create_crane_app
from gateway.api.site_app import SiteApp
from gateway.api.site_index import create_site_index
from gateway.audit import read_audit
from gateway.service import GatewayService
from tests.api_support import AUTH, TOKEN
from tests.sim_support import LAB_RIG_MODBUS, REPO

INDUSTRIAL = REPO / "plc_profiles" / "industrial-example-modbus.toml"


def _services(folder: Path, names: dict[str, Path]) -> dict[str, GatewayService]:
    services = {}
    for name, source in names.items():
        (folder / name).mkdir()
        copy = folder / name / source.name
        shutil.copy(source, copy)
        services[name] = GatewayService(copy)
    return services


def _site(folder: Path, services: dict[str, GatewayService]) -> tuple[SiteApp, Path]:
    audit = folder / "audit.jsonl"
    access = SiteAccess.open(TOKEN, None, audit)
    several = len(services) > 1
    apps = {
        name: create_crane_app(service, folder, access, crane=name if several else "")
        for name, service in services.items()
    }
    return SiteApp(apps, create_site_index(services)), audit


@pytest.fixture
async def site(tmp_path: Path) -> AsyncIterator[tuple[httpx.AsyncClient, Path]]:
    services = _services(tmp_path, {"bay-1": LAB_RIG_MODBUS, "bay-2": INDUSTRIAL})
    app, audit = _site(tmp_path, services)
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as client:
        yield client, audit


async def test_each_crane_answers_under_its_name_with_its_own_profile(
    site: tuple[httpx.AsyncClient, Path],
) -> None:
    client, _audit = site
    one = (await client.get("/api/v1/cranes/bay-1/state")).json()
    two = (await client.get("/api/v1/cranes/bay-2/state")).json()
    assert one["profile"] == "lab-rig-modbus"
    assert two["profile"] == "industrial-example-modbus"
    # the page prefix reaches the same crane (the dashboard asks api/v1/... relative to it)
    page_api = (await client.get("/cranes/bay-2/api/v1/state")).json()
    assert page_api["profile"] == "industrial-example-modbus"
    page = await client.get("/cranes/bay-1/")
    assert page.status_code == 200 and "dashboard/main.js" in page.text


async def test_the_site_lists_every_crane_with_its_state_causes_and_links(
    site: tuple[httpx.AsyncClient, Path],
) -> None:
    client, _audit = site
    cranes = (await client.get("/api/v1/cranes")).json()
    assert [crane["name"] for crane in cranes] == ["bay-1", "bay-2"]
    assert [crane["profile"] for crane in cranes] == ["lab-rig-modbus", "industrial-example-modbus"]
    for crane in cranes:
        assert crane["state"] == "DISABLED" and not crane["cycle_alive"] and not crane["ready"]
        assert "control cycle not running" in crane["reasons"][0]
        assert crane["present"] == []
        assert crane["api"] == f"/api/v1/cranes/{crane['name']}"
        assert crane["page"] == f"/cranes/{crane['name']}/"
    page = await client.get("/")
    assert page.status_code == 200 and "site/site.js" in page.text
    assert "default-src 'self'" in page.headers["content-security-policy"]
    script = await client.get("/site/site.js")
    assert script.status_code == 200 and "api/v1/cranes" in script.text


@pytest.mark.parametrize("path", ["/api/v1/state", "/api/v1/health", "/metrics"])
async def test_a_one_crane_route_on_a_larger_site_is_a_404_naming_the_crane_routes(
    site: tuple[httpx.AsyncClient, Path], path: str
) -> None:
    client, _audit = site
    answer = await client.get(path)
    assert answer.status_code == 404
    detail = answer.json()["detail"]
    assert "/api/v1/cranes/{name}" in detail and "bay-1" in detail and "bay-2" in detail


async def test_an_unknown_crane_is_named_and_a_page_without_its_slash_is_redirected(
    site: tuple[httpx.AsyncClient, Path],
) -> None:
    client, _audit = site
    unknown = await client.get("/api/v1/cranes/bay-9/state")
    assert unknown.status_code == 404 and "bay-9" in unknown.json()["detail"]
    assert "bay-1, bay-2" in unknown.json()["detail"]
    bare = await client.get("/cranes/bay-2")
    assert bare.status_code == 308 and bare.headers["location"] == "/cranes/bay-2/"


async def test_a_command_to_one_crane_is_checked_by_the_site_token_and_audited_naming_it(
    site: tuple[httpx.AsyncClient, Path],
) -> None:
    """Stop reaches bay-2 only (its cycle is not running here: 503), with the site's one
    token; the site's one audit log names the crane. Without the token: 401, audited."""
    client, audit = site
    refused = await client.post("/api/v1/cranes/bay-1/stop")
    assert refused.status_code == 401
    stop = await client.post("/api/v1/cranes/bay-2/stop", headers=AUTH)
    assert stop.status_code == 503, stop.text
    records = read_audit(audit)
    assert {(r.crane, r.action, r.outcome) for r in records} >= {
        ("bay-1", "stop", "refused"),
        ("bay-2", "stop", "intent"),
        ("bay-2", "stop", "refused"),
    }
    assert all(r.crane in ("bay-1", "bay-2") for r in records)


async def test_a_site_of_one_crane_answers_today_s_routes_and_its_named_ones(
    tmp_path: Path,
) -> None:
    services = _services(tmp_path, {"bay-2": INDUSTRIAL})
    app, audit = _site(tmp_path, services)
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as client:
        plain = (await client.get("/api/v1/state")).json()
        named = (await client.get("/api/v1/cranes/bay-2/state")).json()
        page = await client.get("/")
        listed = (await client.get("/api/v1/cranes")).json()
        await client.post("/api/v1/stop", headers=AUTH)
    assert plain["profile"] == named["profile"] == "industrial-example-modbus"
    assert "dashboard/main.js" in page.text  # the crane's own dashboard, not the site page
    assert [crane["name"] for crane in listed] == ["bay-2"]
    assert {record.crane for record in read_audit(audit)} == {""}  # as a one-crane gateway


@pytest.mark.parametrize(
    ("method", "path", "reserved"),
    [
        ("POST", "/api/v1/cranes/bay-1/stop", True),
        ("GET", "/api/v1/cranes/bay-1/health", True),
        ("POST", "/cranes/bay-1/api/v1/stop", True),  # the dashboard's stop button
        ("POST", "/api/v1/cranes/bay-1/reset", False),
        ("GET", "/api/v1/cranes", False),
    ],
)
def test_a_crane_s_stop_and_health_pass_the_admission_and_the_stop_door(
    method: str, path: str, reserved: bool
) -> None:
    assert admission.reserved({"method": method, "path": path}) is reserved
