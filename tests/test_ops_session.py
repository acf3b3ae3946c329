"""A scripted session on a real soft-PLC and gateway: what the log, the audit file and the
events endpoint say afterwards.

Three people with tokens of their own (a viewer, an operator, an engineer) change the
shaping method, select a payload, try to stop without the right, stop, reset a drive fault
and try a change the gateway refuses. The gateway logs JSON lines; the test reads them,
the audit file and GET /api/v1/events, and checks each names who did what, with the old
and the new value where there is one.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import TypeVar

import pytest
import tomlkit

from gateway import logs
from gateway.audit import read_audit
from gateway.codes import GatewayState
from gateway.service import GatewayService
from gateway.tokens import Role, add_token
from tests.api_support import (
    SoftPlcProcess,
    gateway_state,
    profile_copy,
    running_app,
    started_service,
)
from tests.sim_support import until

pytestmark = [pytest.mark.hil]

T = TypeVar("T")


@pytest.fixture
def json_log(monkeypatch: pytest.MonkeyPatch) -> Iterator[io.StringIO]:
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    for name in (logs.LEVEL_ENV, logs.FORMAT_ENV):
        monkeypatch.delenv(name, raising=False)
    stream = io.StringIO()
    logs.configure("info", "json", stream)
    yield stream
    root.handlers[:], root.level = handlers, level


async def idle(service: GatewayService) -> None:
    """At rest without a fault: on a loaded host the PLC link can drop now and then (a
    latched LINK_LOST), which a person at the crane would reset; so does this."""
    for _ in range(50):
        if gateway_state(service) is GatewayState.IDLE:
            return
        if gateway_state(service) is GatewayState.FAULT:
            service.request_reset()
        await asyncio.sleep(0.2)
    raise AssertionError(f"gateway not idle: {service.snapshot().supervisor}")


def in_order(expected: list[T], got: list[T]) -> bool:
    """Whether ``expected`` occurs in ``got`` in this order (other items between)."""
    remaining = iter(got)
    return all(item in remaining for item in expected)


def rest_selects_the_payload(profile: Path) -> None:
    """Drop payload_id from the PLC map: then REST selects the payload."""
    document = tomlkit.parse(profile.read_text(encoding="utf-8"))
    entries = document["plc"]["modbus"]["inputs"]["entries"]  # type: ignore[index]
    kept = [entry for entry in entries if entry["signal"] != "payload_id"]  # type: ignore[union-attr]
    document["plc"]["modbus"]["inputs"]["entries"] = kept  # type: ignore[index]
    profile.write_text(tomlkit.dumps(document), encoding="utf-8")


async def test_a_scripted_session_is_logged_audited_and_served_as_events(
    tmp_path: Path, json_log: io.StringIO
) -> None:
    users = tmp_path / "secrets" / "users.json"
    users.parent.mkdir()
    vic, ann, eve = (
        {"Authorization": f"Bearer {add_token(users, name, role)}"}
        for name, role in (("vic", Role.VIEWER), ("ann", Role.OPERATOR), ("eve", Role.ENGINEER))
    )
    audit = tmp_path / "audit.jsonl"
    plc = SoftPlcProcess()
    await asyncio.to_thread(plc.start)
    try:
        profile = profile_copy(tmp_path, plc.port)
        rest_selects_the_payload(profile)
        options = {"users_file": users, "audit_file": audit}
        async with (
            started_service(profile) as service,
            running_app(service, None, tmp_path, **options) as (app, client),
        ):

            def kinds() -> list[tuple[str, str | None]]:
                return [(e.kind, e.who) for e in app.state.api.events.since().events]

            def drive_fault_told() -> bool:
                told = app.state.api.events.since().events
                return any(e.kind == "fault" and e.text.startswith("fault 4:") for e in told)

            await idle(service)
            shaping = await client.put(
                "/api/v1/config/shaping", json={"method": "zv-zv"}, headers=eve
            )
            assert shaping.status_code == 200, shaping.text
            assert (await client.put("/api/v1/payload", json={"id": 1}, headers=ann)).is_success
            await until(lambda: ("payload", "ann") in kinds(), 5, "payload 1 taken")
            assert (await client.post("/api/v1/stop", headers=vic)).status_code == 403
            assert (await client.post("/api/v1/stop", headers=ann)).status_code == 202
            await idle(service)
            await asyncio.to_thread(plc.operate, "drive_fault")
            await until(drive_fault_told, 5, "the drive fault's event")
            await asyncio.to_thread(plc.operate, "drive_fault_clear")
            # The reset's pulse acknowledges the drive at the PLC; the gateway's latch
            # clears once the drive reports no fault (a second press if the first came early).
            for _press in range(5):
                assert (await client.post("/api/v1/reset", headers=ann)).status_code == 202
                with contextlib.suppress(AssertionError):
                    await until(lambda: gateway_state(service) is GatewayState.IDLE, 2, "")
                    break
            assert gateway_state(service) is GatewayState.IDLE
            # The reset's event is derived from the cycle's snapshots (polled every 50 ms):
            # wait for it, so that the script's order is the order the events must show.
            await until(lambda: ("reset", "ann") in kinds(), 5, "the reset's event")
            # m2 is what payload 0's ERL table was solved for: a stale table is refused.
            crane = {**(await client.get("/api/v1/config")).json()["crane"], "m2": 6.0}
            stale = await client.put("/api/v1/config/crane", json=crane, headers=eve)
            assert stale.status_code == 409, stale.text
            served = (await client.get("/api/v1/events")).json()
    finally:
        await asyncio.to_thread(plc.stop)

    # The events: every action with its author, the derived ones by "gateway" or the token.
    events = [(e["kind"], e["severity"], e["who"], e["text"]) for e in served["events"]]
    expected = [
        ("config", "info", "eve", "config/shaping: shaping.method erl -> zv-zv"),
        ("command", "info", "ann", "payload 1 selected (taken at rest)"),
        ("payload", "info", "ann", "payload 1 'short beam' (was 0)"),
        ("command", "warning", "vic", "stop refused: the token 'vic' has the role viewer; "
         "this call needs operator or above"),
        ("command", "info", "ann", "stop requested"),
        ("fault", "alarm", "gateway", "fault 4: drive fault"),
        ("command", "info", "ann", "fault reset requested"),
        ("reset", "info", "ann", "fault 4 reset (drive fault)"),
    ]  # fmt: skip
    assert in_order(expected, events), events
    assert events.index(expected[-1]) < next(
        i for i, e in enumerate(events) if e[3].startswith("config/crane refused: ")
    )
    assert ("link", "info", "gateway", "PLC link connected (modbus)") in events
    assert ("state", "info", "gateway", "trolley stopped: drive fault") in events
    seqs = [e["seq"] for e in served["events"]]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))) and served["next_seq"] == seqs[-1] + 1

    # The log: one JSON object per line; each event once, with its fields.
    lines = [json.loads(line) for line in json_log.getvalue().splitlines()]
    logged = {line["seq"]: line for line in lines if line["logger"] == "gateway.events"}
    assert set(seqs) <= set(logged)
    for event in served["events"]:
        line = logged[event["seq"]]
        assert (line["kind"], line["who"], line["message"]) == (
            event["kind"],
            event["who"],
            f"{event['kind']}: {event['text']}",
        )
        assert (
            line["level"]
            == {"info": "INFO", "warning": "WARNING", "alarm": "ERROR"}[event["severity"]]
        )

    # The audit file: who, role, what, old and new; each outcome after its request's intent
    # (but vic's, refused at the door, unread).
    lines = read_audit(audit)
    intents = [r.request for r in lines if r.outcome == "intent"]
    outcomes = [r for r in lines if r.outcome != "intent"]
    assert [r.request for r in outcomes if r.who != "vic"] == intents
    records = [(r.who, r.role, r.action, r.target, r.outcome, r.old, r.new) for r in outcomes]
    assert records[:5] == [
        ("eve", "engineer", "config/shaping", "shaping.method", "done", "erl", "zv-zv"),
        ("ann", "operator", "payload", "payload", "done", 0, 1),
        ("vic", "viewer", "stop", "stop", "refused", None, None),
        ("ann", "operator", "stop", "stop", "done", "IDLE", None),
        ("ann", "operator", "reset", "reset", "done", "fault 4: drive fault", None),
    ]
    assert records[5][:5] == ("eve", "engineer", "config/crane", "config/crane", "refused")
    assert records[5][6] == crane and len(records) == 6
