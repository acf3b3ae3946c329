"""Events: derived from the cycle's snapshots, recorded per REST action, served by seq.

No PLC is needed for these: the snapshots are a never-started service's, changed field by
field as a running cycle would change them, and the REST actions run against that service
(a config change is taken before the cycle starts; a command is refused with 503).
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path
from typing import Any

import pytest

from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.events import EventLog
from gateway.service import ServiceSnapshot
from gateway.state_events import StateEvents
from tests.api_support import AUTH, TOKEN, offline_service, running_app


def changed(snapshot: ServiceSnapshot, link: str | None = None, **status: Any) -> ServiceSnapshot:
    update: dict[str, Any] = {"supervisor": snapshot.supervisor.model_copy(update=status)}
    if link is not None:
        update["link"] = snapshot.link.model_copy(update={"state": link})
    return snapshot.model_copy(update=update)


def fault(code: FaultCode) -> dict[str, Any]:
    return {"state": GatewayState.FAULT, "fault": code, "fault_text": FAULT_TEXT[code]}


def test_each_change_of_the_snapshot_is_one_event_with_who_did_it(tmp_path: Path) -> None:
    base = offline_service(tmp_path).snapshot()
    log = EventLog(clock=lambda: 1000.0)
    watch = StateEvents(log, payload_from_plc=False, transport="modbus")
    idle = changed(base, link="connected", state=GatewayState.IDLE)
    sequence = [
        base,  # DISABLED, link down: the first snapshot tells the state
        idle,  # link up, idle
        idle,  # nothing changed: nothing recorded
        changed(idle, link="disconnected", **fault(FaultCode.LINK_LOST)),
        changed(idle, link="connected", **fault(FaultCode.LINK_LOST)),
        idle,  # the fault cleared without a REST reset: the PLC reset it
        changed(idle, refusal=FaultCode.NOT_ENABLED, refusal_text="remote enable off"),
        idle,
        changed(idle, **fault(FaultCode.ESTOP)),
    ]
    for snapshot in sequence:
        watch.update(snapshot)
    watch.reset_asked("alice")
    watch.payload_asked(1, "alice")
    watch.update(changed(idle, payload_id=1, payload_name="long beam"))
    got = [(e.kind, e.severity, e.text, e.who) for e in log.since().events]
    assert got == [
        ("state", "info", "trolley not ready: remote enable off or e-stop open", "gateway"),
        ("link", "info", "PLC link connected (modbus)", "gateway"),
        ("state", "info", "trolley ready, at rest", "gateway"),
        ("link", "alarm", "PLC link lost", "gateway"),
        ("fault", "alarm", "fault 1: PLC link lost", "gateway"),
        ("state", "info", "trolley stopped: PLC link lost", "gateway"),
        (
            "link",
            "info",
            "PLC link connected (modbus); the fault 'PLC link lost' stays until a reset",
            "gateway",
        ),
        ("reset", "info", "fault 1 reset (PLC link lost)", "plc"),
        ("state", "info", "trolley ready again, at rest", "gateway"),
        ("refusal", "warning", "refusal 13: remote enable off", "gateway"),
        ("refusal", "info", "refusal 13 over (remote enable off)", "gateway"),
        ("fault", "alarm", "fault 3: e-stop opened", "gateway"),
        ("state", "info", "trolley stopped: e-stop opened", "gateway"),
        ("reset", "info", "fault 3 reset (e-stop opened)", "alice"),
        ("state", "info", "trolley ready again, at rest", "gateway"),
        ("payload", "info", "payload 1 'long beam' (was 0)", "alice"),
    ]
    assert [e.seq for e in log.since().events] == list(range(1, len(got) + 1))


def test_the_ring_is_read_after_a_seq_and_keeps_the_newest() -> None:
    log = EventLog(capacity=3)
    for n in range(5):
        log.record("command", "info", f"command {n}", "alice")
    page = log.since()
    assert [e.seq for e in page.events] == [3, 4, 5] and page.next_seq == 6
    assert [e.seq for e in log.since(after=4).events] == [5]
    assert log.since(after=5).events == [] and log.since(after=99).events == []
    assert log.since(after=2**63 - 1).events == []  # any int64 a client sends (schemathesis)
    assert [e.seq for e in log.since(after=0, limit=2).events] == [3, 4]


async def test_rest_actions_are_events_with_the_callers_name(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    service = offline_service(tmp_path)
    caplog.set_level(logging.INFO, logger="gateway.events")
    async with running_app(service, TOKEN, tmp_path) as (_app, client):
        changed = await client.put("/api/v1/config/shaping", json={"method": "zv-zv"}, headers=AUTH)
        assert changed.status_code == 200, changed.text
        refused = await client.post("/api/v1/stop", headers=AUTH)
        assert refused.status_code == 503
        page = (await client.get("/api/v1/events")).json()
        assert (await client.get("/api/v1/events?after=-1")).status_code == 422
        newer = (await client.get(f"/api/v1/events?after={page['events'][-1]['seq']}")).json()
    ours = [e for e in page["events"] if e["kind"] in ("config", "command")]
    assert [(e["kind"], e["severity"], e["who"]) for e in ours] == [
        ("config", "info", "admin"),
        ("command", "warning", "admin"),
    ]
    assert ours[0]["text"] == "config/shaping: shaping.method erl -> zv-zv"
    assert ours[1]["text"] == "stop refused: the control cycle has not started"
    assert page["next_seq"] == page["events"][-1]["seq"] + 1
    assert newer == {"events": [], "next_seq": page["next_seq"]}
    logged = [r for r in caplog.records if r.name == "gateway.events"]
    assert [r.getMessage() for r in logged][-2:] == [
        "config: config/shaping: shaping.method erl -> zv-zv",
        "command: stop refused: the control cycle has not started",
    ]
    assert logged[-1].levelno == logging.WARNING and logged[-1].fields["who"] == "admin"


async def test_a_failing_poll_is_logged_and_the_next_one_taken(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    base = offline_service(tmp_path).snapshot()
    log = EventLog()
    watch = StateEvents(log, payload_from_plc=False, transport="modbus")
    polls = iter([RuntimeError("shared memory gone"), base])

    def read() -> ServiceSnapshot:
        item = next(polls, base)
        if isinstance(item, Exception):
            raise item
        return item

    task = asyncio.create_task(watch.watch(read, period_s=0.001))
    try:
        await asyncio.sleep(0.05)
    finally:
        task.cancel()
    assert [e.data for e in log.since().events] == [
        {"state": "DISABLED", "previous_state": None, "direction": 0}
    ]
    assert "events not derived from this snapshot" in caplog.text


def stalled(snapshot: ServiceSnapshot, text: str) -> ServiceSnapshot:
    """The snapshot while the running cycle is silent, as the service reports it."""
    cycle = snapshot.cycle.model_copy(update={"stalled": True})
    status = fault(FaultCode.CYCLE_STALLED) | {"fault_text": text}
    return changed(snapshot, **status).model_copy(update={"cycle": cycle})


def test_a_stall_reported_while_the_cycle_is_silent_is_over_or_latched_never_reset(
    tmp_path: Path,
) -> None:
    base = offline_service(tmp_path).snapshot()
    log = EventLog(clock=lambda: 1000.0)
    watch = StateEvents(log, payload_from_plc=False, transport="modbus")
    cruising = changed(base, link="connected", state=GatewayState.CRUISING)
    latched = changed(cruising, **fault(FaultCode.CYCLE_STALLED))
    for snapshot in [
        cruising,
        stalled(cruising, "stalled: no cycle for 120 ms"),
        cruising,  # ran again within the PLC's watchdog: nothing latched
        stalled(cruising, "stalled: no cycle for 110 ms"),
        latched,  # ran again after the watchdog: the cycle latched it (no second alarm)
        changed(cruising, state=GatewayState.IDLE),
    ]:
        watch.update(snapshot)
    faults = [
        (e.kind, e.severity, e.text, e.who)
        for e in log.since().events
        if e.kind in ("fault", "reset")
    ]
    assert faults == [
        ("fault", "alarm", "fault 40: stalled: no cycle for 120 ms", "gateway"),
        (
            "fault",
            "info",
            "fault 40 over, the cycle runs again (stalled: no cycle for 120 ms)",
            "gateway",
        ),
        ("fault", "alarm", "fault 40: stalled: no cycle for 110 ms", "gateway"),
        ("reset", "info", f"fault 40 reset ({FAULT_TEXT[FaultCode.CYCLE_STALLED]})", "plc"),
    ]
