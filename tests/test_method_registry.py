"""Every row of the shaping registry reaches every place that offers a method.

``gateway.shaping.registry.METHODS`` is the one list of methods: the profile's schema, the
CLI's choices, `compare`, the REST API and its OpenAPI schema, the dashboard's labels and
``make_shaper`` all derive from it. Parametrised over the rows, so a new row is tested
everywhere without a line here; a row that some place forgot fails here by name.
"""

from __future__ import annotations

import argparse
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest
from pydantic import ValidationError

from gateway import cli
from gateway.analysis.compare import comparison_shapers
from gateway.payloads import Payload
from gateway.profiles import Profile, ShapingConfig, load_profile
from gateway.shaping.registry import METHODS, MissingTable, make_shaper
from tests.api_support import AUTH, TOKEN, offline_service, running_app

PROFILES = Path(__file__).resolve().parents[1] / "plc_profiles"
LAB_RIG = PROFILES / "lab-rig-modbus.toml"
INDUSTRIAL = PROFILES / "industrial-example-modbus.toml"
ROWS = list(METHODS)


def payload_0(profile: Profile) -> Payload:
    payload = profile.payload(0)
    assert payload is not None
    return payload


@pytest.mark.parametrize("name", ROWS)
def test_the_profile_schema_accepts_every_row(name: str) -> None:
    assert ShapingConfig(method=name).method == name


def test_the_profile_schema_refuses_a_name_no_row_has_with_its_loc() -> None:
    with pytest.raises(ValidationError) as raised:
        ShapingConfig(method="zv-zv-zv")
    [error] = raised.value.errors()
    assert error["loc"] == ("method",)
    assert all(f"'{name}'" in error["msg"] for name in ROWS)


def subcommand(name: str) -> argparse.ArgumentParser:
    commands = next(
        action
        for action in cli.build_parser()._actions
        if isinstance(action, argparse._SubParsersAction)
    )
    return commands.choices[name]


@pytest.mark.parametrize("name", ROWS)
def test_the_cli_offers_every_row(name: str) -> None:
    method = next(a for a in subcommand("plan")._actions if a.dest == "method")
    assert method.choices is not None and name in method.choices
    args = cli.build_parser().parse_args(
        ["plan", "--profile", "p.toml", "--l1", "1", "--method", name]
    )
    assert args.method == name


@pytest.mark.parametrize("name", ROWS)
def test_compare_lists_every_row_or_says_why_not(name: str) -> None:
    """The lab rig has ERL tables of both relations and no robust one: ``compare`` runs
    every method it can and names each one it leaves out, with the missing table."""
    shapers, notes = comparison_shapers(payload_0(load_profile(LAB_RIG)), 1.0)
    listed = [label for label, _ in shapers]
    table = METHODS[name].table
    if table is None or payload_0(load_profile(LAB_RIG)).table(table) is not None:
        assert name in listed
    else:
        assert f"{name}: left out, the profile has no {table} table for this payload" in notes


@pytest.fixture
async def api(tmp_path: Path) -> AsyncIterator[tuple[httpx.AsyncClient, Path]]:
    service = offline_service(tmp_path)
    async with running_app(service, TOKEN, tmp_path) as (_app, client):
        yield client, service.profile_path


@pytest.mark.parametrize("name", ROWS)
async def test_the_api_takes_every_row_or_names_the_missing_table(
    api: tuple[httpx.AsyncClient, Path], name: str
) -> None:
    client, profile_path = api
    response = await client.put("/api/v1/config/shaping", json={"method": name}, headers=AUTH)
    table = METHODS[name].table
    if table is None or payload_0(load_profile(LAB_RIG)).table(table) is not None:
        assert response.status_code == 200, response.text
        assert response.json()["profile"]["shaping"]["method"] == name
        assert load_profile(profile_path).shaping.method == name
    else:
        assert response.status_code in (409, 422), response.text
        assert table in response.text
        assert load_profile(profile_path).shaping.method == "erl"


async def test_the_api_refuses_a_name_no_row_has_with_its_loc(
    api: tuple[httpx.AsyncClient, Path],
) -> None:
    client, _ = api
    response = await client.put("/api/v1/config/shaping", json={"method": "zv-zv-zv"}, headers=AUTH)
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["body", "method"]


async def test_the_openapi_schema_and_the_dashboard_enumerate_every_row(
    api: tuple[httpx.AsyncClient, Path],
) -> None:
    client, _ = api
    schema = (await client.get("/openapi.json")).json()
    assert schema["components"]["schemas"]["ShapingConfig"]["properties"]["method"]["enum"] == ROWS
    plan = schema["paths"]["/api/v1/plan"]["get"]["parameters"]
    [method] = [p for p in plan if p["name"] == "method"]
    assert ROWS in [option.get("enum") for option in method["schema"]["anyOf"]]
    labels = (await client.get("/dashboard/codes.json")).json()["methods"]
    assert labels == {name: row.label for name, row in METHODS.items()}


@pytest.mark.parametrize("name", ROWS)
@pytest.mark.parametrize("crane", [LAB_RIG, INDUSTRIAL], ids=["lab", "industrial"])
def test_make_shaper_builds_every_row_and_its_step_ends_at_speed_within_a_max(
    name: str, crane: Path
) -> None:
    """Every row builds from the shipped tables (the lab rig ships robust ones); a table
    method whose table a shipped profile lacks (optimal: tests/test_optimal_method.py
    solves it; the industrial example's robust: minutes here) is refused by name."""
    payload = payload_0(load_profile(crane))
    table = METHODS[name].table
    if table is not None and payload.table(table) is None:
        with pytest.raises(MissingTable, match=f"needs a solved {table} table"):
            make_shaper(name, payload.crane, **payload.tables)
        return
    shaper = make_shaper(name, payload.crane, **payload.tables)
    low, high = payload.crane.l1_min, payload.crane.l1_max
    for l1 in (low, 0.5 * (low + high), high):
        shape = shaper.transition(l1)
        assert shape.value(shape.duration + 1e-9) == pytest.approx(1.0, abs=1e-9)
        if shape.jumps:  # "none": the step itself, left to the drive's own ramp
            assert not shaper.anti_sway
            assert shape.jumps == ((0.0, 1.0),) and shape.segments == ()
        else:  # per unit step: times v_max it is the drive's acceleration
            peak_mps2 = shape.peak_acceleration() * payload.crane.v_max
            assert peak_mps2 <= payload.crane.a_max * (1 + 1e-9)
