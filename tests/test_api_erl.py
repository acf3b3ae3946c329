"""ERL tables, solve jobs in a worker process, and the offline plan, over REST."""

from __future__ import annotations

import asyncio
import itertools
import json
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest

from gateway.cli import main
from gateway.physics.erl_table import ErlTable
from gateway.profiles import load_profile
from gateway.service import GatewayService
from tests.api_support import AUTH, TOKEN, Rig, rig, running_app
from tests.sim_support import LAB_RIG_MODBUS

GRID = [0.5, 0.8, 1.1]


@pytest.fixture
async def gw(tmp_path: Path) -> AsyncIterator[Rig]:
    async with rig(tmp_path) as running:
        yield running


@pytest.fixture
async def offline(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    """The app on a service that never started: the plan needs only the profile."""
    profile = tmp_path / "rig.toml"
    profile.write_bytes(LAB_RIG_MODBUS.read_bytes())
    async with running_app(GatewayService(profile), TOKEN, tmp_path) as (_app, client):
        yield client


@pytest.mark.hil
@pytest.mark.slow
async def test_solve_job_reports_progress_and_its_table_is_applied(gw: Rig) -> None:
    client = gw.client
    first_seq = gw.service.telemetry.next_seq()
    started = await client.post(  # the robust tables stay current: their LPs take minutes
        "/api/v1/erl/solve", json={"grid": GRID, "relation": "exact", "robust": False}, headers=AUTH
    )
    assert started.status_code == 202, started.text
    job = started.json()
    # every payload of the profile (the lab rig carries two), as `erl solve` does
    assert job["state"] in ("queued", "running") and job["progress"]["total"] == 2
    busy = await client.post("/api/v1/erl/solve", json={"grid": GRID}, headers=AUTH)
    assert busy.status_code == 409

    messages: set[str] = set()
    while job["state"] in ("queued", "running"):
        await asyncio.sleep(0.1)
        job = (await client.get(f"/api/v1/erl/jobs/{job['id']}")).json()
        messages.add(job["progress"]["message"])
    assert job["state"] == "done", job["error"]
    assert any("checked" in text for text in messages), "progress seen while it ran"
    assert set(job["result"]) == {"erl", "payloads.0.erl"}
    table = job["result"]["erl"]
    assert set(GRID) <= set(table["l1"])  # the check may have added points between them
    assert table["provenance"]["check"]["worst_ratio"] <= 1.5e-4  # each step: half the 3e-4 target
    # The cycle ran on meanwhile: the worker is another process. A solve in this process
    # would stop the cycle for seconds (the PSO holds the interpreter); what a busy 2-core
    # host costs it is a few hundred ms at most, so the largest gap between two cycles'
    # samples is bounded by 1 s (lateness itself is not asserted: the soft-PLC's 1 kHz
    # thread in this process costs it GIL waits with or without a job).
    times = [sample.t for sample in gw.service.telemetry.since(first_seq, limit=100_000)]
    assert len(times) > 10 and max(b - a for a, b in itertools.pairwise(times)) < 1.0

    applied = await client.post(f"/api/v1/erl/jobs/{job['id']}/apply", headers=AUTH)
    assert applied.status_code == 200, applied.text
    assert applied.json()["erl"] == table
    assert applied.json()["payloads"][1]["erl"] == job["result"]["payloads.0.erl"]
    saved = load_profile(gw.profile)
    assert saved.erl == ErlTable.model_validate(table)
    assert saved.erl_paper == load_profile(LAB_RIG_MODBUS).erl_paper, "only the solved table"
    assert (await client.get("/api/v1/erl")).json()["erl"] == table


async def test_solve_request_is_validated(offline: httpx.AsyncClient) -> None:
    outside = await offline.post("/api/v1/erl/solve", json={"grid": [0.1, 0.5]}, headers=AUTH)
    assert outside.status_code == 422
    assert outside.json()["detail"][0]["loc"] == ["body", "grid"]
    unordered = await offline.post("/api/v1/erl/solve", json={"grid": [0.9, 0.5]}, headers=AUTH)
    assert unordered.status_code == 422
    fitness = await offline.post("/api/v1/erl/solve", json={"fitness": "mse"}, headers=AUTH)
    assert fitness.json()["detail"][0]["loc"] == ["body", "fitness"]
    assert (await offline.get("/api/v1/erl/jobs/unknown")).status_code == 404


async def test_plan_is_what_the_plan_command_prints(
    offline: httpx.AsyncClient, capsys: pytest.CaptureFixture[str]
) -> None:
    response = await offline.get("/api/v1/plan", params={"l1": 1.0, "hold": 6.0})
    assert response.status_code == 200, response.text
    plan = response.json()
    assert plan["method"] == "erl" and max(plan["v"]) == pytest.approx(0.176)
    argv = ["plan", "--profile", str(LAB_RIG_MODBUS), "--l1", "1.0", "--format", "json"]
    assert main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert plan["t"] == printed["t"] and plan["v"] == printed["v"]


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"l1": 5.0}, "l1"),
        ({"l1": 0.2, "method": "trapezoid"}, "l1"),
        ({"l1": 1.0, "method": "bang-bang"}, "method"),
        ({"l1": 1.0, "dt": 0}, "dt"),
        ({"l1": 1.0, "hold": 200, "dt": 0.001}, "dt"),
    ],
)
async def test_plan_rejects_bad_input_naming_it(
    offline: httpx.AsyncClient, params: dict[str, object], field: str
) -> None:
    response = await offline.get("/api/v1/plan", params=params)
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["query", field]
