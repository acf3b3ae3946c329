"""Configuration over REST against a running gateway and the soft-PLC: 422, 409, persistence."""

from __future__ import annotations

import asyncio
import os
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from gateway import audit
from gateway.codes import GatewayState
from gateway.control.payload_plans import PayloadPlan, plan_payloads
from gateway.profiles import load_profile
from tests.api_support import AUTH, TOKEN, Rig, gateway_state, rig, running_app, started_service
from tests.sim_support import until

pytestmark = [pytest.mark.hil]


@pytest.fixture
async def gw(tmp_path: Path) -> AsyncIterator[Rig]:
    async with rig(tmp_path) as running:
        yield running


@pytest.fixture
async def gw_erl_only(tmp_path: Path) -> AsyncIterator[Rig]:
    """The rig without the lab rig's robust tables: a crane change would re-solve them too
    (minutes of LPs), which the solve job's test does not need."""
    async with rig(tmp_path, robust_tables=False) as running:
        yield running


async def crane_with(gw: Rig, **changes: float) -> dict[str, float]:
    crane = (await gw.client.get("/api/v1/config")).json()["crane"]
    return {**crane, **changes}


async def test_accepted_change_is_running_and_saved_with_the_comments(gw: Rig) -> None:
    response = await gw.client.put(
        "/api/v1/config/shaping", json={"method": "trapezoid"}, headers=AUTH
    )
    assert response.status_code == 200, response.text
    assert response.json()["profile"]["shaping"]["method"] == "trapezoid"
    assert response.json()["restart_required"] is False
    await until(lambda: gw.service.snapshot().supervisor.method == "trapezoid", 1, "the next cycle")
    text = gw.profile.read_text(encoding="utf-8")
    assert load_profile(gw.profile).shaping.method == "trapezoid"
    assert text.startswith("# Lab rig of the paper")


async def test_invalid_value_is_422_naming_the_field(gw: Rig) -> None:
    before = gw.profile.read_bytes()
    response = await gw.client.put(
        "/api/v1/config/crane", json=await crane_with(gw, m2=-1), headers=AUTH
    )
    assert response.status_code == 422
    [error] = response.json()["detail"]
    assert error["loc"][-1] == "m2" and "greater than 0" in error["msg"]
    unknown = await gw.client.put("/api/v1/config/control", json={"cycle": 1}, headers=AUTH)
    assert unknown.status_code == 422 and unknown.json()["detail"][0]["loc"] == ["body", "cycle"]
    assert gw.profile.read_bytes() == before
    assert gw.service.profile.crane.m2 == 5.5


async def test_nan_infinity_and_true_are_422_and_supervision_stays_on(gw: Rig) -> None:
    """The issue's case: Infinity for the heartbeat timeout would switch the check off."""
    before = gw.profile.read_bytes()
    headers = {**AUTH, "content-type": "application/json"}
    for field, literal in (
        ("plc_heartbeat_timeout_s", "Infinity"),
        ("hoist_speed_max_mps", "Infinity"),
        ("plc_heartbeat_timeout_s", "NaN"),
        ("hoist_speed_max_mps", "true"),
    ):
        response = await gw.client.put(
            "/api/v1/config/control", content=f'{{"{field}": {literal}}}', headers=headers
        )
        assert response.status_code == 422, response.text
        assert response.json()["detail"][0]["loc"] == ["body", field]
    assert gw.profile.read_bytes() == before
    running = gw.service.running.control
    assert (running.plc_heartbeat_timeout_s, running.hoist_speed_max_mps) == (0.2, 0.5)


async def test_a_timing_change_waits_for_a_restart_and_says_so(gw: Rig) -> None:
    control = (await gw.client.get("/api/v1/config")).json()["control"]
    body = {**control, "cycle_s": 0.01, "request_timeout_s": 0.008, "plc_heartbeat_timeout_s": 0.3}
    response = await gw.client.put("/api/v1/config/control", json=body, headers=AUTH)
    assert response.status_code == 200, response.text
    answer = response.json()
    assert answer["applies"] == {
        "control.cycle_s": "after restart",
        "control.request_timeout_s": "after restart",
        "control.plc_heartbeat_timeout_s": "live",
    }
    assert answer["restart_fields"] == ["control.cycle_s", "control.request_timeout_s"]
    assert load_profile(gw.profile).control.cycle_s == 0.01
    # The cycle keeps the period it started with; the live field runs at once.
    await asyncio.sleep(0.5)
    times = [sample.t for sample in gw.service.telemetry.latest(20)]
    assert float(np.median(np.diff(times))) == pytest.approx(0.02, abs=0.002)
    assert (await gw.client.get("/api/v1/state")).json()["cycle"]["cycle_s"] == 0.02
    assert (await gw.client.get("/api/v1/health")).json()["restart_required"] is True
    assert gw.service.running.control.plc_heartbeat_timeout_s == 0.3
    assert gateway_state(gw.service) is GatewayState.IDLE, gw.service.snapshot().supervisor


async def test_change_during_a_move_is_409(gw: Rig) -> None:
    before = gw.profile.read_bytes()
    gw.plc.operate("press_forward")
    await until(
        lambda: gateway_state(gw.service) in (GatewayState.ACCELERATING, GatewayState.CRUISING),
        5,
        "the trolley to move",
    )
    response = await gw.client.put("/api/v1/config/shaping", json={"method": "zv-zv"}, headers=AUTH)
    assert response.status_code == 409, response.text
    assert "moving" in response.json()["detail"]
    # Scaling and timing too: a move never changes drive scaling or supervision midway.
    for section, body in (("inverter", {"hz_per_mps": 150.0}), ("control", {"cycle_s": 0.05})):
        refused = await gw.client.put(f"/api/v1/config/{section}", json=body, headers=AUTH)
        assert refused.status_code == 409, (section, refused.text)
    assert gw.profile.read_bytes() == before
    # The software stop brings it to rest, where the same change is accepted.
    gw.plc.operate("release_forward")
    assert (await gw.client.post("/api/v1/stop", headers=AUTH)).status_code == 202
    await until(lambda: not gw.service.moving(), 10, "the trolley to stop")
    response = await gw.client.put("/api/v1/config/shaping", json={"method": "zv-zv"}, headers=AUTH)
    assert response.status_code == 200, response.text


