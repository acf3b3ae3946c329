"""The drive's own limits in the profile: the scaling, v_max and a_max are checked against
them, in a profile file and in a live PUT config/inverter alike, naming the fields.

The REST case goes through the real app and a real (not started) gateway service on a copy
of the lab-rig profile: the PUT's validation and file handling are those of a running
gateway (tests/test_config_store.py shows the same path with its cycle refusing nothing).
"""

from __future__ import annotations

import tomllib
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from gateway.profiles import ProfileError, parse_profile
from gateway.service import GatewayService
from tests.api_support import AUTH, TOKEN, offline_service, running_app
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.sim_support import LAB_RIG_MODBUS

REPO = Path(__file__).resolve().parents[1]
TWO_AXES = REPO / "plc_profiles" / "lab-rig-2axis-modbus.toml"


def _data(path: Path = LAB_RIG_MODBUS) -> dict[str, Any]:
    return tomllib.loads(path.read_text(encoding="utf-8"))


def _refused_at(data: dict[str, Any]) -> list[tuple[str | int, ...]]:
    with pytest.raises(ProfileError) as error:
        parse_profile(data)
    return [tuple(e["loc"]) for e in error.value.errors]


@pytest.fixture
async def store(tmp_path: Path) -> AsyncIterator[tuple[GatewayService, httpx.AsyncClient]]:
    service = offline_service(tmp_path)
    async with running_app(service, TOKEN, tmp_path) as (_app, client):
        yield service, client


async def test_the_overspeed_scaling_of_the_issue_is_refused_naming_its_fields(
    store: tuple[GatewayService, httpx.AsyncClient], pytestconfig: pytest.Config
) -> None:
    """1000 Hz per m/s up to 650 Hz passed every check: the lab rig's 50 Hz drive got 176 Hz
    and ran the trolley at 0.300 m/s against a planned 0.176. Nothing of it is applied."""
    service, client = store
    file_before, running_before = service.profile_path.read_bytes(), service.profile
    body = running_before.inverter.model_dump(mode="json") | {
        "hz_per_mps": 1000,
        "max_frequency_hz": 650,
    }
    response = await client.put("/api/v1/config/inverter", json=body, headers=AUTH)
    named = {tuple(error["loc"]) for error in response.json()["detail"]}
    unchanged = service.profile_path.read_bytes() == file_before
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row("item 3: PUT config/inverter 1000 Hz per m/s up to 650 Hz", "REST",
            "422 naming the fields, nothing applied",
            f"{response.status_code} naming {', '.join(sorted(loc[-1] for loc in named))}",
            None, None, None, unchanged and service.profile is running_before)
    )  # fmt: skip
    assert response.status_code == 422, response.text
    assert named == {
        ("body", "max_frequency_hz"),
        ("body", "drive_max_frequency_hz"),
        ("body", "hz_per_mps"),
        ("body", "ramp_time_s"),
    }, response.text
    assert service.profile_path.read_bytes() == file_before
    assert service.profile is running_before
    running = (await client.get("/api/v1/config")).json()["inverter"]
    assert running == running_before.inverter.model_dump(mode="json")


async def test_a_scaling_within_the_drive_is_taken_live(
    store: tuple[GatewayService, httpx.AsyncClient],
) -> None:
    """The refusal is the drive's limits, not the size of the numbers: a wheel change to
    50 Hz = 0.25 m/s (200 Hz per m/s, 35.2 Hz at v_max, 30 Hz/s at a_max) is taken."""
    service, client = store
    body = {"hz_per_mps": 200.0, "max_frequency_hz": 50.0}
    response = await client.patch("/api/v1/config/inverter", json=body, headers=AUTH)
    assert response.status_code == 200, response.text
    assert service.profile.inverter.hz_per_mps == 200.0


def test_a_setpoint_above_the_drive_maximum_is_refused_by_name() -> None:
    data = _data()
    data["inverter"]["max_frequency_hz"] = 60.0
    assert _refused_at(data) == [
        ("inverter", "max_frequency_hz"),
        ("inverter", "drive_max_frequency_hz"),
    ]


def test_a_drive_maximum_beyond_twice_its_rated_frequency_is_refused_by_name() -> None:
    data = _data()
    data["inverter"]["drive_max_frequency_hz"] = 120.0
    assert _refused_at(data) == [
        ("inverter", "drive_max_frequency_hz"),
        ("inverter", "rated_frequency_hz"),
    ]


def test_a_motor_at_87_hz_within_its_drive_is_taken() -> None:
    """A 50 Hz motor in delta at 87 Hz: the usual field-weakening set-up stays valid."""
    data = _data()
    data["inverter"].update(drive_max_frequency_hz=87.0, max_frequency_hz=87.0)
    assert parse_profile(data).inverter.max_frequency_hz == 87.0


@pytest.mark.parametrize(
    ("where", "a_max", "named"),
    [
        (("crane",), 0.31, ("crane", "a_max")),  # 51.7 Hz/s of a 50 Hz/s ramp
        (("payloads", 0), 0.35, ("payloads", 0, "a_max")),
    ],
)
def test_an_acceleration_the_drive_ramp_cannot_follow_is_refused_by_name(
    where: tuple[str | int, ...], a_max: float, named: tuple[str | int, ...]
) -> None:
    data = _data()
    table: Any = data
    for key in where:
        table = table[key]
    table["a_max"] = a_max
    assert _refused_at(data) == [named, ("inverter", "hz_per_mps"), ("inverter", "ramp_time_s")]
    data["inverter"]["ramp_time_s"] = 0.5  # 100 Hz/s: the drive follows
    parse_profile(data)


def test_each_axis_is_checked_against_its_own_drive() -> None:
    data = _data(TWO_AXES)
    data["bridge"]["inverter"]["ramp_time_s"] = 2.0  # 25 Hz/s: exactly the bridge's a_max
    parse_profile(data)
    data["bridge"]["inverter"]["ramp_time_s"] = 2.5
    assert _refused_at(data) == [
        ("bridge", "a_max"),
        ("bridge", "inverter", "hz_per_mps"),
        ("bridge", "inverter", "ramp_time_s"),
    ]


def test_an_acceleration_beyond_wheel_adhesion_is_refused() -> None:
    """a_max up to 2 m/s^2 was taken; adhesion of half-driven steel wheels ends near 1."""
    data = _data()
    data["inverter"]["ramp_time_s"] = 0.0  # no ramp in the way: the bound alone refuses
    data["crane"]["a_max"] = 1.5
    assert _refused_at(data) == [("crane", "a_max")]
    data["crane"]["a_max"] = 1.0
    assert parse_profile(data).crane.a_max == 1.0
