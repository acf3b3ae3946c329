"""/docs (Swagger UI) and /redoc (ReDoc) render offline, in Chromium, under their CSP.

The app is served by uvicorn on 127.0.0.1 (its service never started: the pages and
/openapi.json need no crane). Each page must list the API's operations, rendered from the
vendored bundles, with no request to any other host (every URL the browser asked for is
recorded), no console error (a CSP violation is one) and no page error.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from gateway.api.app import create_app
from gateway.api.docs import REDOC_JS, SWAGGER_CSS, SWAGGER_JS
from gateway.api.server import ApiServer
from tests.api_support import offline_service
from tests.browser_support import chromium_page

pytestmark = [pytest.mark.browser]


@pytest.fixture(scope="module")
def docs_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    folder = tmp_path_factory.mktemp("docs")
    server = ApiServer(create_app(offline_service(folder), None, folder), "127.0.0.1", 0)
    thread = threading.Thread(target=asyncio.run, args=(server.serve(),), daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.server.started:
        assert time.monotonic() < deadline, "uvicorn to serve"
        time.sleep(0.02)
    try:
        yield server.url
    finally:
        server.request_exit()
        thread.join(10)


def test_pages_name_only_vendored_assets_and_a_strict_policy(docs_url: str) -> None:
    with httpx.Client(base_url=docs_url, timeout=10) as client:
        swagger, redoc = client.get("/docs"), client.get("/redoc")
        again = client.get("/redoc")
        for asset in (SWAGGER_JS, SWAGGER_CSS, REDOC_JS):
            response = client.get(asset)
            assert response.status_code == 200 and len(response.content) > 100_000, asset
    for page in (swagger, redoc):
        assert page.status_code == 200 and "http" not in page.text.replace(docs_url, "")
        policy = page.headers["content-security-policy"]
        assert "unsafe-inline" not in policy and "unsafe-eval" not in policy, policy
        assert "script-src 'self'" in policy and "connect-src 'self'" in policy
    nonce = redoc.headers["content-security-policy"].split("'nonce-")[1].split("'")[0]
    assert f'nonce="{nonce}"' in redoc.text, "the page's ReDoc element carries the nonce"
    assert nonce not in again.headers["content-security-policy"], "a fresh nonce per answer"


def test_swagger_ui_and_redoc_render_every_operation_offline(docs_url: str, tmp_path: Path) -> None:
    operations = httpx.get(f"{docs_url}/openapi.json", timeout=10).json()["paths"]
    count = sum(len(methods) for methods in operations.values())
    with chromium_page(docs_url, tmp_path / "chromium") as (page, log):
        started = time.monotonic()
        page.goto(f"{docs_url}/docs")
        page.wait_for_selector(".opblock-summary-path")
        page.wait_for_function(f"() => document.querySelectorAll('.opblock').length === {count}")
        swagger_s = time.monotonic() - started
        shown = page.locator(".opblock-summary-path").all_inner_texts()
        assert "/api/v1/ready" in {text.strip().replace("\u200b", "") for text in shown}

        started = time.monotonic()
        page.goto(f"{docs_url}/redoc")
        # ReDoc's side menu: one entry per operation, by its summary, under its tag.
        page.wait_for_function(
            f"() => document.querySelectorAll('[role=menuitem] label').length >= {count}"
        )
        redoc_s = time.monotonic() - started
        menu = page.locator("[role=menuitem] label").all_inner_texts()
        assert any("Ready" in text for text in menu), menu
        print(f"\nrendered {count} operations: /docs {swagger_s:.1f} s, /redoc {redoc_s:.1f} s")
        print("requests:", *log.urls, sep="\n  ")
        log.check()
