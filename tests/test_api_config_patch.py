"""PATCH (JSON merge patch) beside PUT for the config sections, and what a PUT does with
the fields it leaves out.

The app runs in-process on a real (not started) gateway service over a copy of the
lab-rig profile, whose [inverter] table sets every field: the validation, the file
handling and the audit are those of a running gateway (tests/test_api_config.py runs the
same routes against the soft-PLC).
"""

from __future__ import annotations

import tomllib
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from gateway.api.audit_door import REQUEST_ID_HEADER
from gateway.audit import AuditRecord, read_audit
from gateway.profiles import load_profile
from gateway.service import GatewayService
from tests.api_support import AUTH, TOKEN, offline_service, running_app
from tests.fault_matrix_table import ROWS_KEY, Row

MERGE = {**AUTH, "Content-Type": "application/merge-patch+json"}


@dataclass
class Gateway:
    service: GatewayService
    client: httpx.AsyncClient
    audit: Path

    def lines_of(self, answer: httpx.Response) -> list[AuditRecord]:
        request = answer.headers[REQUEST_ID_HEADER.decode()]
        return [r for r in read_audit(self.audit) if r.request == request]


@pytest.fixture
async def gw(tmp_path: Path) -> AsyncIterator[Gateway]:
    service = offline_service(tmp_path)
    audit = tmp_path / "audit.jsonl"
    async with running_app(service, TOKEN, tmp_path, audit_file=audit) as (_app, client):
        yield Gateway(service, client, audit)


async def test_a_patch_changes_the_field_it_names_and_keeps_the_others(
    gw: Gateway, pytestconfig: pytest.Config
) -> None:
    before = gw.service.profile.inverter
    text_before = gw.service.profile_path.read_text(encoding="utf-8")
    answer = await gw.client.patch(
        "/api/v1/config/inverter", content=b'{"max_frequency_hz": 45}', headers=MERGE
    )
    assert answer.status_code == 200, answer.text
    after = load_profile(gw.service.profile_path).inverter
    assert after == before.model_copy(update={"max_frequency_hz": 45.0})
    assert gw.service.profile.inverter == after
    assert answer.json()["applies"] == {"inverter.max_frequency_hz": "live"}
    # Only that line of the file changed: its comment and every other line stay.
    changed = [
        (old, new)
        for old, new in zip(
            text_before.splitlines(),
            gw.service.profile_path.read_text(encoding="utf-8").splitlines(),
            strict=True,
        )
        if old != new
    ]
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row("i18 item 5: PATCH config/inverter {max_frequency_hz: 45}", "REST",
            "only that field changes, in the file and running",
            f"{answer.status_code}, {len(changed)} line of the file changed",
            None, None, None, changed == [("max_frequency_hz = 50.0", "max_frequency_hz = 45")])
    )  # fmt: skip
    assert changed == [("max_frequency_hz = 50.0", "max_frequency_hz = 45")]


async def test_a_patch_is_audited_like_a_put_intent_first(gw: Gateway) -> None:
    answer = await gw.client.patch(
        "/api/v1/config/inverter", json={"max_frequency_hz": 45}, headers=AUTH
    )
    assert answer.status_code == 200, answer.text  # application/json is taken too
    intent, done = gw.lines_of(answer)
    assert (intent.outcome, intent.action, intent.new) == (
        "intent",
        "config/inverter",
        '{"max_frequency_hz":45}',
    )
    assert (done.outcome, done.target, done.old, done.new, done.status) == (
        "done",
        "inverter.max_frequency_hz",
        50.0,
        45,
        200,
    )


async def test_an_invalid_merge_is_422_naming_the_field_and_applies_nothing(
    gw: Gateway,
) -> None:
    """The merged section is checked by the section's own validators and the profile's
    cross-checks: 60 Hz is above the drive's 50 Hz maximum, though valid on its own."""
    file_before, running_before = gw.service.profile_path.read_bytes(), gw.service.profile
    over = await gw.client.patch(
        "/api/v1/config/inverter",
        json={"ramp_time_s": 2.0, "max_frequency_hz": 60},
        headers=MERGE,
    )
    assert over.status_code == 422, over.text
    assert ["body", "max_frequency_hz"] in [e["loc"] for e in over.json()["detail"]]
    typo = await gw.client.patch("/api/v1/config/inverter", json={"max_freq": 1}, headers=MERGE)
    assert typo.status_code == 422, typo.text
    assert typo.json()["detail"][0]["loc"] == ["body", "max_freq"]
    assert gw.service.profile_path.read_bytes() == file_before
    assert gw.service.profile is running_before
    [intent, refused] = gw.lines_of(over)
    assert (intent.outcome, refused.outcome, refused.status, refused.field) == (
        "intent",
        "refused",
        422,
        "max_frequency_hz",
    )


async def test_null_removes_a_key_where_the_model_has_a_default_else_422(gw: Gateway) -> None:
    removed = await gw.client.patch(
        "/api/v1/config/inverter", json={"ramp_time_s": None}, headers=MERGE
    )
    assert removed.status_code == 200, removed.text
    assert "ramp_time_s" not in gw.service.profile_path.read_text(encoding="utf-8")
    assert gw.service.profile.inverter.ramp_time_s == 1.0  # the default, as in the file
    before = gw.service.profile_path.read_bytes()
    required = await gw.client.patch("/api/v1/config/crane", json={"m2": None}, headers=MERGE)
    assert required.status_code == 422, required.text
    [error] = required.json()["detail"]
    assert error["loc"] == ["body", "m2"] and error["type"] == "missing"
    assert gw.service.profile_path.read_bytes() == before


