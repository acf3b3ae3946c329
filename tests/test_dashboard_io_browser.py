"""The dashboard's live I/O page in a real browser against a real gateway and the
soft-PLC: polled only in the engineer view, every tag shown, a press on the pendant seen.

The rig is test_dashboard_browser's (crane-sim in its own process, the gateway service,
the app under uvicorn on an ephemeral loopback port, supervision relaxed for a busy host);
Chromium is browser_support's.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from gateway.demo.runner import DemoRig
from tests.browser_support import chromium_page
from tests.hil_support import wait_until
from tests.test_dashboard_browser import Api, idle, relax_supervision

pytestmark = [pytest.mark.hil, pytest.mark.browser]

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
ROW = "#io-tables tr[data-direction='{}'][data-signal='{}']"
VALUE_CELL = 6  # Signal, Dir, Table, Address, Type, Raw, Value, ...


def io_requests(urls: list[str]) -> int:
    return sum(url.endswith("/api/v1/io") for url in urls)


def test_the_io_page_shows_the_inputs_live_in_the_engineer_view(tmp_path: Path) -> None:
    workdir = tmp_path / "rig"
    workdir.mkdir()
    rig = DemoRig("modbus", workdir)
    relax_supervision(rig.profile)
    with rig:
        served = Api(rig, workdir)
        served.start()
        try:
            wait_until(lambda: idle(rig), 15, "the gateway to connect and be idle")
            print(f"crane-sim on 127.0.0.1:{rig.port}, gateway on {served.url}")
            with chromium_page(served.url, tmp_path / "chromium") as (page, log):
                page.goto(served.url + "/", wait_until="commit")
                page.wait_for_function(
                    "() => document.querySelector('#events-note').textContent !== 'Loading…'"
                )
                time.sleep(1.5)  # three of the page's I/O polls, had it been polling
                assert io_requests(log.urls) == 0, "polled in the operator view"
                assert not page.is_visible("#io-panel")
                page.click("#btn-view")
                page.wait_for_function(
                    "() => document.querySelectorAll('#io-tables tr[data-signal]').length > 20"
                )
                estop = ROW.format("input", "estop_ok")
                assert page.get_attribute(estop, "data-quality") == "good"
                assert "good" in page.inner_text(f"{estop} .io-quality")
                rig.sim.operate("press_forward")
                forward = ROW.format("input", "forward")
                page.wait_for_function(
                    f'() => document.querySelector("{forward}")'
                    f".cells[{VALUE_CELL}].textContent === 'true'"
                )
                rig.sim.operate("release_forward")
                ARTIFACTS.mkdir(exist_ok=True)
                page.locator("#io-panel").screenshot(path=ARTIFACTS / "dashboard-io.png")
                assert io_requests(log.urls) >= 2
                log.check()
        finally:
            served.stop()
