"""``read_with_write`` (FC23) against the soft-PLC over loopback: each output block's write
reads its input block in the same request, and the next read of the inputs takes those
registers instead of asking again, so a two-axis cycle costs two requests, not four.

What a cycle then acts on is what the PLC held when the last write arrived: one cycle old,
never older than 1.5 cycles (an older one is read afresh). A write refused (another client
owns the outputs) carries nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from gateway.plc.link import PlcAnswerError
from gateway.plc.maps import ModbusMap
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.modbus_requests import requests_per_cycle
from gateway.profiles import Profile, load_profile
from sim_plant.commands import AxisCommand
from sim_plant.config import sim_config_from_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.softplc import SoftPlc
from tests.sim_support import CYCLE_S
from tests.test_two_axis_links import CONTROL, PROFILES, connected, every_axis

pytestmark = [pytest.mark.protocol]

TWO_AXIS = PROFILES / "lab-rig-2axis-modbus.toml"


def with_fc23(modbus_map: ModbusMap, **changes: object) -> ModbusMap:
    return ModbusMap.model_validate(
        modbus_map.model_dump(exclude_unset=True) | {"read_with_write": True} | changes
    )


def test_the_map_counts_the_reads_that_ride_on_writes_and_refuses_single_writes() -> None:
    profile = load_profile(TWO_AXIS)
    assert profile.plc is not None and profile.plc.modbus is not None
    plain = profile.plc.modbus
    assert (requests_per_cycle(plain), requests_per_cycle(with_fc23(plain))) == (4, 2)
    with pytest.raises(ValueError, match="read_with_write"):
        with_fc23(plain, write="single")


@contextlib.asynccontextmanager
async def fc23_plc() -> AsyncIterator[tuple[Profile, SoftPlc, ModbusMap]]:
    """The two-axis soft-PLC on a free port, and its map there with ``read_with_write``."""
    profile = load_profile(TWO_AXIS)
    assert profile.plc is not None and profile.plc.modbus is not None
    sim = SoftPlc.from_profile(profile, sim_config_from_profile(profile))
    async with await serve_modbus(sim.image, profile.plc.modbus, port=0) as handle:
        yield profile, sim, with_fc23(profile.plc.modbus, port=handle.port)


async def test_a_write_carries_the_next_cycles_inputs_one_cycle_old(tmp_path: Path) -> None:
    async with (
        fc23_plc() as (profile, sim, modbus_map),
        connected(ModbusLink(modbus_map, CONTROL)) as link,
    ):
        before = link.counters.requests
        await link.write_outputs(every_axis(profile, {"heartbeat": 1}))
        assert link.counters.requests - before == 2  # one FC23 per block
        sim.apply(AxisCommand(do="press_forward", axis="bridge"))
        sim.step(CYCLE_S)
        carried = await link.read_inputs()
        assert link.counters.requests - before == 2  # no request: the write read them
        assert not carried.axes["bridge"].forward  # as the PLC held them at the write
        fresh = await link.read_inputs()  # nothing carried now: both blocks read
        assert link.counters.requests - before == 4
        assert fresh.axes["bridge"].forward and not fresh.axes["trolley"].forward

        await link.write_outputs(every_axis(profile, {"heartbeat": 2}))
        await asyncio.sleep(1.5 * CONTROL.cycle_s + 0.005)
        before = link.counters.requests
        late = await link.read_inputs()  # older than 1.5 cycles: read again
        assert link.counters.requests - before == 2
        assert late.axes["bridge"].forward
        assert link.counters.errors == 0
        assert sim.image.outputs.heartbeat == 2


async def test_a_refused_write_carries_no_inputs(tmp_path: Path) -> None:
    async with (
        fc23_plc() as (profile, sim, modbus_map),
        connected(ModbusLink(modbus_map, CONTROL)) as owner,
        connected(ModbusLink(modbus_map, CONTROL)) as other,
    ):
        await owner.write_outputs(every_axis(profile, {"heartbeat": 1, "bridge_run": True}))
        with pytest.raises(PlcAnswerError, match="exception code 6"):
            await other.write_outputs(every_axis(profile, {"heartbeat": 2}))
        before = other.counters.requests
        await other.read_inputs()
        assert other.counters.requests - before == 2  # read, not taken from the refusal
        assert sim.image.outputs.heartbeat == 1 and sim.image.outputs.axes["bridge"].run
