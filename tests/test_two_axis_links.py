"""The two-axis profiles served by the soft-PLC and driven through the gateway's links, over
real loopback sockets: Modbus TCP (the bridge's own blocks, 40 registers up) and OPC UA (the
bridge's signals are simply more nodes).

The test plays the gateway's cycle by hand: a write of the outputs, 20 ms of soft-PLC
ticks in stepping mode, a read, so that what the bridge does is exact, not timed. The
setpoint and reverse bit come from ``gateway.control.scaling.drive_command`` per the
bridge's own ``[bridge.inverter] direction``, as the gateway's cycle writes them.
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from gateway.control.scaling import drive_command
from gateway.plc.link import PlcAnswerError, PlcLink
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.opcua_link import OpcUaLink
from gateway.plc.signal_names import SignalValues, outputs_from_signals, spell
from gateway.plc.signals import PlcOutputs
from gateway.profiles import Profile, load_profile
from sim_plant.commands import AxisCommand, TargetCommand
from sim_plant.config import sim_config_from_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.opcua_server import SoftPlcOpcUaServer
from sim_plant.softplc import SoftPlc
from tests.sim_support import CYCLE_S, LAB_RIG_MODBUS, LOOPBACK_CONTROL, REPO, opcua_server, until

pytestmark = [pytest.mark.protocol]

PROFILES = REPO / "plc_profiles"


def every_axis(profile: Profile, values: SignalValues) -> PlcOutputs:
    """``values`` (map names) as the gateway writes them: every axis of the crane's, those
    not in ``values`` at rest."""
    return outputs_from_signals({spell(axis, "run"): False for axis in profile.axis_names} | values)


# Generous timings: the cycle here is played by hand, and what is tested is what arrives,
# not how fast (a loaded test machine stalled one OPC UA write past 100 ms): the longest
# request timeout the profile's bounds allow.
CONTROL = LOOPBACK_CONTROL.model_copy(
    update={"request_timeout_s": 0.19, "link_loss_s": 1.0}
    | {"plc_heartbeat_timeout_s": 2.0, "plc_watchdog_s": 2.0}
)


def two_axis_profile(tmp_path: Path, transport: str, direction: str) -> Profile:
    """The shipped two-axis profile, its bridge's inverter set to ``direction``; a signed
    bridge has its Modbus setpoint register signed too (the profile demands it)."""
    text = (PROFILES / f"lab-rig-2axis-{transport}.toml").read_text(encoding="utf-8")
    if direction == "signed":
        table = "[bridge.inverter]\nhz_per_mps = 166.66666666666666   # 50 Hz = 0.30 m/s\n"
        table += 'max_frequency_hz = 50.0\ndirection = "reverse_bit"'
        assert text.count(table) == 1
        text = text.replace(table, table.replace("reverse_bit", "signed"))
        setpoint = '"bridge_frequency_setpoint_hz", address = 50, type = "uint16"'
        if transport == "modbus":
            assert text.count(setpoint) == 1
            text = text.replace(setpoint, setpoint.replace("uint16", "int16"))
    path = tmp_path / f"{transport}-{direction}.toml"
    path.write_text(text, encoding="utf-8")
    profile = load_profile(path)
    assert profile.axis("bridge").inverter.direction == direction
    assert profile.axis("trolley").inverter.direction == "reverse_bit"
    return profile


@contextlib.asynccontextmanager
async def connected(link: PlcLink) -> AsyncIterator[PlcLink]:
    await link.start()
    try:
        await until(lambda: link.connected, within=5.0)
        yield link
    finally:
        await link.close()


@contextlib.asynccontextmanager
async def served(
    profile: Profile, sim: SoftPlc, transport: str
) -> AsyncIterator[tuple[PlcLink, SoftPlcOpcUaServer | None]]:
    """The soft-PLC's server for ``transport`` on a free port and a gateway link to it."""
    assert profile.plc is not None
    if transport == "modbus":
        assert profile.plc.modbus is not None
        async with await serve_modbus(sim.image, profile.plc.modbus, port=0) as handle:
            modbus_map = profile.plc.modbus.model_copy(update={"port": handle.port})
            async with connected(ModbusLink(modbus_map, CONTROL)) as link:
                yield link, None
        return
    assert profile.plc.opcua is not None
    async with (
        opcua_server(sim.image, profile.plc.opcua) as served,
        connected(OpcUaLink(served.map, CONTROL)) as link,
    ):
        yield link, served.server