async def test_a_crane_change_that_leaves_a_table_stale_is_refused_naming_the_field(
    gw: Rig,
) -> None:
    before = gw.profile.read_bytes()
    response = await gw.client.put(
        "/api/v1/config/crane", json=await crane_with(gw, m2=6.0), headers=AUTH
    )
    assert response.status_code == 409, response.text
    detail = response.json()["detail"]
    assert (
        detail.startswith("erl: ") and "m2 was 5.5" in detail and "POST /api/v1/erl/solve" in detail
    )
    assert gw.profile.read_bytes() == before
    assert gw.service.profile.crane.m2 == 5.5


async def test_a_crane_change_solved_and_applied_by_a_job_reaches_the_cycle(
    gw_erl_only: Rig,
) -> None:
    """The way out of a stale table over REST: solve for the proposed crane, apply on pass."""
    gw = gw_erl_only
    before = load_profile(gw.profile)
    crane = await crane_with(gw, m2=6.0)
    started = await gw.client.post(
        "/api/v1/erl/solve",
        json={"crane": crane, "payload_id": 0, "apply": True},  # both relations: both stale
        headers=AUTH,
    )
    assert started.status_code == 202, started.text
    job = started.json()
    while job["state"] in ("queued", "running") or (job["state"] == "done" and not job["applied"]):
        await asyncio.sleep(0.2)
        job = (await gw.client.get(f"/api/v1/erl/jobs/{job['id']}")).json()
        assert job["error"] is None, job["error"]
    table = job["result"]["erl"]
    assert table["provenance"]["crane"]["m2"] == 6.0
    assert table["provenance"]["check"]["worst_ratio"] <= 1.5e-4  # each step: half the 3e-4 target
    saved = load_profile(gw.profile)
    assert saved.crane.m2 == 6.0 and saved.erl is not None
    assert saved.erl.provenance is not None and saved.erl.provenance.crane.m2 == 6.0
    # The cycle plans with the new table: the setpoints of the first transition of a press
    # are the new table's shape at the measured rope length, not the old table's.
    assert gw.service.profile.erl == saved.erl
    if gateway_state(gw.service) is GatewayState.FAULT:
        # The solve's worker loads the 2 cores; a stalled PLC link during it latches a
        # fault, which has nothing to do with the table: reset it as an operator would.
        gw.service.request_reset()
        await until(lambda: gateway_state(gw.service) is GatewayState.IDLE, 5, "reset")
    seq = gw.service.telemetry.next_seq()
    gw.plc.operate("press_forward")
    await until(lambda: gw.service.moving(), 5, "the trolley to move")
    await asyncio.sleep(0.5)
    samples = gw.service.telemetry.since(seq)
    accelerating = [s for s in samples if s.state == GatewayState.ACCELERATING]
    start = accelerating[0]  # the cycle that saw the press and commanded v_max
    assert start.rope_length_m is not None and len(accelerating) >= 10

    def planned(plan: PayloadPlan) -> np.ndarray:
        assert plan.shaper is not None and start.rope_length_m is not None
        shape = plan.shaper.transition(start.rope_length_m)
        return np.array([plan.v_max * shape.value(s.t - start.t) for s in accelerating])

    setpoints = np.array([s.setpoint_mps for s in accelerating])
    new, old = planned(plan_payloads(saved)[0]), planned(plan_payloads(before)[0])
    assert np.abs(setpoints - new).max() < 1e-9
    assert np.abs(setpoints - old).max() > 1e-4


async def test_change_survives_a_restart(gw: Rig) -> None:
    body = {"hoist_speed_max_mps": 0.4}
    response = await gw.client.patch("/api/v1/config/control", json=body, headers=AUTH)
    assert response.status_code == 200, response.text
    await asyncio.to_thread(gw.service.stop)
    async with (
        started_service(gw.profile) as service,
        running_app(service, TOKEN, gw.profile.parent) as (_app, client),
    ):
        config = (await client.get("/api/v1/config")).json()
    assert config["control"]["hoist_speed_max_mps"] == 0.4
    assert config["control"]["cycle_s"] == 0.02  # left out of the patch: as it was


async def test_interrupted_write_leaves_the_previous_config(
    gw: Rig, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = gw.profile.read_bytes()

    def crash(*_args: object) -> None:
        raise OSError("simulated power cut during rename")

    monkeypatch.setattr(os, "replace", crash)
    response = await gw.client.patch(
        "/api/v1/config/control", json={"hoist_speed_max_mps": 0.4}, headers=AUTH
    )
    monkeypatch.undo()
    assert response.status_code == 500
    assert "not saved" in response.json()["detail"]
    assert gw.profile.read_bytes() == before
    config = (await gw.client.get("/api/v1/config")).json()
    assert config["control"]["hoist_speed_max_mps"] == 0.5
    # No temporary file left behind; the audit log (next to the profile) has the refusal.
    names = sorted(p.name for p in gw.profile.parent.iterdir())
    assert names == sorted([gw.profile.name, audit.DEFAULT_NAME])
