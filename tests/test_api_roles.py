"""Roles and named tokens: who may change what, and a token file that changes under a
running app (no restart). No PLC is needed to be refused or let through, so these run
against a gateway service that was never started (a command let through gets 503)."""

from __future__ import annotations

import json
from pathlib import Path

from gateway.audit import read_audit
from gateway.tokens import Role, add_token, remove_token, rotate_token
from tests.api_support import AUTH, TOKEN, offline_service, running_app


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


async def test_each_role_may_do_its_own_and_no_more(tmp_path: Path) -> None:
    users = tmp_path / "secrets" / "users.json"
    users.parent.mkdir()
    viewer = add_token(users, "vic", Role.VIEWER)
    operator = add_token(users, "ann", Role.OPERATOR)
    engineer = add_token(users, "eve", Role.ENGINEER)
    assert viewer not in users.read_text(encoding="utf-8"), "only hashes are stored"
    service = offline_service(tmp_path)
    audit = tmp_path / "audit.jsonl"
    options = {"users_file": users, "audit_file": audit}
    async with running_app(service, TOKEN, tmp_path, **options) as (_app, client):

        async def status(token: str, method: str, path: str, body: object = None) -> int:
            response = await client.request(method, path, json=body, headers=bearer(token))
            return response.status_code

        shaping = ("PUT", "/api/v1/config/shaping", {"method": "zv-zv"})
        # A viewer commands nothing: 403 naming both roles, before the body is read.
        refused = await client.post("/api/v1/stop", headers=bearer(viewer))
        assert refused.status_code == 403
        assert refused.json()["detail"] == (
            "the token 'vic' has the role viewer; this call needs operator or above"
        )
        assert await status(viewer, *shaping) == 403
        # An operator stops, resets, selects (503/409: no cycle, the PLC selects), no config.
        assert await status(operator, "POST", "/api/v1/stop") == 503
        assert await status(operator, "POST", "/api/v1/reset") == 503
        assert await status(operator, "PUT", "/api/v1/payload", {"id": 1}) == 409
        assert await status(operator, *shaping) == 403
        assert await status(operator, "POST", "/api/v1/erl/solve", {"grid": [0.5, 1.0]}) == 403
        # An engineer and the single admin token change the configuration.
        assert await status(engineer, *shaping) == 200
        assert (
            await client.put("/api/v1/config/shaping", json={"method": "erl"}, headers=AUTH)
        ).status_code == 200
        # Unknown tokens stay 401.
        assert await status("x" * 43, "POST", "/api/v1/stop") == 401
    records = read_audit(audit)
    summary = [(r.who, r.role, r.action, r.outcome, r.status) for r in records]
    assert summary == [
        ("vic", "viewer", "stop", "refused", 403),  # at the door: no intent, never read
        ("vic", "viewer", "config/shaping", "refused", 403),
        ("ann", "operator", "stop", "intent", None),
        ("ann", "operator", "stop", "refused", 503),  # no cycle runs
        ("ann", "operator", "reset", "intent", None),
        ("ann", "operator", "reset", "refused", 503),
        ("ann", "operator", "payload", "intent", None),
        ("ann", "operator", "payload", "refused", 409),  # the PLC selects the payload
        ("ann", "operator", "config/shaping", "refused", 403),
        ("ann", "operator", "erl/solve", "refused", 403),
        ("eve", "engineer", "config/shaping", "intent", None),
        ("eve", "engineer", "config/shaping", "done", 200),
        ("admin", "engineer", "config/shaping", "intent", None),
        ("admin", "engineer", "config/shaping", "done", 200),  # back to the default method
        ("anonymous", "none", "stop", "refused", 401),  # a token that names nobody
    ]
    # An intent and its outcome share the request's id; each request has its own.
    pairs = [(records[i], records[i + 1]) for i in (2, 4, 6, 10, 12)]
    assert all(intent.request == outcome.request for intent, outcome in pairs)
    assert len({r.request for r in records}) == len(records) - len(pairs)
    assert records[0].detail.startswith("the token 'vic' has the role viewer")
    assert records[6].new == '{"id":1}', "the intent: the body as sent"
    assert records[7].new == 1 and "PLC selects the payload" in records[7].detail
    assert (records[11].target, records[11].old, records[11].new) == (
        "shaping.method",
        "erl",
        "zv-zv",
    )
    assert (records[13].old, records[13].new) == ("zv-zv", "erl")
    assert all(json.loads(line) for line in audit.read_text(encoding="utf-8").splitlines())


async def test_tokens_added_rotated_and_removed_count_at_once(tmp_path: Path) -> None:
    users = tmp_path / "secrets" / "users.json"
    users.parent.mkdir()
    add_token(users, "vic", Role.VIEWER)  # the file exists when the gateway starts
    service = offline_service(tmp_path)
    # Without the single token: the file alone admits, and a broken file admits nobody.
    async with running_app(service, None, tmp_path, users_file=users) as (_app, client):

        async def shaping(token: str) -> int:
            response = await client.put(
                "/api/v1/config/shaping", json={"method": "erl"}, headers=bearer(token)
            )
            return response.status_code

        first = add_token(users, "eve", Role.ENGINEER)
        assert await shaping(first) == 200, "a token added while running works at once"
        second = rotate_token(users, "eve")
        assert await shaping(first) == 401, "the rotated-out token stops at once"
        assert await shaping(second) == 200
        text = users.read_text(encoding="utf-8")
        users.write_text(text[:-20], encoding="utf-8")  # an edit gone wrong
        assert await shaping(second) == 401, "a file that does not parse admits nobody"
        users.write_text(text, encoding="utf-8")
        assert await shaping(second) == 200
        remove_token(users, "eve")
        assert await shaping(second) == 401
        users.unlink()
        assert await shaping(second) == 401
        gone = await client.post("/api/v1/stop", headers=bearer(second))
        assert gone.status_code == 401 and gone.json()["detail"] == "wrong API token"
