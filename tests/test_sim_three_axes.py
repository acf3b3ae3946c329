"""A third travel axis costs the simulator no code: the test profile's ``[axes.gantry]``,
its map rows and ``[simulator.axes.gantry]`` give the soft-PLC a third plane, drive, panel
and interlock, served over the gantry's own registers.

The gateway is played by writing the output image every 20 ms in stepping mode (as in
``test_sim_two_axes``), each axis's outputs spelled by the map's names.
"""

from __future__ import annotations

import asyncio
import csv
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from gateway.planning.freshness import check_tables_current
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.signal_names import SignalValues, outputs_from_signals, spell
from gateway.profiles import ControlConfig, Profile, load_profile
from sim_plant.commands import PayloadCommand, parse_command
from sim_plant.config import sim_config_from_profile
from sim_plant.drive_models import register_problem
from sim_plant.modbus_server import serve_modbus
from sim_plant.operator_api import create_app
from sim_plant.recorder import AXIS_COLUMNS, COLUMNS, Recorder
from sim_plant.scenario import ScenarioError, parse_scenario
from sim_plant.softplc import SoftPlc
from tests.sim_support import CYCLE_S, REPO

THREE_AXIS = REPO / "tests" / "profiles" / "three-axis-modbus.toml"
TWO_AXIS = REPO / "plc_profiles" / "lab-rig-2axis-modbus.toml"
AXES = ("trolley", "bridge", "gantry")
GANTRY_HZ = 0.15 * 50 / 0.30  # the gantry's v_max at its 50 Hz = 0.30 m/s


def three_axis_sim(recorder: Recorder | None = None) -> tuple[Profile, SoftPlc]:
    profile = load_profile(THREE_AXIS)
    return profile, SoftPlc.from_profile(
        profile, sim_config_from_profile(profile), recorder=recorder
    )


@dataclass
class Gateway:
    """Writes every axis's run and setpoint every 20 ms while the soft-PLC steps at 1 ms."""

    sim: SoftPlc
    setpoints_hz: dict[str, float] = field(default_factory=dict)  # the axes that run
    heartbeat: int = 0

    def _write(self) -> None:
        self.heartbeat = (self.heartbeat + 1) & 0xFFFF
        values: SignalValues = {"heartbeat": self.heartbeat}
        for axis in self.sim.axes:
            values[spell(axis, "run")] = axis in self.setpoints_hz
            values[spell(axis, "frequency_setpoint_hz")] = self.setpoints_hz.get(axis, 0.0)
        self.sim.image.accept_outputs(outputs_from_signals(values))

    def advance(self, seconds: float) -> None:
        cycle_steps = round(CYCLE_S / self.sim.config.step_s)
        for _ in range(self.sim.config.steps(seconds)):
            if self.sim.ticks % cycle_steps == 0:
                self._write()
            self.sim.step(self.sim.config.step_s)


def test_the_profile_has_three_axes_and_a_current_table_for_each_plane() -> None:
    profile, sim = three_axis_sim()
    assert profile.axis_names == AXES
    check_tables_current(profile)  # the gantry plane's ERL table was solved for its plane
    gantry = profile.payload(0, "gantry")
    assert gantry is not None and gantry.crane.l_p == pytest.approx(0.20)
    assert tuple(sim.axes) == AXES
    assert sim.axes["gantry"].plant.params == gantry.crane
    assert sim.axes["gantry"].plant.position_m == 0.5  # [simulator.axes.gantry]
    assert sim.axes["gantry"].unit.inverter.config.ramp_hz_per_s == 40.0
    assert register_problem(sim.config, profile.plc.modbus if profile.plc else None) is None


def test_a_gantry_move_moves_and_swings_the_gantry_plane_only() -> None:
    _, sim = three_axis_sim()
    gateway = Gateway(sim)
    gateway.advance(0.1)
    gateway.setpoints_hz = {"gantry": GANTRY_HZ}
    gateway.advance(1.5)
    gantry = sim.axes["gantry"].plant
    assert sim.image.inputs.axes["gantry"].speed_mps == pytest.approx(0.15, rel=1e-3)
    assert gantry.position_m > 0.5 + 0.15
    assert abs(gantry.theta1) > 1e-3  # the unshaped start swings its plane
    for other in ("trolley", "bridge"):
        plane = sim.axes[other].plant
        assert (plane.position_m, plane.speed_mps, plane.theta1, plane.theta2) == (0, 0, 0, 0)
    sensors = sim.image.sensors.axes
    assert sensors["gantry"].theta1_rad == gantry.theta1
    assert sensors["trolley"].theta1_rad == sensors["bridge"].theta1_rad == 0.0
    # One rope for every plane.
    assert {axis.plant.rope_length_m for axis in sim.axes.values()} == {1.0}


