"""The soft-PLC carries a selectable payload: it swings that payload and serves its id.

The profile is the lab rig with the short beam of docs/DESIGN.md section 4.7 as payload 1,
written per test (the shipped profiles get their recipes and tables elsewhere). Served ids
are read back with the gateway's own links over real loopback sockets.
"""

from __future__ import annotations

import math
from pathlib import Path

import httpx
import numpy as np
import pytest

from gateway.physics.modes import linear_modes
from gateway.plc.link import LinkState
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.opcua_link import OpcUaLink
from gateway.profiles import Profile, load_profile
from sim_plant.commands import PayloadCommand
from sim_plant.config import SimConfig, SimConfigError, sim_config_from_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.operator_api import create_app
from sim_plant.scenario import ScenarioError, parse_scenario
from sim_plant.softplc import SoftPlc
from tests.sim_support import (
    CRUISE_HZ,
    LAB_RIG_OPCUA,
    LOOPBACK_CONTROL,
    ScriptedGateway,
    lab_rig,
    opcua_server,
    two_payload_profile,
    until,
)

CONTROL = LOOPBACK_CONTROL
BEAM = PayloadCommand(do="change_payload", id=1)


@pytest.fixture
def profile(tmp_path: Path) -> Profile:
    return load_profile(two_payload_profile(tmp_path))


def sim_on(profile: Profile, **config: object) -> SoftPlc:
    return SoftPlc.from_profile(profile, SimConfig.model_validate(config))


def cruising(sim: SoftPlc) -> ScriptedGateway:
    """The scripted gateway with the trolley cruising at 0.176 m/s (ramp 0.6 s)."""
    gateway = ScriptedGateway(sim)
    gateway.advance(0.1)
    gateway.run, gateway.setpoint_hz = True, CRUISE_HZ
    gateway.advance(1.0)
    return gateway


# --- which payload hangs at the start -----------------------------------------------------


def test_the_simulator_table_chooses_the_payload_on_the_hook(tmp_path: Path) -> None:
    profile = load_profile(two_payload_profile(tmp_path, payload_id=1))
    config = sim_config_from_profile(profile)
    sim = SoftPlc.from_profile(profile, config)
    assert config.payload_id == 1 and sim.rigging.carried == 1
    assert sim.plant.params == profile.payload(1).crane != profile.crane
    assert sim.image.inputs.payload_id == 1 and sim.snapshot().payload_id == 1


@pytest.mark.parametrize(
    ("profile_payloads", "payload_id", "words"),
    [
        (True, 2, "p.toml: simulator.payload_id: no payload 2 on this crane (its payloads: 0, 1)"),
        (False, 1, "p.toml: simulator.payload_id: no payload 1 on this crane (its payloads: 0)"),
        (True, 16, "p.toml: simulator.payload_id: Input should be less than or equal to 15"),
    ],
)
def test_the_simulator_table_refuses_a_payload_the_profile_lacks(
    profile: Profile, profile_payloads: bool, payload_id: int, words: str
) -> None:
    chosen = profile if profile_payloads else profile.model_copy(update={"payloads": ()})
    changed = chosen.model_copy(update={"simulator": {"payload_id": payload_id}})
    with pytest.raises(SimConfigError) as error:
        sim_config_from_profile(changed, "p.toml")
    assert str(error.value) == words


def test_a_soft_plc_without_that_payload_refuses_to_start() -> None:
    with pytest.raises(ValueError, match=r"no payload 1 on this crane \(its payloads: 0\)"):
        SoftPlc(lab_rig(), SimConfig(payload_id=1))


# --- the change: at rest at once, otherwise when the crane comes to rest -------------------


def test_a_change_at_rest_hooks_the_payload_at_once_and_the_plc_reports_it(
    profile: Profile,
) -> None:
    sim = sim_on(profile)
    sim.step(0.1)
    sim.apply(BEAM)
    assert sim.rigging.carried == 1 and sim.rigging.pending is None
    assert sim.plant.params == profile.payload(1).crane
    sim.step(0.001)  # the PLC publishes it with its next scan
    assert sim.image.inputs.payload_id == 1


