"""The setpoint's direction is applied exactly once, in both direction modes, over both links.

``gateway.control.scaling.drive_command`` is the one place the gateway applies the direction:
``reverse_bit`` sends the magnitude and the reverse bit (the lab rig's map, an unsigned
setpoint register), ``signed`` sends a negative setpoint and no bit (a signed register: the
lab rig's Modbus map with the setpoint as int16; OPC UA carries a Double either way). The
soft-PLC reads the direction the one way its profile's ``[inverter]`` says
(``sim_plant.plc_logic.signed_setpoint``). Its command is written over a real link to the soft-PLC's
server and the simulated trolley, stepped in between writes as a 20 ms cycle would, must run
at the commanded speed in the commanded direction.
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from dataclasses import dataclass

import pytest
import pytest_asyncio
import tomlkit

from gateway.control.scaling import drive_command
from gateway.plc.link import LinkError, PlcLink
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.opcua_link import OpcUaLink
from gateway.plc.signal_names import outputs_from_signals, signals_of_outputs
from gateway.plc.signals import PlcOutputs
from gateway.profiles import Profile, parse_profile
from sim_plant.config import sim_config_from_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.plc_logic import signed_setpoint
from sim_plant.process_image import ProcessImage
from sim_plant.softplc import SoftPlc
from tests.sim_support import (
    CYCLE_S,
    LAB_RIG_MODBUS,
    LAB_RIG_OPCUA,
    LOOPBACK_CONTROL,
    opcua_server,
    until,
)

pytestmark = [pytest.mark.protocol]

# Timing is not what this file tests: generous for a loaded host running server and link.
CONTROL = LOOPBACK_CONTROL.model_copy(
    update={"request_timeout_s": 0.15, "link_loss_s": 1.0}
    | {"plc_heartbeat_timeout_s": 1.5, "plc_watchdog_s": 2.0}
)
SPEED_MPS = 0.15  # below the lab rig's v_max (0.176 m/s)
SETTLE_S = 1.5  # the lab inverter's ramp and lag are done by then (the profile's [simulator.drive])


def profile_for(transport: str, mode: str) -> Profile:
    source = LAB_RIG_MODBUS if transport == "modbus" else LAB_RIG_OPCUA
    document = tomlkit.parse(source.read_text(encoding="utf-8"))
    document["inverter"]["direction"] = mode  # type: ignore[index]
    if transport == "modbus" and mode == "signed":
        for entry in document["plc"]["modbus"]["outputs"]["entries"]:  # type: ignore[index]
            if entry["signal"] == "frequency_setpoint_hz":
                entry["type"] = "int16"
    return parse_profile(document.unwrap(), f"{transport}-{mode}")


async def written(link: PlcLink, outputs: PlcOutputs) -> None:
    """Write ``outputs``, again after a timeout as the next cycle would (a loaded host
    running server and link in one loop is late now and then; the plant waits for it)."""
    for _attempt in range(5):
        try:
            await link.write_outputs(outputs)
            return
        except LinkError:
            await until(lambda: link.connected)
    raise AssertionError(f"five writes in a row failed: {link.counters.last_error}")


@dataclass
class Served:
    image: ProcessImage
    link: PlcLink


class Servers:
    """Soft-PLC servers with a connected gateway link, started when first asked for and
    kept for the module: one per register map (OPC UA's carries either mode)."""

    def __init__(self, stack: contextlib.AsyncExitStack) -> None:
        self._stack = stack
        self._served: dict[tuple[str, str], Served] = {}

    async def get(self, transport: str, mode: str) -> Served:
        key = (transport, mode if transport == "modbus" else "either")
        if key not in self._served:
            self._served[key] = await self._start(profile_for(transport, mode))
        return self._served[key]

    async def _start(self, profile: Profile) -> Served:
        image = ProcessImage()
        assert profile.plc is not None
        link: PlcLink
        if profile.plc.modbus is not None:
            server = await serve_modbus(image, profile.plc.modbus, port=0)
            self._stack.push_async_callback(server.stop)
            link = ModbusLink(profile.plc.modbus.model_copy(update={"port": server.port}), CONTROL)
        else:
            assert profile.plc.opcua is not None
            served = await self._stack.enter_async_context(opcua_server(image, profile.plc.opcua))
            link = OpcUaLink(served.map, CONTROL)
        await link.start()
        self._stack.push_async_callback(link.close)
        await until(lambda: link.connected)
        return Served(image, link)


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def servers() -> AsyncIterator[Servers]:
    async with contextlib.AsyncExitStack() as stack:
        yield Servers(stack)


@pytest.mark.asyncio(loop_scope="module")
@pytest.mark.parametrize("transport", ["modbus", "opcua"])
@pytest.mark.parametrize("mode", ["reverse_bit", "signed"])
@pytest.mark.parametrize("direction", [1, -1], ids=["forward", "reverse"])
async def test_the_trolley_runs_the_commanded_way_at_the_commanded_speed(
    servers: Servers, transport: str, mode: str, direction: int
) -> None:
    served = await servers.get(transport, mode)
    profile = profile_for(transport, mode)
    sim = SoftPlc.from_profile(profile, sim_config_from_profile(profile), image=served.image)
    command = drive_command(SPEED_MPS, direction, profile.inverter)
    assert (command.frequency_hz < 0) is (mode == "signed" and direction < 0)
    assert command.reverse is (mode == "reverse_bit" and direction < 0)  # never both

    heartbeat = served.image.outputs.heartbeat
    for cycle in range(round(SETTLE_S / CYCLE_S)):
        heartbeat = (heartbeat + 1) & 0xFFFF
        running = cycle >= 5  # run seen low first: the PLC's run interlock wants that
        outputs = outputs_from_signals(
            {
                "frequency_setpoint_hz": command.frequency_hz if running else 0.0,
                "reverse": command.reverse,
                "run": running,
                "heartbeat": heartbeat,
            }
        )
        await written(served.link, outputs)
        # the link carried it exactly, to the register's 0.01 Hz
        assert signals_of_outputs(served.image.outputs) == pytest.approx(
            signals_of_outputs(outputs), abs=0.005
        )
        sim.step(CYCLE_S)
    assert sim.plant.speed_mps == pytest.approx(direction * SPEED_MPS, rel=0.01)


def test_the_soft_plc_reads_the_direction_one_way_per_mode() -> None:
    """A gateway that sent both a negative setpoint and the bit is reversed once, not twice."""
    assert signed_setpoint(-25.0, True, "signed") == -25.0
    assert signed_setpoint(-25.0, True, "reverse_bit") == -25.0
    assert signed_setpoint(25.0, True, "signed") == 25.0
    assert signed_setpoint(25.0, False, "reverse_bit") == 25.0
