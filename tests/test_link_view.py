"""The PLC link as the operator sees it: its condition, since when, and its colour.

Snapshots of a never-started service, changed as a running cycle changes them (the
process running, the connection state, the latched fault, the error counters), observed
in virtual time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.link_view import LinkTracker
from gateway.service import ServiceSnapshot
from tests.api_support import offline_service, running_app

LOST = {
    "state": GatewayState.FAULT,
    "fault": FaultCode.LINK_LOST,
    "fault_text": FAULT_TEXT[FaultCode.LINK_LOST],
}


def running(
    base: ServiceSnapshot, link: str, requests: int = 0, errors: int = 0, **status: Any
) -> ServiceSnapshot:
    counters = {"state": link, "requests": requests, "errors": errors}
    return base.model_copy(
        update={
            "process": base.process.model_copy(update={"running": True}),
            "link": base.link.model_copy(update=counters),
            "supervisor": base.supervisor.model_copy(update=status),
        }
    )


@pytest.fixture
def base(tmp_path: Path) -> ServiceSnapshot:
    return offline_service(tmp_path).snapshot()


def test_a_link_back_under_a_latched_fault_is_not_shown_as_plainly_connected(
    base: ServiceSnapshot,
) -> None:
    clock = [100.0]
    tracker = LinkTracker(clock=lambda: clock[0])
    seen = []
    for t, snapshot in [
        (100.0, running(base, "connecting")),
        (101.0, running(base, "connected", state=GatewayState.IDLE)),
        (130.0, running(base, "disconnected", **LOST)),
        (130.5, running(base, "connecting", **LOST)),  # retrying: still lost, since 130
        (132.0, running(base, "connected", **LOST)),
        (140.0, running(base, "connected", state=GatewayState.IDLE)),  # reset
    ]:
        clock[0] = t
        view = tracker.observe(snapshot)
        seen.append((view.condition, view.since, view.level))
    assert seen == [
        ("connecting", None, "warn"),
        ("connected", 101.0, "ok"),
        ("lost", 130.0, "bad"),
        ("lost", 130.0, "bad"),
        ("connected_fault_latched", 132.0, "warn"),
        ("connected", 140.0, "ok"),
    ]


def test_a_connection_whose_requests_all_fail_is_failing(base: ServiceSnapshot) -> None:
    clock = [0.0]
    tracker = LinkTracker(clock=lambda: clock[0])
    assert tracker.observe(running(base, "connected", 100, 3)).condition == "connected"
    # One late answer among good ones: a busy host, not a failing link.
    assert tracker.observe(running(base, "connected", 106, 4)).condition == "connected"
    clock[0] = 1.0
    failing = tracker.observe(running(base, "connected", 112, 10, **LOST))
    assert (failing.condition, failing.since, failing.level) == ("failing", 1.0, "bad")
    # No request between two observations (a GET state right after a poll): as it was.
    assert tracker.observe(running(base, "connected", 112, 10, **LOST)).condition == "failing"
    clock[0] = 2.0
    after = tracker.observe(running(base, "connected", 118, 11, **LOST))
    assert (after.condition, after.since) == ("connected_fault_latched", 2.0)


def test_no_cycle_is_no_link(base: ServiceSnapshot) -> None:
    view = LinkTracker().observe(base)  # the service never started its cycle process
    assert (view.condition, view.level) == ("no_cycle", "bad")


async def test_get_state_carries_the_link_view(tmp_path: Path) -> None:
    service = offline_service(tmp_path)
    async with running_app(service, None, tmp_path) as (_app, client):
        state = (await client.get("/api/v1/state")).json()
    assert state["link_view"]["condition"] == "no_cycle"
    assert state["link"]["state"] == "disconnected"  # the counters' model as before