def test_a_change_while_moving_waits_for_the_trolley_and_then_for_the_swing(
    profile: Profile,
) -> None:
    sim = sim_on(profile)
    gateway = cruising(sim)
    sim.apply(BEAM)
    state = sim.snapshot()
    assert (state.payload_id, state.payload_pending) == (0, 1)
    assert state.payload_waiting_for == "trolley moving at 0.176 m/s"
    gateway.run = False
    gateway.advance(2.0)  # stopped with the drive's plain ramp: the load keeps swinging
    state = sim.snapshot()
    assert sim.plant.speed_mps == 0 and state.payload_pending == 1
    assert state.payload_waiting_for is not None
    swing = float(state.payload_waiting_for.split()[2])
    assert state.payload_waiting_for == f"load swinging {swing:.2f} deg (limit 0.50 deg)"
    assert 1.0 < swing < 10.0  # a start and a stop, each leaving about 2 deg
    assert sim.image.inputs.payload_id == 0  # the PLC reports the load that hangs
    sim.apply(PayloadCommand(do="change_payload", id=0))  # asking for payload 0 cancels
    assert sim.rigging.pending is None and sim.snapshot().payload_waiting_for is None


def test_a_waiting_change_happens_once_trolley_and_swing_are_within_the_limit(
    profile: Profile,
) -> None:
    sim = sim_on(profile, payload_change_max_swing_deg=10.0)
    gateway = cruising(sim)
    sim.apply(BEAM)
    gateway.run = False
    while sim.plant.speed_mps != 0:
        assert sim.rigging.carried == 0
        gateway.advance(0.001)
    gateway.advance(0.010)  # a waiting change looks every 10 ms
    assert sim.rigging.carried == 1 and sim.rigging.pending is None
    assert sim.plant.swing_amplitude_rad() == 0  # hooked on hanging still
    gateway.advance(0.001)
    assert sim.image.inputs.payload_id == 1


def test_a_scenario_changes_the_payload_at_its_time(profile: Profile) -> None:
    text = '[[action]]\nt = 0.5\ndo = "change_payload"\nid = 1\n'
    scenario = parse_scenario(text, "s.toml", profile.crane, profile.payload_ids)
    sim = SoftPlc.from_profile(profile, scenario=scenario)
    sim.step(0.499)
    assert sim.image.inputs.payload_id == 0
    sim.step(0.002)
    assert sim.image.inputs.payload_id == 1


def test_a_scenario_naming_a_payload_the_profile_lacks_is_refused(profile: Profile) -> None:
    text = (
        '[[action]]\nt = 1\ndo = "press_forward"\n'
        '[[action]]\nt = 2\ndo = "change_payload"\nid = 2\n'
    )
    with pytest.raises(ScenarioError) as error:
        parse_scenario(text, "s.toml", profile.crane, profile.payload_ids)
    assert str(error.value) == (
        "s.toml:7: action 2: id: no payload 2 on this crane (its payloads: 0, 1)"
    )


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        ('[[action]]\nt = 1\ndo = "change_payload"\n', 1, "action 1: 'id' is missing"),
        ('[[action]]\nt = 1\ndo = "change_payload"\nid = 16\n', 4, "less than or equal to 15"),
    ],
)
def test_a_malformed_payload_action_is_refused(text: str, line: int, words: str) -> None:
    with pytest.raises(ScenarioError) as error:
        parse_scenario(text, "s.toml")
    assert str(error.value).startswith(f"s.toml:{line}: ") and words in str(error.value)


# --- the physics: the plant swings the payload on the hook ---------------------------------


def first_mode_period(sim: SoftPlc, gateway: ScriptedGateway, seconds: float) -> float:
    """Mean spacing of the DMP angle's zero crossings while the trolley cruises, times 2."""
    times, angles = [], []
    for _ in range(sim.config.steps(seconds)):
        gateway.advance(sim.config.step_s)
        times.append(sim.time_s)
        angles.append(
            sim.image.sensors.axes["trolley"].theta1_rad
            + sim.image.sensors.axes["trolley"].theta2_rad
        )
    t, a = np.array(times), np.array(angles)
    sign_change = np.nonzero(np.signbit(a[:-1]) != np.signbit(a[1:]))[0]
    crossings = t[sign_change] - a[sign_change] * (t[1] - t[0]) / (
        a[sign_change + 1] - a[sign_change]
    )
    assert len(crossings) >= 8
    return 2 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)


