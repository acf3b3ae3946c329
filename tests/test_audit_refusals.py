"""Every refusal audited, whoever refuses, and nothing echoed beyond a short prefix.

The app in process on a gateway service that is never started (no cycle, no PLC): its
refusals come from the guard (401, 403, 413), from FastAPI's validation of the body before
any route runs (NaN, Infinity, an unknown field, a cross-field check, a 4 000-digit
number), from the routes (409, 503) and from a save that fails (500). Each answer's
``X-Request-Id`` must name the audit lines of that request: an intent before its outcome
where the body was read, the outcome with the status, the field and the reason.
"""

from __future__ import annotations

import json
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest

from gateway.api.audit_door import REQUEST_ID_HEADER
from gateway.api.guard import MAX_BODY_BYTES
from gateway.audit import AuditLog, AuditRecord, handling, read_audit
from gateway.echo import ECHO_CHARS, clip, clip_message, clip_text
from gateway.tokens import Identity, Role
from tests.api_support import AUTH, TOKEN, offline_service, running_app
from tests.fault_matrix_table import ROWS_KEY, Row

HEADERS = {**AUTH, "Content-Type": "application/json"}
ID_HEADER = REQUEST_ID_HEADER.decode()
DIGITS = "9" * 4000


@pytest.fixture
def audit(tmp_path: Path) -> Path:
    return tmp_path / "audit.jsonl"


@pytest.fixture
async def client(tmp_path: Path, audit: Path) -> AsyncIterator[httpx.AsyncClient]:
    service = offline_service(tmp_path)
    async with running_app(service, TOKEN, tmp_path, audit_file=audit) as (_app, client):
        yield client


def lines_of(audit: Path, answer: httpx.Response) -> list[AuditRecord]:
    request = answer.headers[ID_HEADER]
    return [r for r in read_audit(audit) if r.request == request]


FIELD_LEVEL = [
    pytest.param("inverter", b'{"hz_per_mps": NaN}', "hz_per_mps", "finite", id="nan"),
    pytest.param("inverter", b'{"hz_per_mps": Infinity}', "hz_per_mps", "finite", id="infinity"),
    pytest.param("shaping", b'{"method": "erl", "bogus": 1}', "bogus", "Extra", id="unknown"),
    pytest.param(
        "control",
        b'{"link_loss_s": 0.5, "plc_watchdog_s": 0.2}',
        "link_loss_s",
        "shorter than plc_watchdog_s",
        id="link-loss-vs-watchdog",
    ),
    pytest.param(
        "inverter", f'{{"hz_per_mps": {DIGITS}}}'.encode(), "hz_per_mps", "number", id="digits"
    ),
]


@pytest.mark.parametrize(("section", "body", "field", "says"), FIELD_LEVEL)
async def test_a_field_level_422_has_an_intent_and_a_refusal_naming_the_field(
    client: httpx.AsyncClient, audit: Path, section: str, body: bytes, field: str, says: str
) -> None:
    answer = await client.put(f"/api/v1/config/{section}", content=body, headers=HEADERS)
    assert answer.status_code == 422, answer.text
    intent, refusal = lines_of(audit, answer)
    assert (intent.outcome, intent.who, intent.action) == ("intent", "admin", f"config/{section}")
    assert isinstance(intent.new, str) and intent.new.startswith(body[:20].decode())
    assert (refusal.outcome, refusal.status, refusal.field) == ("refused", 422, field)
    assert says in refusal.detail
    assert intent.time <= refusal.time


async def test_a_4000_digit_number_is_echoed_as_a_prefix_and_its_length(
    client: httpx.AsyncClient, audit: Path
) -> None:
    body = f'{{"hz_per_mps": {DIGITS}}}'.encode()
    answer = await client.put("/api/v1/config/inverter", content=body, headers=HEADERS)
    [error] = answer.json()["detail"]
    assert error["input"] == f"{DIGITS[:ECHO_CHARS]}…(4000 chars)"
    assert len(answer.content) < 300, len(answer.content)
    intent, refusal = lines_of(audit, answer)
    assert refusal.new == error["input"]
    assert intent.new == f"{body[:ECHO_CHARS].decode()}…({len(body)} bytes)"
    assert max(len(r.model_dump_json()) for r in read_audit(audit)) < 500


async def test_refusals_at_the_door_are_one_line_each(
    client: httpx.AsyncClient, audit: Path
) -> None:
    no_token = await client.post("/api/v1/stop")
    wrong = await client.post("/api/v1/stop", headers={"Authorization": "Bearer " + "x" * 40})
    large = await client.put(
        "/api/v1/config/shaping",
        content=b"{}",
        headers={**HEADERS, "Content-Length": str(MAX_BODY_BYTES + 1)},
    )
    assert [a.status_code for a in (no_token, wrong, large)] == [401, 401, 413]
    [first], [second], [third] = (lines_of(audit, a) for a in (no_token, wrong, large))
    assert (first.who, first.role, first.outcome, first.status) == (
        "anonymous",
        "none",
        "refused",
        401,
    )
    assert "Authorization: Bearer" in first.detail
    assert (second.outcome, second.detail) == ("refused", "wrong API token")
    assert (third.who, third.outcome, third.status) == ("admin", "refused", 413)
    assert f"over {MAX_BODY_BYTES} bytes" in third.detail


