"""REST per axis, through the ASGI app against a real soft-PLC and a real gateway.

The two-axis case is the two-axis lab profile (bridge on zv-zv) against the two-axis
soft-PLC: the trolley moves first, then the bridge joins, and one stop brings both to rest.
The one-axis case is the lab rig, unchanged for its clients: every field it had at the
top level (the trolley's), and its one axis alone under ``axes``.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from gateway.codes import GatewayState
from gateway.profiles import load_profile
from tests.api_support import AUTH, Rig, gateway_state, rig, serving
from tests.sim_support import until
from tests.test_api_telemetry import sse_samples

pytestmark = [pytest.mark.hil]

AXIS_FIELDS = {
    "state",
    "fault_code",
    "setpoint_mps",
    "speed_mps",
    "frequency_setpoint_hz",
    "theta1_deg",
    "theta2_deg",
    "dmp_deg",
}


@pytest.fixture
async def two(tmp_path: Path) -> AsyncIterator[Rig]:
    async with rig(tmp_path, two_axis=True) as running:
        yield running


@pytest.fixture
async def one(tmp_path: Path) -> AsyncIterator[Rig]:
    async with rig(tmp_path) as running:
        yield running


async def metric_values(gw: Rig) -> dict[tuple[str, frozenset[tuple[str, str]]], float]:
    text = (await gw.client.get("/metrics")).text
    return {
        (sample.name, frozenset(sample.labels.items())): sample.value
        for family in text_string_to_metric_families(text)
        for sample in family.samples
    }


async def test_state_telemetry_and_metrics_show_both_axes(two: Rig) -> None:
    profile = load_profile(two.profile)
    state = (await two.client.get("/api/v1/state")).json()
    assert state["axes"] == ["trolley", "bridge"]
    axes = state["supervisor"]["axes"]
    assert set(axes) == {"trolley", "bridge"}
    bridge, trolley = axes["bridge"], axes["trolley"]
    assert (bridge["method"], trolley["method"]) == ("zv-zv", "erl")
    assert bridge["state"] == trolley["state"] == int(GatewayState.IDLE)
    payloads = {axis: profile.payload(0, axis) for axis in ("trolley", "bridge")}
    assert payloads["bridge"] is not None and payloads["trolley"] is not None
    assert bridge["v_max_mps"] == pytest.approx(payloads["bridge"].crane.v_max)
    assert trolley["v_max_mps"] == pytest.approx(payloads["trolley"].crane.v_max)
    assert {bridge["fault"], bridge["refusal"], bridge["setpoint_mps"]} == {0}
    assert bridge["refusal_text"] == trolley["refusal_text"] == "no fault"
    assert state["supervisor"]["fault_axis"] is None

    await until(lambda: two.service.telemetry.next_seq() > 10, 5, "10 cycles")
    samples = (await two.client.get("/api/v1/telemetry", params={"limit": 10})).json()["samples"]
    for sample in samples:
        bridge = sample["axes"]["bridge"]
        assert bridge["state"] == int(GatewayState.IDLE)
        assert bridge["setpoint_mps"] == bridge["frequency_setpoint_hz"] == 0.0
        assert bridge["speed_mps"] == 0.0  # the bridge's input at its default

    metrics = await metric_values(two)
    crane = profile.name
    for axis in ("trolley", "bridge"):
        labels = frozenset({"crane": crane, "axis": axis}.items())
        assert metrics[("crane_axis_state", labels)] == float(GatewayState.IDLE)
        assert metrics[("crane_axis_setpoint_meters_per_second", labels)] == 0.0


async def test_the_live_stream_carries_the_bridge_over_a_real_server(two: Rig) -> None:
    async with (
        serving(two.app) as server,
        httpx.AsyncClient(base_url=server.url, timeout=5) as client,
        client.stream("GET", "/api/v1/telemetry/stream") as response,
    ):
        samples = await sse_samples(response, 10)
    assert {s["axes"]["bridge"]["state"] for s in samples} == {int(GatewayState.IDLE)}
    assert {s["axes"]["bridge"]["setpoint_mps"] for s in samples} == {0.0}
    assert set(samples[0]["axes"]) == {"trolley", "bridge"}
    assert set(samples[0]["axes"]["bridge"]) >= AXIS_FIELDS


async def test_a_trolley_move_and_the_stop_are_seen_per_axis(two: Rig) -> None:
    two.plc.operate("press_forward")
    moving = (GatewayState.ACCELERATING, GatewayState.CRUISING)
    await until(lambda: gateway_state(two.service) in moving, 5, "the trolley to move")
    await until(lambda: two.service.snapshot().supervisor.setpoint_mps > 0.01, 5, "a setpoint")
    state = (await two.client.get("/api/v1/state")).json()["supervisor"]
    assert state["axes"]["trolley"]["state"] in moving and state["axes"]["trolley"]["direction"]
    assert state["axes"]["bridge"]["state"] == int(GatewayState.IDLE)
    assert state["axes"]["trolley"]["setpoint_mps"] == state["setpoint_mps"]
    stream = (await two.client.get("/api/v1/telemetry", params={"limit": 5})).json()
    assert {s["axes"]["bridge"]["setpoint_mps"] for s in stream["samples"]} == {0.0}
    assert stream["samples"][-1]["setpoint_mps"] > 0.0
    two.plc.operate("press_bridge_forward")  # the bridge joins: a diagonal move

    def bridge_setpoint() -> float:
        return two.service.snapshot().supervisor.axes["bridge"].setpoint_mps

    await until(lambda: bridge_setpoint() > 0.01, 5, "the bridge to move")
    state = (await two.client.get("/api/v1/state")).json()["supervisor"]
    assert state["axes"]["bridge"]["state"] in moving and state["axes"]["bridge"]["direction"] == 1
    stream = (await two.client.get("/api/v1/telemetry", params={"limit": 5})).json()
    assert stream["samples"][-1]["axes"]["bridge"]["setpoint_mps"] > 0.0
    assert (await two.client.post("/api/v1/stop", headers=AUTH)).status_code == 202
    await until(lambda: not two.service.moving(), 10, "every axis to stop")
    await asyncio.sleep(0.1)  # the events are derived every 50 ms
    events = (await two.client.get("/api/v1/events")).json()["events"]
    stop = next(e["seq"] for e in events if e["kind"] == "command")
    for axis in ("trolley", "bridge"):
        states = [e for e in events if e["kind"] == "state" and e["axis"] == axis]
        changes = [(e["data"]["previous_state"], e["data"]["state"]) for e in states]
        assert ("IDLE", "ACCELERATING") in changes, states
        assert any(e["text"].startswith(f"{axis} accelerating") for e in states), states
        after_stop = [e for e in events if e["seq"] > stop and e["axis"] == axis]
        assert after_stop[0]["data"]["state"] == "STOPPING", after_stop
        assert after_stop[0]["text"] == f"{axis} stopping", after_stop
    for do in ("release_forward", "release_bridge_forward"):
        two.plc.operate(do)


async def test_a_one_axis_crane_shows_its_one_axis_and_no_bridge(one: Rig) -> None:
    state = (await one.client.get("/api/v1/state")).json()
    assert state["axes"] == ["trolley"]
    assert set(state["supervisor"]["axes"]) == {"trolley"}
    assert state["supervisor"]["axes"]["trolley"]["state"] == state["supervisor"]["state"]
    await until(lambda: one.service.telemetry.next_seq() > 5, 5, "5 cycles")
    sample = (await one.client.get("/api/v1/telemetry", params={"limit": 1})).json()["samples"][0]
    assert list(sample["axes"]) == ["trolley"]
    assert not [name for name in sample if "bridge" in name]
    assert sample["trolley_speed_mps"] is not None
    trolley = sample["axes"]["trolley"]
    assert set(trolley) >= AXIS_FIELDS
    assert trolley["speed_mps"] == sample["trolley_speed_mps"]  # the one-axis view
    assert trolley["setpoint_mps"] == sample["setpoint_mps"]
    per_axis = {labels for name, labels in await metric_values(one) if name == "crane_axis_state"}
    crane = load_profile(one.profile).name
    assert per_axis == {frozenset({"crane": crane, "axis": "trolley"}.items())}
    events = (await one.client.get("/api/v1/events")).json()["events"]
    assert {e["axis"] for e in events} == {None}
    idle = [e for e in events if e["kind"] == "state" and e["data"]["state"] == "IDLE"]
    assert idle and all(e["text"].startswith("trolley ") for e in idle), idle