@pytest.mark.parametrize("transport", ["modbus", "opcua"])
@pytest.mark.parametrize("direction", ["reverse_bit", "signed"])
async def test_the_gateway_link_drives_the_soft_plcs_bridge(
    tmp_path: Path, transport: str, direction: str
) -> None:
    profile = two_axis_profile(tmp_path, transport, direction)
    sim = SoftPlc.from_profile(profile, sim_config_from_profile(profile))
    bridge = profile.axis("bridge").inverter
    async with served(profile, sim, transport) as (link, opcua):

        async def cycle(k: int, run: bool, direction_sign: int) -> None:
            command = drive_command(0.176, direction_sign, bridge)
            outputs = every_axis(
                profile,
                {
                    "heartbeat": k,
                    "bridge_run": run,
                    "bridge_frequency_setpoint_hz": command.frequency_hz,
                    "bridge_reverse": command.reverse,
                },
            )
            await link.write_outputs(outputs)
            sim.step(CYCLE_S)
            if opcua is not None:
                await opcua.publish()

        for k in range(1, 5):  # from heartbeat 1: a write must beat to own the outputs
            await cycle(k, False, -1)
        for k in range(5, 100):  # 1.9 s of reverse: the drive is at cruise
            await cycle(k, True, -1)
        written = sim.image.outputs
        assert written.axes["bridge"].run and not written.axes["trolley"].run
        assert written.axes["bridge"].reverse == (direction == "reverse_bit")
        assert (written.axes["bridge"].frequency_setpoint_hz < 0) == (direction == "signed")
        inputs = await link.read_inputs()
        plane = sim.axes["bridge"].plant
        assert inputs.axes["bridge"].speed_mps == pytest.approx(-0.176, abs=1e-3)
        assert inputs.axes["bridge"].position_m == pytest.approx(plane.position_m, abs=1e-3)
        assert inputs.axes["bridge"].position_m < -0.2
        assert inputs.axes["bridge"].drive_frequency_hz == pytest.approx(
            -0.176 * 50 / 0.3, abs=0.01
        )
        assert inputs.axes["bridge"].drive_ready and not inputs.axes["bridge"].drive_fault
        assert inputs.axes["trolley"].speed_mps == 0.0 and inputs.axes["trolley"].position_m == 0.0
        sensors = await link.read_sensors()
        assert sensors is not None
        assert sensors.axes["bridge"].theta1_rad == pytest.approx(plane.theta1, rel=1e-6)
        assert sensors.axes["bridge"].dmp_x_m == pytest.approx(plane.dmp_x_m, rel=1e-6)
        assert abs(sensors.axes["bridge"].theta1_rad) > 1e-4  # it swings
        assert (
            sensors.axes["trolley"].theta1_rad == 0.0 and sensors.axes["trolley"].theta2_rad == 0.0
        )

        # The operator's bridge buttons reach the gateway, and a bridge fault its own bit.
        sim.apply(AxisCommand(do="press_forward", axis="bridge"))
        sim.apply(TargetCommand(do="target", position_m=2.5, axis="bridge"))
        sim.apply(AxisCommand(do="drive_fault", axis="bridge"))
        await cycle(100, True, -1)
        inputs = await link.read_inputs()
        assert inputs.axes["bridge"].forward and not inputs.axes["trolley"].forward
        assert inputs.axes["bridge"].target_position_m == pytest.approx(2.5)
        assert inputs.axes["bridge"].drive_fault and not inputs.axes["trolley"].drive_fault


async def test_the_modbus_link_costs_one_request_per_block(tmp_path: Path) -> None:
    """A two-axis map's cycle is two reads and two writes; a one-axis map's stays one each."""
    for path, blocks in ((PROFILES / "lab-rig-2axis-modbus.toml", 2), (LAB_RIG_MODBUS, 1)):
        profile = load_profile(path)
        sim = SoftPlc.from_profile(profile, sim_config_from_profile(profile))
        async with served(profile, sim, "modbus") as (link, _):
            before = link.counters.requests
            await link.read_inputs()
            assert link.counters.requests - before == blocks
            await link.write_outputs(every_axis(profile, {"heartbeat": 1}))
            assert link.counters.requests - before == 2 * blocks
            await link.read_sensors()
            assert link.counters.requests - before == 3 * blocks
            assert link.counters.errors == 0


async def test_only_the_owner_of_the_outputs_writes_the_bridges(tmp_path: Path) -> None:
    profile = load_profile(PROFILES / "lab-rig-2axis-modbus.toml")
    sim = SoftPlc.from_profile(profile, sim_config_from_profile(profile))
    assert profile.plc is not None and profile.plc.modbus is not None
    async with served(profile, sim, "modbus") as (owner, _):
        await owner.write_outputs(every_axis(profile, {"heartbeat": 1, "bridge_run": True}))
        modbus_map = profile.plc.modbus.model_copy(update={"port": owner.peer.split(":")[1]})
        async with connected(ModbusLink(modbus_map, CONTROL)) as other:
            with pytest.raises(PlcAnswerError, match="write outputs: Modbus exception code 6"):
                await other.write_outputs(every_axis(profile, {"heartbeat": 2}))
        assert sim.image.outputs.axes["bridge"].run and sim.image.outputs.heartbeat == 1
