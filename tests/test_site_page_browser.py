"""The site page in headless Chromium: every crane listed, each name opening its dashboard.

A site of two cranes of different geometry (the lab rig, the industrial example) served
by uvicorn on a loopback port through the site's dispatcher. Their services are never
started, which the page must show as it is: not ready, the control cycle not running.
The crane's own dashboard, opened from the list under ``/cranes/NAME/``, must ask its API
relative to that prefix and so show that crane's profile, not the other's.
"""

from __future__ import annotations

import asyncio
import shutil
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.api.access import SiteAccess
from gateway.api.app import create_crane_app
from gateway.api.server import ApiServer
from gateway.api.site_app import SiteApp
from gateway.api.site_index import create_site_index
from gateway.service import GatewayService
from tests.api_support import TOKEN
from tests.browser_support import chromium_page
from tests.sim_support import LAB_RIG_MODBUS, REPO, wait_until

pytestmark = [pytest.mark.browser]

CRANES = {
    "bay-1": LAB_RIG_MODBUS,
    "bay-2": REPO / "plc_profiles" / "industrial-example-modbus.toml",
}


@pytest.fixture(scope="module")
def site_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    folder = tmp_path_factory.mktemp("site-page")
    services = {}
    for name, source in CRANES.items():
        (folder / name).mkdir()
        shutil.copy(source, folder / name / source.name)
        services[name] = GatewayService(folder / name / source.name)
    access = SiteAccess.open(TOKEN, None, folder / "audit.jsonl")
    apps = {
        name: create_crane_app(service, folder, access, crane=name)
        for name, service in services.items()
    }
    server = ApiServer(SiteApp(apps, create_site_index(services)), "127.0.0.1", 0)
    thread = threading.Thread(target=asyncio.run, args=(server.serve(),), daemon=True)
    thread.start()
    wait_until(lambda: server.server.started, 10, "uvicorn to serve")
    try:
        yield server.url
    finally:
        server.request_exit()
        thread.join(10)


def test_the_site_page_lists_each_crane_and_opens_its_own_dashboard(
    site_url: str, tmp_path: Path
) -> None:
    with chromium_page(site_url, tmp_path / "chromium") as (page, log):
        page.goto(site_url + "/", wait_until="commit")
        page.wait_for_function(
            "() => document.querySelectorAll('#cranes tbody tr').length === 2", timeout=15_000
        )
        rows = page.eval_on_selector_all(
            "#cranes tbody tr", "rows => rows.map(r => [...r.cells].map(c => c.textContent))"
        )
        assert [row[0] for row in rows] == ["bay-1", "bay-2"]
        for row in rows:
            assert row[1] == "DISABLED" and row[2].startswith("no: control cycle not running")
        assert page.inner_text("#api-badge") == "live"
        before_click = len(log.asked_by)
        page.click("text=bay-2")
        page.wait_for_url(f"{site_url}/cranes/bay-2/")
        page.wait_for_function(
            "() => document.querySelector('#profile-name').textContent.includes('industrial')",
            timeout=15_000,
        )
        assert "lab-rig" not in page.inner_text("#profile-name")
        crane_page = f"{site_url}/cranes/bay-2/"
        asked = [
            url
            for url, document in log.asked_by[before_click:]
            if "/api/v1/" in url and document.startswith(crane_page)
        ]
        assert asked and all(url.startswith(f"{crane_page}api/v1/") for url in asked), asked
        log.check()