async def test_nested_tables_merge_key_by_key(tmp_path: Path) -> None:
    """On the lab rig without its robust tables: with them, the changed set is refused as
    stale (tests/test_robust_method.py)."""
    service = offline_service(tmp_path, robust_tables=False)
    async with running_app(service, TOKEN, tmp_path) as (_app, client):
        answer = await client.patch(
            "/api/v1/config/shaping", json={"robust": {"m2_factor": [0.8, 1.5]}}, headers=MERGE
        )
        assert answer.status_code == 200, answer.text
        shaping = service.profile.shaping
        assert shaping.method == "erl" and shaping.robust.m2_factor == (0.8, 1.5)
        again = await client.patch(
            "/api/v1/config/shaping", json={"robust": {"vary": "one_at_a_time"}}, headers=MERGE
        )
        assert again.status_code == 200, again.text
        robust = service.profile.shaping.robust
        assert (robust.m2_factor, robust.vary) == ((0.8, 1.5), "one_at_a_time")


@pytest.mark.parametrize(
    ("content_type", "body"),
    [
        ("text/plain", b'{"max_frequency_hz": 45}'),
        ("application/json-patch+json", b'[{"op": "replace", "path": "/x", "value": 1}]'),
        (None, b'{"max_frequency_hz": 45}'),
    ],
)
async def test_a_body_not_declared_a_merge_patch_is_415(
    gw: Gateway, content_type: str | None, body: bytes
) -> None:
    headers = dict(AUTH) | ({"Content-Type": content_type} if content_type else {})
    before = gw.service.profile_path.read_bytes()
    answer = await gw.client.patch("/api/v1/config/inverter", content=body, headers=headers)
    assert answer.status_code == 415, answer.text
    assert "application/merge-patch+json" in answer.json()["detail"]
    assert gw.service.profile_path.read_bytes() == before


async def test_a_patch_that_is_not_an_object_is_422(gw: Gateway) -> None:
    answer = await gw.client.patch("/api/v1/config/inverter", content=b"[1, 2]", headers=MERGE)
    assert answer.status_code == 422, answer.text


async def test_a_put_that_leaves_out_fields_the_file_sets_is_422_naming_them(
    gw: Gateway, pytestconfig: pytest.Config
) -> None:
    """The issue's case: PUT {"max_frequency_hz": 55} reset the rest of the lab rig's
    inverter to the defaults. Now it names what it would have reset, and applies nothing."""
    before = gw.service.profile_path.read_bytes()
    answer = await gw.client.put(
        "/api/v1/config/inverter", json={"max_frequency_hz": 45}, headers=AUTH
    )
    assert answer.status_code == 422, answer.text
    named = {tuple(e["loc"]) for e in answer.json()["detail"]}
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row("i18 item 5: PUT config/inverter {max_frequency_hz: 45} (the issue's reset)",
            "REST", "422 naming each field left out, nothing applied",
            f"{answer.status_code} naming {len(named)} fields", None, None, None,
            gw.service.profile_path.read_bytes() == before)
    )  # fmt: skip
    assert named == {
        ("body", name)
        for name in (
            "hz_per_mps",
            "direction",
            "rated_frequency_hz",
            "drive_max_frequency_hz",
            "ramp_time_s",
            "response_s",
        )
    }
    assert "PATCH" in answer.json()["detail"][0]["msg"]
    assert gw.service.profile_path.read_bytes() == before
    [_intent, refused] = gw.lines_of(answer)
    assert (refused.outcome, refused.status, refused.field) == ("refused", 422, "hz_per_mps")


async def test_a_full_put_replaces_the_section(gw: Gateway) -> None:
    full = (await gw.client.get("/api/v1/config")).json()["inverter"] | {"max_frequency_hz": 45}
    answer = await gw.client.put("/api/v1/config/inverter", json=full, headers=AUTH)
    assert answer.status_code == 200, answer.text
    assert load_profile(gw.service.profile_path).inverter.model_dump(mode="json") == full


async def test_a_put_may_leave_out_what_the_file_does_not_set(gw: Gateway) -> None:
    """The lab rig's [shaping] sets only the method: a PUT of the method alone loses
    nothing (the robust set was the default and stays so), and is taken."""
    answer = await gw.client.put("/api/v1/config/shaping", json={"method": "zv-zv"}, headers=AUTH)
    assert answer.status_code == 200, answer.text
    assert gw.service.profile.shaping.method == "zv-zv"


async def test_a_put_of_the_crane_may_give_l_2_or_l_h(gw: Gateway) -> None:
    """A field whose default is none left out means none: the crane's l_h, derived from
    l_2, is not 'left out'. The file gives l_h; a PUT giving l_2 alone replaces it."""
    crane = (await gw.client.get("/api/v1/config")).json()["crane"]
    with_l_2 = {k: v for k, v in crane.items() if k != "l_h"}
    answer = await gw.client.put("/api/v1/config/crane", json=with_l_2, headers=AUTH)
    assert answer.status_code == 200, answer.text
    saved = tomllib.loads(gw.service.profile_path.read_text(encoding="utf-8"))["crane"]
    assert "l_2" in saved and "l_h" not in saved
    assert gw.service.profile.crane.l_h == pytest.approx(crane["l_h"])


async def test_the_openapi_schema_documents_patch(gw: Gateway) -> None:
    schema = (await gw.client.get("/openapi.json")).json()
    for section in ("crane", "shaping", "inverter", "control"):
        operation = schema["paths"][f"/api/v1/config/{section}"]["patch"]
        assert "application/merge-patch+json" in operation["requestBody"]["content"]
        assert {"200", "401", "403", "409", "415", "422"} <= set(operation["responses"])
        assert "RFC 7396" in operation["description"]