async def test_route_refusals_and_a_failed_save_each_follow_their_intent(
    client: httpx.AsyncClient, audit: Path, tmp_path: Path
) -> None:
    stop = await client.post("/api/v1/stop", headers=AUTH)  # no cycle: 503
    payload = await client.put("/api/v1/payload", json={"id": 1}, headers=AUTH)  # PLC's: 409
    # A profile that has become a folder can be neither read nor written: 500, not saved.
    profile = tmp_path / "rig.toml"
    text = profile.read_text(encoding="utf-8")
    profile.unlink()
    profile.mkdir()
    try:
        failed = await client.put("/api/v1/config/shaping", json={"method": "zv-zv"}, headers=AUTH)
    finally:
        profile.rmdir()
        profile.write_text(text, encoding="utf-8")
    assert [a.status_code for a in (stop, payload, failed)] == [503, 409, 500], failed.text
    for answer, outcome in ((stop, "refused"), (payload, "refused"), (failed, "failed")):
        intent, end = lines_of(audit, answer)
        assert (intent.outcome, end.outcome, end.status) == ("intent", outcome, answer.status_code)
        assert end.detail == clip_message(answer.json()["detail"])  # a long path clipped too


async def test_every_answer_of_a_mixed_session_is_audited_under_its_id(
    client: httpx.AsyncClient, audit: Path, pytestconfig: pytest.Config
) -> None:
    """The fault matrix's row: refusals of each kind, and changes, all accounted for."""
    answers = [
        await client.post("/api/v1/stop"),
        await client.post("/api/v1/stop", headers=AUTH),
        await client.put("/api/v1/config/shaping", json={"method": "zv-zv"}, headers=AUTH),
        await client.put("/api/v1/config/shaping", json={"method": "erl"}, headers=AUTH),
    ]
    for case in FIELD_LEVEL:
        section, body = str(case.values[0]), case.values[1]
        assert isinstance(body, bytes)
        answers.append(await client.put(f"/api/v1/config/{section}", content=body, headers=HEADERS))
    records = read_audit(audit)
    outcomes = {(r.request, r.status) for r in records if r.outcome != "intent"}
    unaudited = [a for a in answers if (a.headers[ID_HEADER], a.status_code) not in outcomes]
    changes = [r for r in records if r.outcome == "done"]
    refused = [a for a in answers if a.status_code >= 400]
    largest = max(len(a.content) for a in refused)
    assert not unaudited and len(changes) == 2
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row(
            case=f"6/7: refusals at the door, in the body, in the route (x{len(refused)})",
            transport="http",
            expected="each audited; echo <= 64 chars",
            observed=f"{len(unaudited)} unaudited; largest 422 {largest} B",
            time_to_fault_ms=None,
            bound_ms=None,
            safe_outputs=None,
            recovered=True,
        )
    )


def test_a_request_outside_http_writes_its_intent_and_fails_if_the_block_raises(
    tmp_path: Path,
) -> None:
    audit = AuditLog(tmp_path / "audit.jsonl")
    who = Identity("eve", Role.ENGINEER)
    with pytest.raises(RuntimeError), audit.request(who, "erl/jobs/j1/apply"):
        raise RuntimeError("the cycle could not take the change")
    intent, failed = read_audit(audit.path)
    assert (intent.outcome, failed.outcome, intent.request) == ("intent", "failed", failed.request)
    assert "RuntimeError" in failed.detail


def test_lines_from_another_request_never_take_its_id(tmp_path: Path) -> None:
    audit = AuditLog(tmp_path / "audit.jsonl")
    who = Identity("eve", Role.ENGINEER)
    first = audit.begin(who, "stop")
    with handling(first):
        first.intent()
        audit.append(who, "stop", "stop", "done")
    audit.append(who, "reset", "reset", "done")  # none current: one of its own
    a, b, c = read_audit(audit.path)
    assert a.request == b.request != c.request and c.action == "reset"


def test_clipping() -> None:
    assert clip_text("x" * ECHO_CHARS) == "x" * ECHO_CHARS
    clipped = clip_text("x" * 100)
    assert clipped == "x" * ECHO_CHARS + "…(100 chars)" and clip_text(clipped) == clipped
    assert clip(10**70) == f"{str(10**70)[:ECHO_CHARS]}…(71 chars)"
    assert clip(float("nan")) == "NaN" and clip(float("-inf")) == "-Infinity"
    assert clip({"m2": 5.5, "name": "n" * 70}) == {"m2": 5.5, "name": clip_text("n" * 70)}
    assert clip(list(range(100))) == clip_text(json.dumps(list(range(100))))
    assert clip([1, 2]) == [1, 2]
    message = clip_message(f"m2 = {'1' * 80} kg is out of range")
    assert message == f"m2 = {'1' * ECHO_CHARS}…(80 chars) kg is out of range"