async def test_the_operator_presses_the_gantry_by_either_spelling() -> None:
    _, sim = three_axis_sim()
    transport = httpx.ASGITransport(app=create_app(sim))
    async with httpx.AsyncClient(transport=transport, base_url="http://sim") as client:
        for command in (
            {"do": "press_forward", "axis": "gantry"},
            {"do": "press_gantry_reverse"},
            {"do": "gantry_target", "position_m": 2.0},
            {"do": "speed_reference", "fraction": 0.5, "axis": "gantry"},
        ):
            assert (await client.post("/api/v1/operator", json=command)).status_code == 200
        sim.step(0.001)
        state = (await client.get("/api/v1/state")).json()
        refused = await client.post("/api/v1/operator", json={"do": "press_hoist_forward"})
    inputs = state["inputs"]
    assert (inputs["gantry_forward"], inputs["gantry_reverse"]) == (True, True)
    assert (inputs["gantry_target_position_m"], inputs["gantry_speed_reference"]) == (2.0, 0.5)
    assert not inputs["forward"] and not inputs["bridge_forward"]
    assert state["inputs"]["gantry_position_m"] == 0.5
    assert list(state["drives"]) == list(AXES)
    assert refused.status_code == 422
    assert refused.json()["detail"] == (
        "'press_forward' on axis 'hoist': this crane has no hoist axis "
        "(its axes: trolley, bridge, gantry)"
    )


@pytest.mark.parametrize(
    ("spelled", "read"),
    [
        ("press_bridge_go_to_target", ("press_go_to_target", "bridge")),
        ("release_gantry_forward", ("release_forward", "gantry")),
        ("gantry_drive_fault_clear", ("drive_fault_clear", "gantry")),
        ("drive_fault", ("drive_fault", "trolley")),
        ("press_fault_reset", ("press_fault_reset", None)),  # the crane's, not an axis's
        ("release_fault_reset", ("release_fault_reset", None)),
    ],
)
def test_an_action_with_the_axis_in_its_name_is_the_axis_command(
    spelled: str, read: tuple[str, str | None]
) -> None:
    command = parse_command({"do": spelled})
    assert (command.do, getattr(command, "axis", None)) == read


@pytest.mark.parametrize("spelled", ["press_trolley_forward", "trolley_target"])
def test_the_trolley_is_never_spelled_in_an_actions_name(spelled: str) -> None:
    with pytest.raises(ValueError, match="does not match any of the expected tags"):
        parse_command(
            {"do": spelled, "position_m": 1.0} if "target" in spelled else {"do": spelled}
        )


def test_a_gantry_drive_fault_stops_the_gantry_only() -> None:
    _, sim = three_axis_sim()
    gateway = Gateway(sim)
    gateway.advance(0.1)
    gateway.setpoints_hz = {"bridge": GANTRY_HZ, "gantry": GANTRY_HZ}
    gateway.advance(1.0)
    sim.apply(parse_command({"do": "gantry_drive_fault"}))
    gateway.advance(1.0)
    inputs = sim.image.inputs.axes
    assert inputs["gantry"].drive_fault and inputs["gantry"].speed_mps == 0.0
    assert not inputs["bridge"].drive_fault and inputs["bridge"].speed_mps > 0.1
    assert sim.snapshot().drives["gantry"].drive_fault


def test_a_scenario_for_the_gantry_needs_the_gantry() -> None:
    text = '[[action]]\nt = 0.5\ndo = "press_gantry_forward"\n'
    with pytest.raises(ScenarioError) as refused:
        parse_scenario(text, "s.toml", axes=load_profile(TWO_AXIS).axis_names)
    assert str(refused.value) == (
        "s.toml:3: action 1: do: 'press_forward' on axis 'gantry': this crane has no gantry "
        "axis (its axes: trolley, bridge)"
    )
    scenario = parse_scenario(text, "s.toml", axes=AXES)
    assert [(a.do, getattr(a, "axis", None)) for a in scenario.action] == [
        ("press_forward", "gantry")
    ]