@pytest.mark.parametrize("payload_id", [0, 1])
def test_the_plant_swings_with_the_first_mode_of_the_payload_on_the_hook(
    profile: Profile, payload_id: int
) -> None:
    """After a velocity step the free swing at l1 = 1 m has the period 2 pi / omega1 of the
    linear model with the carried payload: 2.72 s with payload 0, 2.57 s with the beam."""
    sim = sim_on(profile)
    sim.step(0.1)
    sim.apply(PayloadCommand(do="change_payload", id=payload_id))
    gateway = cruising(sim)
    measured = first_mode_period(sim, gateway, 12.0)
    expected = {
        pid: 2 * math.pi / float(linear_modes(profile.payload(pid).crane, [1.0]).omega1[0])
        for pid in (0, 1)
    }
    other = expected[1 - payload_id]
    assert abs(expected[0] / expected[1] - 1) > 0.04  # the two payloads are told apart
    assert measured == pytest.approx(expected[payload_id], rel=0.01)
    assert abs(measured / other - 1) > 0.03


# --- the operator API ---------------------------------------------------------------------


def client(sim: SoftPlc) -> httpx.AsyncClient:
    return httpx.AsyncClient(
        transport=httpx.ASGITransport(app=create_app(sim)), base_url="http://sim"
    )


async def test_put_payload_changes_it_at_rest_and_the_state_shows_it(profile: Profile) -> None:
    sim = sim_on(profile)
    async with client(sim) as http:
        response = await http.put("/api/v1/payload", json={"id": 1})
        assert response.status_code == 200
        assert response.json()["payload_id"] == 1 and response.json()["payload_pending"] is None
        sim.step(0.001)
        assert (await http.get("/api/v1/state")).json()["inputs"]["payload_id"] == 1
        back = await http.post("/api/v1/operator", json={"do": "change_payload", "id": 0})
        assert back.status_code == 200 and back.json()["payload_id"] == 0


async def test_put_payload_while_moving_is_accepted_and_waits(profile: Profile) -> None:
    sim = sim_on(profile)
    cruising(sim)
    async with client(sim) as http:
        response = await http.put("/api/v1/payload", json={"id": 1})
    assert response.status_code == 202
    state = response.json()
    assert (state["payload_id"], state["payload_pending"]) == (0, 1)
    assert state["payload_waiting_for"].startswith("trolley moving")


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ({"id": 2}, "no payload 2 on this crane (its payloads: 0, 1)"),
        ({"id": 16}, "less than or equal to 15"),
        ({"id": -1}, "greater than or equal to 0"),
        ({"payload": 1}, "Field required"),
    ],
)
async def test_put_payload_refuses_a_payload_the_crane_lacks(
    profile: Profile, body: dict, words: str
) -> None:
    sim = sim_on(profile)
    async with client(sim) as http:
        response = await http.put("/api/v1/payload", json=body)
    assert response.status_code == 422
    assert words in str(response.json()["detail"])
    assert sim.rigging.carried == 0 and sim.rigging.pending is None


# --- the id on the wire, read by the gateway's own links ----------------------------------


@pytest.mark.protocol
async def test_the_carried_payload_is_served_over_modbus(tmp_path: Path) -> None:
    profile = load_profile(two_payload_profile(tmp_path, payload_id=1))
    sim = SoftPlc.from_profile(profile, sim_config_from_profile(profile))
    modbus_map = profile.plc.modbus
    server = await serve_modbus(sim.image, modbus_map, port=0)
    link = ModbusLink(modbus_map.model_copy(update={"port": server.port}), CONTROL)
    try:
        await link.start()
        await until(lambda: link.state is LinkState.CONNECTED)
        inputs = await link.read_inputs()
        assert inputs.payload_id == 1
        assert inputs.estop_ok and inputs.axes["trolley"].drive_ready and inputs.remote_enable
        sim.apply(PayloadCommand(do="change_payload", id=0))
        sim.step(0.001)
        assert (await link.read_inputs()).payload_id == 0
    finally:
        await link.close()
        await server.stop()


@pytest.mark.protocol
async def test_the_carried_payload_is_served_over_opcua(tmp_path: Path) -> None:
    profile = load_profile(two_payload_profile(tmp_path, payload_id=1))
    sim = SoftPlc.from_profile(profile, sim_config_from_profile(profile))
    opcua_map = load_profile(LAB_RIG_OPCUA).plc.opcua
    async with opcua_server(sim.image, opcua_map) as served:
        link = OpcUaLink(served.map, CONTROL)
        try:
            await link.start()
            await until(lambda: link.connected)
            inputs = await link.read_inputs()
            assert inputs.payload_id == 1 and inputs.estop_ok
            sim.apply(PayloadCommand(do="change_payload", id=0))
            sim.step(0.001)
            await served.server.publish()
            assert (await link.read_inputs()).payload_id == 0
        finally:
            await link.close()
