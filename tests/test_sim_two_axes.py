"""The soft-PLC's bridge axis in stepping mode: two decoupled planes, two drives, one PLC.

The gateway is played by writing the output image every 20 ms, as ``tests.sim_support``'s
scripted gateway does for the trolley, here with the bridge's outputs beside it.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from gateway.plc.signal_names import AxisName, outputs_from_signals, spell
from gateway.profiles import load_profile
from sim_plant.commands import (
    AxisCommand,
    HoistCommand,
    PayloadCommand,
    SimpleCommand,
    SpeedReferenceCommand,
    TargetCommand,
)
from sim_plant.config import SimConfigError, sim_config_from_profile
from sim_plant.drive_models import register_problem
from sim_plant.operator_api import create_app
from sim_plant.recorder import AXIS_COLUMNS, COLUMNS, Recorder
from sim_plant.scenario import ScenarioError, parse_scenario
from sim_plant.softplc import SoftPlc
from tests.sim_support import CRUISE_HZ, CYCLE_S, LAB_RIG_MODBUS, REPO

TWO_AXIS = REPO / "plc_profiles" / "lab-rig-2axis-modbus.toml"


def two_axis_sim(profile_path: Path = TWO_AXIS, recorder: Recorder | None = None) -> SoftPlc:
    profile = load_profile(profile_path)
    return SoftPlc.from_profile(profile, sim_config_from_profile(profile), recorder=recorder)


@dataclass
class Axis:
    run: bool = False
    reverse: bool = False
    setpoint_hz: float = 0.0
    fault_reset: bool = False


@dataclass
class TwoAxisGateway:
    """Writes both axes' outputs every 20 ms while the soft-PLC steps at 1 ms."""

    sim: SoftPlc
    trolley: Axis = field(default_factory=Axis)
    bridge: Axis = field(default_factory=Axis)
    alive: bool = True
    heartbeat: int = 0

    def _write(self) -> None:
        if self.alive:
            self.heartbeat = (self.heartbeat + 1) & 0xFFFF
        values: dict[str, object] = {"heartbeat": self.heartbeat}
        axes: tuple[tuple[AxisName, Axis], ...] = (
            ("trolley", self.trolley),
            ("bridge", self.bridge),
        )
        for name, axis in axes:
            values[spell(name, "run")] = axis.run
            values[spell(name, "reverse")] = axis.reverse
            values[spell(name, "frequency_setpoint_hz")] = axis.setpoint_hz
            values[spell(name, "fault_reset")] = axis.fault_reset
        self.sim.image.accept_outputs(outputs_from_signals(values))

    def advance(self, seconds: float) -> None:
        cycle_steps = round(CYCLE_S / self.sim.config.step_s)
        for _ in range(self.sim.config.steps(seconds)):
            if self.sim.ticks % cycle_steps == 0:
                self._write()
            self.sim.step(self.sim.config.step_s)


