"""The memory link is the Modbus wire without the wire, and keeps the link's health rules.

Against the soft-PLC's real Modbus server on 127.0.0.1 (port 0): the same process image
read through ``ModbusLink`` and through ``MemoryLink`` gives the same inputs and sensors,
and the same outputs written through either leave the image with the same outputs and the
same registers (a two-block map, and a SINAMICS map whose drive answers with its own status
words). Then, in virtual time: a value too large for its register writes nothing, a pulled
cable is a lost link at once, and the reconnect keeps its backoff on the clock it is given.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path

import pytest

from gateway.plc.link import LinkError
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.signals import AxisOutputs, PlcOutputs
from gateway.profiles import Profile, load_profile
from sim_plant.commands import HoistCommand
from sim_plant.config import sim_config_from_profile
from sim_plant.memory_link import MemoryLink
from sim_plant.modbus_server import serve_modbus
from sim_plant.plant_clock import PlantClock
from sim_plant.softplc import SoftPlc
from tests.drive_support import SINAMICS, template_copy
from tests.virtual_support import LAB_RIG_2AXIS, lab_rig

# Both axes' outputs, something in every kind of field (a map without a bridge ignores its).
OUTPUTS = PlcOutputs(
    heartbeat=4321,
    axes={
        "trolley": AxisOutputs(
            frequency_setpoint_hz=23.456,
            run=True,
            reverse=True,
            anti_sway_active=True,
            state=2,
            planned_speed_mps=0.1234,
        ),
        "bridge": AxisOutputs(frequency_setpoint_hz=12.34, run=True, state=3),
    },
)


def soft_plc(profile: Profile) -> SoftPlc:
    """A soft-PLC with something to read: swinging, hoisting, its drives publishing."""
    plc = SoftPlc.from_profile(profile, sim_config_from_profile(profile))
    plc.plant.theta1 = 0.01234
    plc.apply(HoistCommand(do="hoist", length_m=1.2))
    plc.step(0.137)
    return plc


async def until(condition: Callable[[], bool], within_s: float) -> None:
    async with asyncio.timeout(within_s):
        while not condition():  # noqa: ASYNC110 - the links offer no event to await
            await asyncio.sleep(0.005)


@pytest.mark.protocol
@pytest.mark.parametrize("profile_of", ["two blocks", "sinamics"])
async def test_the_memory_link_reads_and_writes_what_the_modbus_wire_does(
    profile_of: str, tmp_path: Path
) -> None:
    path = LAB_RIG_2AXIS["modbus"] if profile_of == "two blocks" else None
    profile = load_profile(path or template_copy(SINAMICS, tmp_path, 5020))
    assert profile.plc is not None and profile.plc.modbus is not None
    modbus_map = profile.plc.modbus
    image = soft_plc(profile).image
    memory = MemoryLink(image, modbus_map, profile.control)
    async with await serve_modbus(image, modbus_map, port=0) as server:
        wire = ModbusLink(modbus_map.model_copy(update={"port": server.port}), profile.control)
        await wire.start()
        await memory.start()
        try:
            await until(lambda: wire.connected and memory.connected, 5)
            inputs = await memory.read_inputs()
            assert inputs == await wire.read_inputs()
            assert inputs.rope_length_m != 1.0  # hoisting: a value the map scales
            assert await memory.read_sensors() == await wire.read_sensors()

            await wire.write_outputs(OUTPUTS)
            by_wire = image.outputs, dict(image.output_words), image.output_writes
            image.outputs, image.output_words = PlcOutputs(), {}
            await memory.write_outputs(OUTPUTS)
            assert (image.outputs, image.output_words) == by_wire[:2]
            assert image.outputs != PlcOutputs()  # something was written
            blocks = len(modbus_map.output_blocks())
            assert image.output_writes - by_wire[2] == blocks  # one hand-over per block
        finally:
            await wire.close()
            await memory.close()


async def test_a_value_too_large_for_its_register_writes_nothing() -> None:
    profile = lab_rig("modbus")
    assert profile.plc is not None
    plc = soft_plc(profile)
    link = MemoryLink(plc.image, profile.plc.link_map, profile.control, PlantClock(plc))
    await link.start()
    await asyncio.sleep(0)  # the connection task's first attempt
    assert link.connected
    writes = plc.image.output_writes
    with pytest.raises(ValueError):
        await link.write_outputs(
            PlcOutputs(axes={"trolley": AxisOutputs(frequency_setpoint_hz=1e9)})
        )
    assert plc.image.output_writes == writes
    assert not link.lost  # nothing was sent: no failure of the link
    await link.close()


async def test_a_pulled_cable_is_lost_at_once_and_reconnects_on_the_clocks_backoff() -> None:
    profile = lab_rig("modbus")
    assert profile.plc is not None
    plc = soft_plc(profile)
    clock = PlantClock(plc)
    link = MemoryLink(plc.image, profile.plc.link_map, profile.control, clock)
    await link.start()
    await asyncio.sleep(0)
    await link.read_inputs()
    link.unplug()
    assert link.lost
    with pytest.raises(LinkError):
        await link.read_inputs()
    await asyncio.sleep(0)  # the connection task sees the loss and sleeps its backoff
    unplugged = clock.now()
    first_backoff = profile.control.reconnect_min_s
    clock.step_to(unplugged + 3 * first_backoff)  # attempts fail while unplugged
    for _ in range(5):
        await asyncio.sleep(0)
    assert not link.connected and link.connect_attempts >= 2
    attempts = link.connect_attempts
    link.plug()
    for _ in range(5):
        await asyncio.sleep(0)
    assert link.connect_attempts == attempts  # no wall time passes: the backoff still waits
    clock.step_to(clock.now() + profile.control.reconnect_max_s)
    for _ in range(5):
        await asyncio.sleep(0)
    assert link.connected and not link.lost
    assert link.counters.reconnects == 1
    await link.read_inputs()
    await link.close()
