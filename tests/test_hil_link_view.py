"""The PLC link as the operator sees it, against the real soft-PLC and a real gateway.

The gateway reaches the soft-PLC (``crane-sim`` in its own process) through a TCP relay
on loopback that can cut the connection (``tests/tcp_relay.py``); connections opened
after the cut relay normally, so the gateway's reconnect gets through. Before the change
this test pins, GET state said "connected" as soon as the connection was back, under the
latched fault "PLC link lost": the dashboard showed green under red.

The relay runs on this test's event loop, which the app shares: on a loaded host it can
stall past the lab rig's 100 ms link-loss time and latch a link fault of its own. The
gateway's link and heartbeat limits are relaxed as in tests/test_dashboard_browser.py, so
the one loss the test sees is the cut it makes. The soft-PLC keeps its own 200 ms
watchdog; a trip of it during the cut is reset with the link fault, as an operator would.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
import tomlkit

from gateway.codes import FaultCode
from gateway.demo.runner import clear_start_up_fault
from tests.api_support import TOKEN, SoftPlcProcess, profile_copy, running_app, started_service
from tests.sim_support import until
from tests.tcp_relay import TcpRelay

pytestmark = [pytest.mark.hil]
RELAXED_S = 1.0


def relaxed(profile: Path) -> Path:
    document = tomlkit.parse(profile.read_text(encoding="utf-8"))
    control = document["control"]
    control["plc_heartbeat_timeout_s"] = RELAXED_S  # type: ignore[index]
    control["link_loss_s"] = RELAXED_S  # type: ignore[index]
    control["plc_watchdog_s"] = 2 * RELAXED_S  # type: ignore[index]
    profile.write_text(tomlkit.dumps(document), encoding="utf-8")
    return profile


async def test_a_cut_link_reads_lost_then_connected_under_the_fault_then_connected(
    tmp_path: Path,
) -> None:
    plc = SoftPlcProcess()
    await asyncio.to_thread(plc.start)
    relay = TcpRelay(plc.port)
    try:
        profile = relaxed(profile_copy(tmp_path, await relay.start()))
        async with (
            started_service(profile) as service,
            running_app(service, TOKEN, tmp_path) as (app, client),
        ):
            tracker = app.state.api.state_events.link

            def condition() -> str:
                return tracker.latest(service.snapshot()).condition

            await until(lambda: condition() == "connected", 10, "the link connected")
            relay.cut()
            await until(lambda: condition() == "lost", 10, "the link seen lost")
            lost = (await client.get("/api/v1/state")).json()
            assert lost["link_view"]["level"] == "bad" and lost["link_view"]["since"] is not None
            await until(
                lambda: service.snapshot().link.state == "connected", 15, "the gateway reconnected"
            )
            await until(lambda: condition() != "lost", 2, "the watcher to see it")
            back = (await client.get("/api/v1/state")).json()
            # The connection is back, the link fault is latched: amber, not green.
            assert back["link"]["state"] == "connected"
            assert back["supervisor"]["fault"] == FaultCode.LINK_LOST
            assert back["link_view"]["condition"] == "connected_fault_latched", back["link_view"]
            assert back["link_view"]["level"] == "warn"
            assert back["link_view"]["since"] >= lost["link_view"]["since"]
            await asyncio.to_thread(clear_start_up_fault, service)  # the operator's reset
            await until(lambda: condition() == "connected", 5, "connected, fault reset")
            texts = [e["text"] for e in (await client.get("/api/v1/events")).json()["events"]]
            assert any(t.startswith("PLC link lost") for t in texts), texts
            assert "trolley stopped: PLC link lost" in texts, texts
    finally:
        await relay.close()
        await asyncio.to_thread(plc.stop)