def planes(sim: SoftPlc) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(trolley plane, bridge plane): position, speed and swing state of each."""
    return tuple(
        (p.position_m, p.speed_mps, p.theta1, p.theta2, p.omega1, p.omega2)
        for p in (sim.plant, sim.axes["bridge"].plant)
    )  # type: ignore[return-value]


def move(sim: SoftPlc, trolley: bool, bridge: bool) -> list[tuple[tuple[float, ...], ...]]:
    """Cruise the chosen axes for 1.5 s and stop them, sampling both planes every 10 ms."""
    gateway = TwoAxisGateway(sim)
    gateway.advance(0.1)
    trace = []
    for step in range(300):
        on = step < 150
        gateway.trolley.run, gateway.trolley.setpoint_hz = trolley and on, CRUISE_HZ
        gateway.bridge.run, gateway.bridge.setpoint_hz = bridge and on, CRUISE_HZ
        gateway.advance(0.01)
        trace.append(planes(sim))
    return trace


def test_a_bridge_move_swings_the_bridge_plane_only() -> None:
    sim = two_axis_sim()
    trace = move(sim, trolley=False, bridge=True)
    assert all(trolley == (0.0,) * 6 for trolley, _ in trace)
    bridge = trace[-1][1]
    assert bridge[0] > 0.2  # it travelled
    assert max(abs(b[2]) for _, b in trace) > 0.005  # and it swung


def test_a_trolley_move_swings_the_trolley_plane_only_as_on_the_one_axis_rig() -> None:
    sim = two_axis_sim()
    trace = move(sim, trolley=True, bridge=False)
    assert all(bridge == (0.0,) * 6 for _, bridge in trace)
    one_axis_profile = load_profile(LAB_RIG_MODBUS)
    one_axis = SoftPlc.from_profile(one_axis_profile, sim_config_from_profile(one_axis_profile))
    gateway = TwoAxisGateway(one_axis)
    gateway.advance(0.1)
    for step in range(300):
        gateway.trolley.run, gateway.trolley.setpoint_hz = step < 150, CRUISE_HZ
        gateway.advance(0.01)
        plant = one_axis.plant
        assert trace[step][0] == (
            plant.position_m,
            plant.speed_mps,
            plant.theta1,
            plant.theta2,
            plant.omega1,
            plant.omega2,
        )


def test_a_diagonal_move_swings_each_plane_like_its_single_axis_move() -> None:
    diagonal = move(two_axis_sim(), trolley=True, bridge=True)
    trolley_only = move(two_axis_sim(), trolley=True, bridge=False)
    bridge_only = move(two_axis_sim(), trolley=False, bridge=True)
    assert [t for t, _ in diagonal] == [t for t, _ in trolley_only]
    assert [b for _, b in diagonal] == [b for _, b in bridge_only]
    # The planes differ: the bridge plane's load is nearly a point mass, the trolley's a beam.
    assert diagonal[-1][0][2:] != diagonal[-1][1][2:]


def test_the_rope_is_one_rope_for_both_planes() -> None:
    sim = two_axis_sim()
    sim.apply(AxisCommand(do="press_forward", axis="bridge"))
    sim.apply(HoistCommand(do="hoist", length_m=0.6))
    bridge = sim.axes["bridge"].plant
    for _ in range(60):
        sim.step(0.1)
        assert bridge.rope_length_m == sim.plant.rope_length_m
        assert bridge.rope_speed_mps == sim.plant.rope_speed_mps
    assert sim.plant.rope_length_m == pytest.approx(0.6, abs=1e-9)


def cruising() -> tuple[SoftPlc, TwoAxisGateway]:
    sim = two_axis_sim()
    gateway = TwoAxisGateway(sim)
    gateway.advance(0.1)
    for axis in (gateway.trolley, gateway.bridge):
        axis.run, axis.setpoint_hz = True, CRUISE_HZ
    gateway.advance(1.5)
    inputs = sim.image.inputs
    assert inputs.axes["trolley"].speed_mps == pytest.approx(0.176, rel=1e-3)
    assert inputs.axes["bridge"].speed_mps == pytest.approx(0.176, rel=1e-3)
    return sim, gateway


def test_an_estop_stops_both_drives_on_the_emergency_ramp() -> None:
    sim, gateway = cruising()
    sim.apply(SimpleCommand(do="estop"))
    gateway.advance(0.8)  # 0.176 m/s at 0.9 m/s^2: 0.2 s, the lag's tail to rest 0.45 s
    inputs = sim.image.inputs
    assert inputs.axes["trolley"].speed_mps == inputs.axes["bridge"].speed_mps == 0.0
    assert (
        not inputs.estop_ok
        and not inputs.axes["trolley"].drive_ready
        and not inputs.axes["bridge"].drive_ready
    )


def test_a_watchdog_trip_stops_both_drives_and_either_reset_acknowledges_it() -> None:
    sim, gateway = cruising()
    gateway.alive = False
    gateway.advance(1.5)  # 0.2 s to trip, 0.6 s on the normal ramp, the lag's tail
    inputs = sim.image.inputs
    assert sim.plc.watchdog_tripped
    assert inputs.axes["trolley"].speed_mps == inputs.axes["bridge"].speed_mps == 0.0
    # the map carries the trip on its own bit: the drives' fault bits stay their own
    assert inputs.plc_watchdog_tripped
    assert not (inputs.axes["trolley"].drive_fault or inputs.axes["bridge"].drive_fault)
    gateway.alive = True
    for axis in (gateway.trolley, gateway.bridge):
        axis.run = False
    gateway.advance(0.1)
    gateway.bridge.fault_reset = True
    gateway.advance(CYCLE_S)
    gateway.bridge.fault_reset = False
    gateway.advance(0.1)
    assert not sim.plc.watchdog_tripped and not sim.image.inputs.plc_watchdog_tripped
    assert (
        not sim.image.inputs.axes["trolley"].drive_fault
        and not sim.image.inputs.axes["bridge"].drive_fault
    )


def test_a_drive_fault_on_one_axis_shows_and_stops_on_that_axis_only() -> None:
    sim, gateway = cruising()
    sim.apply(AxisCommand(do="drive_fault", axis="bridge"))
    gateway.advance(0.8)
    inputs = sim.image.inputs
    assert inputs.axes["bridge"].drive_fault and not inputs.axes["bridge"].drive_ready
    assert not inputs.axes["trolley"].drive_fault and inputs.axes["trolley"].drive_ready
    assert inputs.axes["bridge"].speed_mps == 0.0
    assert inputs.axes["trolley"].speed_mps == pytest.approx(0.176, rel=1e-3)
    state = sim.snapshot()
    assert state.drives["bridge"].drive_fault and not state.drive_fault
    assert not state.drives["trolley"].drive_fault
    # The trolley's reset does not acknowledge the bridge's drive; the bridge's does.
    sim.apply(AxisCommand(do="drive_fault_clear", axis="bridge"))
    gateway.trolley.fault_reset = True
    gateway.advance(CYCLE_S)
    gateway.trolley.fault_reset = False
    gateway.advance(CYCLE_S)
    assert sim.image.inputs.axes["bridge"].drive_fault
    gateway.bridge.fault_reset, gateway.bridge.run = True, False
    gateway.advance(CYCLE_S)
    gateway.bridge.fault_reset = False
    gateway.advance(CYCLE_S)
    assert not sim.image.inputs.axes["bridge"].drive_fault
    # A reset never restarts the axis: run must be seen low first (it was), then high.
    gateway.bridge.run = True
    gateway.advance(1.5)
    assert sim.image.inputs.axes["bridge"].speed_mps == pytest.approx(0.176, rel=1e-3)
    sim.apply(AxisCommand(do="drive_fault"))
    gateway.advance(0.5)
    assert (
        sim.image.inputs.axes["trolley"].drive_fault
        and not sim.image.inputs.axes["bridge"].drive_fault
    )
    assert sim.image.inputs.axes["bridge"].speed_mps == pytest.approx(0.176, rel=1e-3)


@pytest.mark.parametrize("signed", [False, True], ids=["reverse_bit", "signed"])
def test_the_bridge_reverses_by_its_reverse_bit_or_a_negative_setpoint(signed: bool) -> None:
    """Each mode as the bridge's inverter table says; the trolley's stays reverse_bit."""
    profile = load_profile(TWO_AXIS)
    assert profile.bridge is not None and profile.inverter.direction == "reverse_bit"
    inverter = profile.bridge.inverter.model_copy(
        update={"direction": "signed" if signed else "reverse_bit"}
    )
    bridge = profile.bridge.model_copy(update={"inverter": inverter})
    profile = profile.model_copy(update={"bridge": bridge})
    sim = SoftPlc.from_profile(profile, sim_config_from_profile(profile))
    gateway = TwoAxisGateway(sim)
    gateway.advance(0.1)
    gateway.bridge.run = True
    if signed:
        gateway.bridge.setpoint_hz = -CRUISE_HZ
    else:
        gateway.bridge.reverse, gateway.bridge.setpoint_hz = True, CRUISE_HZ
    gateway.advance(1.5)
    inputs = sim.image.inputs
    assert inputs.axes["bridge"].speed_mps == pytest.approx(-0.176, rel=1e-3)
    assert inputs.axes["bridge"].drive_frequency_hz == pytest.approx(-CRUISE_HZ, rel=1e-9)
    assert inputs.axes["bridge"].position_m < -0.15
    assert inputs.axes["trolley"].speed_mps == 0.0


def test_the_bridge_setpoint_is_limited_at_its_drives_maximum() -> None:
    sim = two_axis_sim()
    gateway = TwoAxisGateway(sim)
    gateway.advance(0.1)
    gateway.bridge.run, gateway.bridge.setpoint_hz = True, 400.0
    gateway.advance(2.0)
    assert sim.image.inputs.axes["bridge"].drive_frequency_hz == pytest.approx(50.0)
    last = sim.limit_report.last
    assert [(v.signal, v.applied) for v in last] == [("bridge_frequency_setpoint_hz", 50.0)]


def test_the_bridge_buttons_and_pendant_values_reach_the_inputs() -> None:
    sim = two_axis_sim()
    for do in ("press_forward", "press_reverse", "press_go_to_target"):
        sim.apply(AxisCommand.model_validate({"do": do, "axis": "bridge"}))
    sim.apply(SpeedReferenceCommand(do="speed_reference", fraction=0.5, axis="bridge"))
    sim.apply(TargetCommand(do="target", position_m=2.5, axis="bridge"))
    sim.step(0.001)
    inputs = sim.image.inputs
    assert (
        inputs.axes["bridge"].forward,
        inputs.axes["bridge"].reverse,
        inputs.axes["bridge"].go_to_target,
    ) == (
        True,
        True,
        True,
    )
    assert (inputs.axes["bridge"].speed_reference, inputs.axes["bridge"].target_position_m) == (
        0.5,
        2.5,
    )
    assert (
        inputs.axes["trolley"].forward,
        inputs.axes["trolley"].reverse,
        inputs.axes["trolley"].go_to_target,
    ) == (False, False, False)
    assert (inputs.axes["trolley"].speed_reference, inputs.axes["trolley"].target_position_m) == (
        0.0,
        0.0,
    )
    sim.apply(AxisCommand(do="release_forward", axis="bridge"))
    sim.step(0.001)
    assert not sim.image.inputs.axes["bridge"].forward and sim.image.inputs.axes["bridge"].reverse


@pytest.mark.parametrize(
    ("command", "canonical"),
    [
        ({"do": "press_bridge_forward"}, "press_forward"),
        ({"do": "press_forward", "axis": "bridge"}, "press_forward"),
        ({"do": "bridge_drive_fault"}, "drive_fault"),
        ({"do": "bridge_speed_reference", "fraction": 0.5}, "speed_reference"),
        ({"do": "speed_reference", "fraction": 0.5, "axis": "bridge"}, "speed_reference"),
        ({"do": "bridge_target", "position_m": 1.0}, "target"),
    ],
)
async def test_a_one_axis_crane_refuses_bridge_commands(
    command: dict[str, object], canonical: str
) -> None:
    sim = SoftPlc.from_profile(load_profile(LAB_RIG_MODBUS))
    before = sim.snapshot()
    transport = httpx.ASGITransport(app=create_app(sim))
    async with httpx.AsyncClient(transport=transport, base_url="http://sim") as client:
        answer = await client.post("/api/v1/operator", json=command)
    assert answer.status_code == 422
    assert answer.json()["detail"] == (
        f"'{canonical}' on axis 'bridge': this crane has no bridge axis (its axes: trolley)"
    )
    assert sim.snapshot() == before
    two = two_axis_sim()
    transport = httpx.ASGITransport(app=create_app(two))
    async with httpx.AsyncClient(transport=transport, base_url="http://sim") as client:
        assert (await client.post("/api/v1/operator", json=command)).status_code == 200


def test_a_scenario_with_bridge_commands_needs_a_bridge() -> None:
    text = '[[action]]\nt = 0.5\ndo = "speed_reference"\nfraction = 0.5\n\n'
    text += '[[action]]\nt = 1.0\ndo = "press_bridge_reverse"\n'
    one_axis = load_profile(LAB_RIG_MODBUS).axis_names
    with pytest.raises(ScenarioError) as refused:
        parse_scenario(text, "s.toml", axes=one_axis)
    assert str(refused.value) == (
        "s.toml:8: action 2: do: 'press_reverse' on axis 'bridge': this crane has no bridge "
        "axis (its axes: trolley)"
    )
    two = parse_scenario(text, "s.toml", axes=load_profile(TWO_AXIS).axis_names)
    assert [(a.do, getattr(a, "axis", None)) for a in two.action] == [
        ("speed_reference", "trolley"),
        ("press_reverse", "bridge"),
    ]
    assert isinstance(two.action[0], SpeedReferenceCommand)


# The bridge's columns as recordings and tools have named them.
BRIDGE_COLUMNS = (
    "bridge_setpoint_hz",
    "bridge_drive_output_hz",
    "bridge_speed_mps",
    "bridge_position_m",
    "bridge_theta1_rad",
    "bridge_theta2_rad",
    "bridge_hook_x_m",
    "bridge_dmp_x_m",
    "bridge_gateway_run",
    "bridge_gateway_state",
    "bridge_forward",
    "bridge_reverse",
    "bridge_drive_ready",
    "bridge_drive_fault",
    "bridge_swing_sensor_rad",
    "bridge_gateway_swing_estimate_deg",
)


def test_a_two_axis_recording_has_the_bridge_columns(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    sim = two_axis_sim(recorder=Recorder(path, axes=("trolley", "bridge")))
    gateway = TwoAxisGateway(sim)
    gateway.advance(0.1)
    gateway.bridge.run, gateway.bridge.reverse, gateway.bridge.setpoint_hz = True, True, CRUISE_HZ
    gateway.advance(1.9)
    assert sim.recorder is not None
    sim.recorder.close()
    with path.open(newline="") as file:
        reader = csv.DictReader(file)
        rows = list(reader)
    assert tuple(reader.fieldnames or ()) == COLUMNS + BRIDGE_COLUMNS
    assert tuple(f"bridge_{name}" for name in AXIS_COLUMNS) == BRIDGE_COLUMNS
    last, plane = rows[-1], sim.axes["bridge"].plant
    assert float(last["bridge_setpoint_hz"]) == pytest.approx(-CRUISE_HZ)
    assert float(last["setpoint_hz"]) == 0.0
    assert float(last["bridge_speed_mps"]) == pytest.approx(plane.speed_mps, rel=1e-8)
    assert float(last["bridge_position_m"]) == pytest.approx(plane.position_m, rel=1e-8)
    assert float(last["bridge_theta1_rad"]) == pytest.approx(plane.theta1, rel=1e-8)
    assert float(last["bridge_dmp_x_m"]) == pytest.approx(plane.dmp_x_m, rel=1e-8)
    assert float(last["theta1_rad"]) == 0.0
    assert (last["bridge_gateway_run"], last["bridge_reverse"]) == ("1", "0")
    assert (last["bridge_drive_ready"], last["bridge_drive_fault"]) == ("1", "0")


def test_the_recorder_must_match_the_axes(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="axes are trolley, bridge: record them"):
        two_axis_sim(recorder=Recorder(tmp_path / "a.csv"))
    with pytest.raises(ValueError, match="axes are trolley: record them"):
        SoftPlc.from_profile(
            load_profile(LAB_RIG_MODBUS),
            recorder=Recorder(tmp_path / "b.csv", axes=("trolley", "bridge")),
        )


def two_payload_two_axis(tmp_path: Path) -> Path:
    """The two-axis lab profile with the short beam as payload 1, 0.04 m wide across."""
    text = TWO_AXIS.read_text(encoding="utf-8")
    text += (
        '\n[[payloads]]\nid = 1\nname = "short beam"\nl_p = 0.30\nl_2 = 0.70\nm2 = 3.0\n'
        "\n[payloads.bridge]\nl_p = 0.04\n"
    )
    path = tmp_path / "two-axis-two-payloads.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_payload_change_waits_for_the_bridge_and_changes_both_planes(tmp_path: Path) -> None:
    path = two_payload_two_axis(tmp_path)
    profile = load_profile(path)
    sim = two_axis_sim(path)
    gateway = TwoAxisGateway(sim)
    gateway.advance(0.1)
    gateway.bridge.run, gateway.bridge.setpoint_hz = True, CRUISE_HZ
    gateway.advance(0.5)
    sim.apply(PayloadCommand(do="change_payload", id=1))
    assert sim.rigging.pending == 1
    assert sim.rigging.waiting_for is not None
    assert sim.rigging.waiting_for.startswith("bridge moving at")
    # Stopped, the bridge plane still swings from the unshaped stop: the change waits.
    gateway.bridge.run = False
    gateway.advance(1.0)
    assert sim.rigging.pending == 1
    assert sim.rigging.waiting_for is not None
    assert "in the bridge plane" in sim.rigging.waiting_for
    # Calm both planes by hand (the plant has no damping), and the change happens.
    plane = sim.axes["bridge"].plant
    plane.theta1 = plane.theta2 = plane.omega1 = plane.omega2 = 0.0
    gateway.advance(0.02)
    assert sim.rigging.carried == 1 and sim.rigging.pending is None
    one = profile.payload(1)
    across = profile.payload(1, "bridge")
    assert one is not None and across is not None
    assert sim.plant.params == one.crane and plane.params == across.crane
    assert across.crane.l_p == 0.04 and one.crane.l_p == 0.30
    assert sim.image.inputs.payload_id == 1


def test_the_bridges_simulator_table_is_validated(tmp_path: Path) -> None:
    profile = load_profile(TWO_AXIS)
    config = sim_config_from_profile(profile)
    assert config.bridge is not None and config.drive_of("bridge") == config.drive
    text = TWO_AXIS.read_text(encoding="utf-8")
    cases = {
        "initial_position_m = 0.0": (
            "initial_position_m = 20000.0",
            "simulator.bridge.initial_position_m: Input should be less than or equal to 10000",
        ),
        "dead_time_s = 0.010\n\n[simulator.encoder]": (
            "dead_time_s = 0.0105\n\n[simulator.encoder]",
            "bridge.drive.dead_time_s = 0.0105 s is not a whole number of steps",
        ),
    }
    for old, (new, message) in cases.items():
        assert text.count(old) == 1, old
        bad = tmp_path / "bad.toml"
        bad.write_text(text.replace(old, new), encoding="utf-8")
        with pytest.raises(SimConfigError, match=message.replace("(", r"\(")):
            sim_config_from_profile(load_profile(bad))
    one_axis = LAB_RIG_MODBUS.read_text(encoding="utf-8").replace(
        "[simulator.encoder]", "[simulator.bridge]\ninitial_position_m = 1.0\n\n[simulator.encoder]"
    )
    bad = tmp_path / "one.toml"
    bad.write_text(one_axis, encoding="utf-8")
    with pytest.raises(
        SimConfigError, match=r"simulator.bridge: the profile has no \[bridge\] axis"
    ):
        sim_config_from_profile(load_profile(bad))


def test_the_bridge_starts_where_its_table_says_with_its_own_drive(tmp_path: Path) -> None:
    text = TWO_AXIS.read_text(encoding="utf-8")
    text = text.replace("initial_position_m = 0.0", "initial_position_m = 1.5")
    text = text.replace(
        "ramp_hz_per_s = 50.0            # 0.30 m/s^2: twice the bridge's a_max",
        "ramp_hz_per_s = 25.0",
    )
    path = tmp_path / "moved.toml"
    path.write_text(text, encoding="utf-8")
    sim = two_axis_sim(path)
    assert sim.image.inputs.axes["bridge"].position_m == 1.5
    assert sim.axes["bridge"].unit.inverter.config.ramp_hz_per_s == 25.0
    assert sim.drive.config.ramp_hz_per_s == 50.0


def test_a_vendor_bridge_drive_needs_its_registers_in_the_bridge_blocks() -> None:
    profile = load_profile(TWO_AXIS)
    assert profile.plc is not None and profile.plc.modbus is not None
    config = sim_config_from_profile(profile)
    assert register_problem(config, profile.plc.modbus) is None
    assert config.bridge is not None and config.bridge.drive is not None
    sinamics = config.bridge.model_copy(
        update={"drive": config.bridge.drive.model_copy(update={"model": "sinamics_telegram1"})}
    )
    vendor = config.model_copy(update={"bridge": sinamics})
    assert register_problem(vendor, profile.plc.modbus) == (
        "simulator.bridge.sinamics.stw1_register = 100 is outside the outputs block 50..56"
    )
