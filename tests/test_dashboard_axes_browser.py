"""The dashboard of a crane with further axes, in headless Chromium against a real gateway.

The gateway runs a profile with further travel axes against the soft-PLC (`crane-sim` in
its own process, on the same profile) and its app is served by uvicorn on a loopback port:
the two-axis lab profile (bridge on zv-zv), and the three-axis test profile, the lab rig
with a "gantry" beside the bridge. The page must title the trolley's displays "Trolley",
give each further axis, in the gateway's order, a block of its own (state, fault, refusal,
setpoint; method and state code in the engineer view) and plot its speed and swing from
its own samples. The one-axis page (no titles, no axis blocks or plots) is checked in
tests/test_dashboard_browser.py.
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
from gateway.demo.runner import clear_start_up_fault, point_at
from gateway.demo.simulator import SimulatorProcess
from gateway.service import GatewayService
from tests.api_support import LAB_RIG_2AXIS, TOKEN
from tests.hil_support import wait_until
from tests.sim_support import REPO
from tests.test_dashboard_browser import ARTIFACTS, page, relax_supervision, text_of, until

pytestmark = [pytest.mark.hil, pytest.mark.browser]

__all__ = ["page"]  # the one-axis module's page fixture, on this module's ``served``
CRANES = {
    "two-axis": LAB_RIG_2AXIS,
    "three-axis": REPO / "tests" / "profiles" / "three-axis-modbus.toml",
}


def crane_profile(crane: str, folder: Path) -> Path:
    """The crane's profile with its bridge on zv-zv and its supervision relaxed as in the
    one-axis module (a busy machine, not the page); pointed at the soft-PLC once that has
    bound its port."""
    document = tomlkit.parse(CRANES[crane].read_text(encoding="utf-8"))
    document["bridge"]["shaping"]["method"] = "zv-zv"  # type: ignore[index]
    target = folder / f"{crane}.toml"
    target.write_text(tomlkit.dumps(document), encoding="utf-8")
    relax_supervision(target)
    return target


@pytest.fixture(scope="module", params=list(CRANES))
def served(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[SimpleNamespace, str]]:
    """Soft-PLC process + the gateway on the same profile + its app on 127.0.0.1:0."""
    folder = tmp_path_factory.mktemp(f"dashboard-{request.param}")
    profile = crane_profile(request.param, folder)
    plc = SimulatorProcess(
        profile, folder / "recording.csv", modbus_port=0, log=folder / "crane-sim.log"
    )
    plc.start()
    try:
        assert plc.modbus_port  # the port crane-sim bound and announced
        point_at(profile, "modbus", plc.modbus_port)
        yield from _gateway(folder, profile, plc)
    finally:
        plc.close()


def _gateway(
    workdir: Path, profile: Path, plc: SimulatorProcess
) -> Iterator[tuple[SimpleNamespace, str]]:
    """The gateway on ``plc`` and its app; the soft-PLC is stopped by the caller even when
    this fails (a profile that does not load, a cycle that does not start)."""
    service = GatewayService(profile)
    try:
        service.start()
        wait_until(lambda: service.snapshot().link.state == "connected", 15, "the PLC link")
        clear_start_up_fault(service)
        wait_until(lambda: idle(service), 15, "idle")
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


def at_rest(service: GatewayService) -> None:
    """Idle, or back to idle through a reset if a stall on this busy machine latched a fault."""
    if not idle(service):
        service.request_reset()
        wait_until(lambda: idle(service), 30, "idle after a reset")


def state_of(selector: str) -> str:
    return f"document.querySelector('{selector}')?.dataset.state"


def samples_of(plot: str) -> str:
    return f"Number(document.querySelector('{plot}')?.dataset.samples)"


def ids_in(page, container: str) -> list[str]:
    ids: list[str] = page.eval_on_selector_all(
        f"{container} > *", "blocks => blocks.map(b => b.id)"
    )
    return ids


def test_the_bridge_is_shown_beside_the_trolley(served: tuple[SimpleNamespace, str], page) -> None:
    rig, _url = served
    page, log = page
    at_rest(rig.service)
    until(page, log, "document.querySelector('#bridge-status')?.hidden === false", 60)
    assert page.is_visible("#trolley-title") and page.inner_text("#trolley-title") == "Trolley"
    assert page.inner_text("#bridge-status h3") == "Bridge"
    until(page, log, f"{state_of('#st-bridge-state')} === 'IDLE'")
    assert page.inner_text("#st-bridge-state") == "Ready, at rest"
    assert page.inner_text("#st-bridge-fault") == "none"
    assert page.inner_text("#st-bridge-refusal") == "—"
    assert page.inner_text("#st-bridge-setpoint") == "0.000 / 0.000 m/s"
    # The bridge's speed plot, fed by the samples' bridge entries, in the operator view.
    until(page, log, f"{samples_of('#plot-bridge-velocity')} > 20", 60)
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


@pytest.mark.parametrize("served", ["three-axis"], indirect=True)
def test_a_third_axis_gets_its_own_block_and_plots(
    served: tuple[SimpleNamespace, str], page
) -> None:
    """The gantry, which no page file names: its block and plots after the bridge's, and
    its own samples in them (it moves while the trolley and the bridge stand still)."""
    rig, _url = served
    page, log = page
    at_rest(rig.service)
    until(page, log, "document.querySelector('#gantry-status')?.hidden === false", 60)
    assert ids_in(page, "#axes-status") == ["bridge-status", "gantry-status"]
    assert ids_in(page, "#axes-plots") == ["bridge-plots", "gantry-plots"]
    assert page.inner_text("#gantry-status h3") == "Gantry"
    until(page, log, f"{state_of('#st-gantry-state')} === 'IDLE'")
    assert page.inner_text("#st-gantry-state") == "Ready, at rest"
    assert page.inner_text("#st-gantry-fault") == "none"
    assert page.inner_text("#st-gantry-refusal") == "—"
    assert page.inner_text("#st-gantry-setpoint") == "0.000 / 0.000 m/s"
    until(page, log, f"{samples_of('#plot-gantry-velocity')} > 20", 60)
    page.wait_for_selector("#plot-gantry-velocity canvas", state="attached")
    # The history on open has the gantry's samples too, not only what came after it: each
    # sample the window holds (none is a hole here) carries the gantry's numbers.
    held = page.eval_on_selector("#plot-gantry-velocity", "e => ({ ...e.dataset })")
    trolley = page.eval_on_selector("#plot-velocity", "e => ({ ...e.dataset })")
    assert int(trolley["backfill"]) > 20, trolley
    assert trolley["gaps"] == "0" and held["held"] == held["samples"], (held, trolley)
    assert page.is_visible("#gantry-plots")
    assert "Gantry speed" in page.inner_text("#gantry-plots h3")

    rig.plc.operate("press_forward", axis="gantry")
    try:
        until(page, log, f"Number({text_of('#now-gantry-setpoint')}) > 0.05", 30)
        until(page, log, f"{text_of('#st-gantry-state')}.startsWith('Moving forward')")
        until(page, log, f"Number({text_of('#now-gantry-speed')}) > 0.05")
        # The other axes' readouts come from their own samples: they stand still.
        assert page.inner_text("#now-setpoint") == "0.000"
        assert page.inner_text("#now-bridge-setpoint") == "0.000"
        assert page.get_attribute("#st-bridge-state", "data-state") == "IDLE"
        assert page.get_attribute("#st-state", "data-state") == "IDLE"
    finally:
        rig.plc.operate("release_forward", axis="gantry")
    until(page, log, f"{state_of('#st-gantry-state')} === 'IDLE'", 30)

    page.click("#btn-view")
    page.wait_for_selector("#plot-gantry-swing canvas", state="visible")
    assert page.inner_text("#st-gantry-method") == "erl"
    assert page.inner_text("#st-gantry-state-code") == f"IDLE ({int(GatewayState.IDLE)})"
    assert "Gantry swing" in page.inner_text("#gantry-plots .eng h3")
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=ARTIFACTS / "dashboard-three-axis.png", full_page=True)
    log.check()
