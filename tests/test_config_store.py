"""Profile changes (PUT /api/v1/config/*): one at a time, validated once, all or nothing.

Through the ASGI app on a gateway service whose cycle is not started (``offline_service``):
what is tested here is the store (read, validate, write, swap in), not the crane. The
validations and plans a change costs are counted with the interpreter's own profiling hook
(``sys.setprofile``), which observes the calls without replacing anything.
"""

from __future__ import annotations

import asyncio
import sys
from collections import Counter
from collections.abc import AsyncIterator, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import CodeType, FrameType
from typing import Any

import httpx
import pytest

from gateway.control import payload_plans
from gateway.profiles import Profile, load_profile
from gateway.service import GatewayService
from gateway.shaping import registry
from tests.api_support import AUTH, TOKEN, offline_service, running_app


@pytest.fixture
async def store(tmp_path: Path) -> AsyncIterator[tuple[GatewayService, httpx.AsyncClient]]:
    service = offline_service(tmp_path)
    async with running_app(service, TOKEN, tmp_path) as (_app, client):
        yield service, client


async def section(client: httpx.AsyncClient, name: str, **changes: Any) -> dict[str, Any]:
    current: dict[str, Any] = (await client.get("/api/v1/config")).json()[name]
    return {**current, **changes}


async def test_concurrent_changes_of_different_sections_are_all_kept(
    store: tuple[GatewayService, httpx.AsyncClient],
) -> None:
    """Each PUT reads the file, changes its section and writes the whole file: run at once
    without one lock around all of that, a later write would drop an earlier change."""
    service, client = store
    for round_, (method, heartbeat_s, max_hz) in enumerate(
        [("zv-zv", 0.3, 45.0), ("smoother", 0.35, 48.0), ("trapezoid", 0.25, 42.5)]
    ):
        bodies = {
            "shaping": {"method": method},
            "control": await section(client, "control", plc_heartbeat_timeout_s=heartbeat_s),
            "inverter": await section(client, "inverter", max_frequency_hz=max_hz),
        }
        answers = await asyncio.gather(
            *(
                client.put(f"/api/v1/config/{name}", json=body, headers=AUTH)
                for name, body in bodies.items()
            )
        )
        assert [a.status_code for a in answers] == [200] * 3, [a.text for a in answers]
        for kept in (load_profile(service.profile_path), service.profile):
            assert (
                kept.shaping.method,
                kept.control.plc_heartbeat_timeout_s,
                kept.inverter.max_frequency_hz,
            ) == (method, heartbeat_s, max_hz), f"round {round_}"


@pytest.mark.parametrize(
    ("name", "changes", "loc"),
    [
        ("inverter", {"max_frequency_hz": -1.0}, ["body", "max_frequency_hz"]),
        ("control", {"cycle_s": 5.0}, ["body", "cycle_s"]),
        # valid alone, refused by the profile as a whole: v_max 0.176 m/s needs 29.3 Hz
        ("inverter", {"max_frequency_hz": 20.0}, ["body", "max_frequency_hz"]),
        # valid alone, refused as a whole: 0.5 m/s needs 83 Hz of a 50 Hz inverter
        ("crane", {"v_max": 0.5}, ["body", "v_max"]),
        ("shaping", {"method": "zv-zv-zv"}, ["body", "method"]),
    ],
    ids=["bound", "bound-control", "cross-field", "cross-field-crane", "unknown-method"],
)
async def test_an_invalid_field_is_422_at_its_loc_and_nothing_is_applied(
    store: tuple[GatewayService, httpx.AsyncClient],
    name: str,
    changes: dict[str, Any],
    loc: list[str],
) -> None:
    service, client = store
    file_before, running_before = service.profile_path.read_bytes(), service.profile
    body = changes if name == "shaping" else await section(client, name, **changes)
    response = await client.put(f"/api/v1/config/{name}", json=body, headers=AUTH)
    assert response.status_code == 422, response.text
    assert loc in [error["loc"] for error in response.json()["detail"]], response.text
    assert service.profile_path.read_bytes() == file_before
    assert service.profile is running_before
    assert (await client.get("/api/v1/config")).json() == running_before.model_dump(mode="json")


@contextmanager
def calls_of(*functions: Any) -> Iterator[Counter[str]]:
    """How often each of ``functions`` is called in this thread meanwhile."""
    codes: dict[CodeType, str] = {f.__code__: f.__qualname__ for f in functions}
    counted: Counter[str] = Counter()

    def profile(frame: FrameType, event: str, _arg: object) -> None:
        if event == "call" and frame.f_code in codes:
            counted[codes[frame.f_code]] += 1

    previous = sys.getprofile()
    sys.setprofile(profile)
    try:
        yield counted
    finally:
        sys.setprofile(previous)


def test_a_change_validates_the_profile_once_and_builds_each_shaper_once(
    tmp_path: Path,
) -> None:
    """The profile's last cross-field validator runs once per validation of a Profile, and
    every payload's shaper is built by ``make_shaper``: one change, one of each (here two
    payloads, so two shapers). With a cycle process running, the counts in both processes
    are tests/test_config_path.py's."""
    service = offline_service(tmp_path)
    validator = Profile.__pydantic_decorators__.model_validators["_setpoints_fit_registers"]
    with calls_of(validator.func, payload_plans.plan_payloads, registry.make_shaper) as counted:
        change = service.update_profile({"shaping": {"method": "zv-zv"}})
    assert change.profile.shaping.method == "zv-zv"
    payloads = len(change.profile.all_payloads())
    assert payloads == 2
    assert counted == {
        validator.func.__qualname__: 1,
        "plan_payloads": 1,
        "make_shaper": payloads,
    }