def test_the_recording_has_the_gantry_columns(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    _, sim = three_axis_sim(Recorder(path, axes=AXES))
    gateway = Gateway(sim)
    gateway.advance(0.1)
    gateway.setpoints_hz = {"gantry": GANTRY_HZ}
    gateway.advance(1.0)
    assert sim.recorder is not None
    sim.recorder.close()
    with path.open(newline="") as file:
        reader = csv.DictReader(file)
        last = list(reader)[-1]
    assert tuple(reader.fieldnames or ()) == (
        *COLUMNS,
        *(f"bridge_{name}" for name in AXIS_COLUMNS),
        *(f"gantry_{name}" for name in AXIS_COLUMNS),
    )
    plane = sim.axes["gantry"].plant
    assert float(last["gantry_setpoint_hz"]) == pytest.approx(GANTRY_HZ)
    assert float(last["gantry_position_m"]) == pytest.approx(plane.position_m, rel=1e-8)
    assert float(last["gantry_theta1_rad"]) == pytest.approx(plane.theta1, rel=1e-8)
    assert float(last["bridge_speed_mps"]) == 0.0 and float(last["trolley_speed_mps"]) == 0.0


def test_a_payload_change_waits_for_the_gantry_and_changes_every_plane(tmp_path: Path) -> None:
    text = THREE_AXIS.read_text(encoding="utf-8") + (
        '\n[[payloads]]\nid = 1\nname = "short beam"\nl_p = 0.30\nl_2 = 0.70\nm2 = 3.0\n'
        "\n[payloads.bridge]\nl_p = 0.04\n\n[payloads.axes.gantry]\nl_p = 0.10\n"
    )
    path = tmp_path / "three-axis-two-payloads.toml"
    path.write_text(text, encoding="utf-8")
    profile = load_profile(path)
    sim = SoftPlc.from_profile(profile, sim_config_from_profile(profile))
    gateway = Gateway(sim)
    gateway.advance(0.1)
    gateway.setpoints_hz = {"gantry": GANTRY_HZ}
    gateway.advance(0.5)
    sim.apply(PayloadCommand(do="change_payload", id=1))
    assert sim.rigging.waiting_for is not None
    assert sim.rigging.waiting_for.startswith("gantry moving at")
    gateway.setpoints_hz = {}
    gateway.advance(1.0)
    assert sim.rigging.waiting_for is not None
    assert "in the gantry plane" in sim.rigging.waiting_for
    plane = sim.axes["gantry"].plant
    plane.theta1 = plane.theta2 = plane.omega1 = plane.omega2 = 0.0  # calmed by hand
    gateway.advance(0.02)
    assert sim.rigging.carried == 1 and sim.image.inputs.payload_id == 1
    for axis in AXES:
        payload = profile.payload(1, axis)
        assert payload is not None and sim.axes[axis].plant.params == payload.crane
    assert sim.axes["gantry"].plant.params.l_p == pytest.approx(0.10)


CONTROL = ControlConfig(
    cycle_s=0.2,
    request_timeout_s=0.19,
    plc_heartbeat_timeout_s=2.0,
    link_loss_s=1.0,
    plc_watchdog_s=2.0,
    reconnect_min_s=0.05,
    reconnect_max_s=0.2,
)


@pytest.mark.protocol
async def test_the_gantry_is_served_over_its_own_registers() -> None:
    """A gateway's Modbus link to the soft-PLC reads and writes the gantry's rows."""
    profile, sim = three_axis_sim()
    assert profile.plc is not None and profile.plc.modbus is not None
    async with await serve_modbus(sim.image, profile.plc.modbus, port=0) as handle:
        modbus_map = profile.plc.modbus.model_copy(update={"port": handle.port})
        link = ModbusLink(modbus_map, CONTROL)
        await link.start()
        try:
            for _ in range(200):
                if link.connected:
                    break
                await asyncio.sleep(0.01)
            assert link.connected
            for k in range(100):  # 2 s of the gantry at its cruise speed
                values: SignalValues = {"heartbeat": k + 1}  # beats from 1
                for axis in AXES:
                    values[spell(axis, "run")] = axis == "gantry" and k >= 5
                    values[spell(axis, "frequency_setpoint_hz")] = GANTRY_HZ
                await link.write_outputs(outputs_from_signals(values))
                sim.step(CYCLE_S)
            assert sim.image.outputs.axes["gantry"].run
            assert not sim.image.outputs.axes["bridge"].run
            inputs = await link.read_inputs()
            sensors = await link.read_sensors()
        finally:
            await link.close()
    plane = sim.axes["gantry"].plant
    assert inputs.axes["gantry"].speed_mps == pytest.approx(0.15, abs=1e-3)
    assert inputs.axes["gantry"].position_m == pytest.approx(plane.position_m, abs=1e-3)
    assert inputs.axes["bridge"].speed_mps == inputs.axes["trolley"].speed_mps == 0.0
    assert sensors is not None
    assert sensors.axes["gantry"].theta1_rad == pytest.approx(plane.theta1, rel=1e-6)
    assert abs(sensors.axes["gantry"].theta1_rad) > 1e-4
    assert sensors.axes["bridge"].theta1_rad == sensors.axes["trolley"].theta1_rad == 0.0
