"""The dashboard of a two-axis crane, in headless Chromium against a real gateway.

The gateway runs the two-axis lab profile (bridge on zv-zv) against the two-axis soft-PLC
(`crane-sim` in its own process) and its app is served by uvicorn on a loopback port. With
the bridge at rest, the page must
title the trolley's displays "Trolley", show the bridge's state, fault, refusal and setpoint
in a block of its own, and plot the bridge's speed and swing. The one-axis page (no
titles, no bridge block or plots) is checked in tests/test_dashboard_browser.py.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest
import tomlkit

from gateway.api.app import create_app
from gateway.api.server import ApiServer
from gateway.codes import GatewayState
from gateway.demo.runner import clear_start_up_fault
from gateway.service import GatewayService
from tests.api_support import TOKEN, SoftPlcProcess, two_axis_profile_copy
from tests.hil_support import wait_until
from tests.test_dashboard_browser import PLC_HEARTBEAT_TIMEOUT_S, page, text_of, until

pytestmark = [pytest.mark.hil, pytest.mark.browser]

__all__ = ["page"]  # the one-axis module's page fixture, on this module's ``served``
LINK_LOSS_S = 1.0


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[SimpleNamespace, str]]:
    """Soft-PLC process + a two-axis gateway + its app under uvicorn on 127.0.0.1:0."""
    workdir = tmp_path_factory.mktemp("dashboard-2axis")
    plc = SoftPlcProcess(two_axis=True)
    plc.start()
    try:
        yield from _gateway(workdir, plc)
    finally:
        plc.stop()


def _gateway(workdir: Path, plc: SoftPlcProcess) -> Iterator[tuple[SimpleNamespace, str]]:
    """The two-axis gateway on ``plc`` and its app; the soft-PLC is stopped by the caller
    even when this fails (a profile that does not load, a cycle that does not start)."""
    profile = two_axis_profile_copy(workdir, plc.port)
    document = tomlkit.parse(profile.read_text(encoding="utf-8"))
    # As in the one-axis module: heartbeat (and here link) supervision is tested elsewhere,
    # and Chromium on this shared machine has stalled the soft-PLC past both limits.
    document["control"]["plc_heartbeat_timeout_s"] = PLC_HEARTBEAT_TIMEOUT_S  # type: ignore[index]
    document["control"]["link_loss_s"] = LINK_LOSS_S  # type: ignore[index]
    document["control"]["plc_watchdog_s"] = 2 * LINK_LOSS_S  # type: ignore[index]  # a check
    profile.write_text(tomlkit.dumps(document), encoding="utf-8")
    service = GatewayService(profile)
    try:
        service.start()
        wait_until(lambda: service.snapshot().link.state == "connected", 15, "the PLC link")
        clear_start_up_fault(service)
        idle = GatewayState.IDLE
        wait_until(lambda: service.snapshot().supervisor.state is idle, 15, "idle")
        server = ApiServer(create_app(service, TOKEN, workdir), "127.0.0.1", 0)
        thread = threading.Thread(target=asyncio.run, args=(server.serve(),), daemon=True)
        thread.start()
        wait_until(lambda: server.server.started, 10, "uvicorn to serve")
        try:
            yield SimpleNamespace(service=service, plc=plc), server.url
        finally:
            server.request_exit()
            thread.join(10)
    finally:
        service.stop()


def idle(service: GatewayService) -> bool:
    return service.snapshot().supervisor.state is GatewayState.IDLE


def test_a_two_axis_crane_shows_the_bridge_beside_the_trolley(
    served: tuple[SimpleNamespace, str], page
) -> None:
    rig, _url = served
    page, log = page
    if not idle(rig.service):  # a stall on this busy machine latched a fault: reset it
        rig.service.request_reset()
        wait_until(lambda: idle(rig.service), 30, "idle after a reset")
    until(page, log, "!document.querySelector('#bridge-status').hidden", 60)
    assert page.is_visible("#trolley-title") and page.inner_text("#trolley-title") == "Trolley"
    assert page.inner_text("#bridge-status h3") == "Bridge"
    until(page, log, "document.querySelector('#st-bridge-state').dataset.state === 'IDLE'")
    assert page.inner_text("#st-bridge-state") == "Ready, at rest"
    assert page.inner_text("#st-bridge-fault") == "none"
    assert page.inner_text("#st-bridge-refusal") == "—"
    assert page.inner_text("#st-bridge-setpoint") == "0.000 / 0.000 m/s"
    # The bridge's speed plot, fed by the samples' bridge fields, in the operator view.
    until(
        page,
        log,
        "Number(document.querySelector('#plot-bridge-velocity').dataset.samples) > 20",
        60,
    )
    page.wait_for_selector("#plot-bridge-velocity canvas", state="attached")
    assert page.is_visible("#bridge-plots")
    until(page, log, f"{text_of('#now-bridge-setpoint')} === '0.000'")
    assert page.inner_text("#now-bridge-speed") == "0.000"  # at rest
    # The engineer view adds the bridge's method, state code and the swing in its plane.
    assert not page.is_visible("#plot-bridge-swing")
    page.click("#btn-view")
    page.wait_for_selector("#plot-bridge-swing canvas", state="visible")
    assert page.inner_text("#st-bridge-method") == "zv-zv"
    assert page.inner_text("#st-bridge-state-code") == f"IDLE ({int(GatewayState.IDLE)})"
    page.wait_for_selector("#plot-swing canvas", state="visible")  # the trolley's plane
    assert page.inner_text("#swing h3").startswith("Trolley Swing")
    log.check()
