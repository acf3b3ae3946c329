"""A PLC layout the gateway was not written for, run in virtual time: the warehouse crane.

``tests/profiles/warehouse-foreign-modbus.toml`` maps a crane that is not the lab rig onto a
PLC program as it exists (buttons on discrete inputs, the rope on a 4-20 mA input register
in counts, CDAB floats, outputs on coils and holding registers, addresses from 1). The
cycle, the memory link through that map's requests and the soft-PLC's plant run on one
clock (`sim_plant.virtual_rig`); the swing is the simulator's own record.
"""

from __future__ import annotations

from pathlib import Path

from gateway.codes import GatewayState
from gateway.profiles import load_profile
from tests.hil_support import CALM_DEG
from tests.virtual_support import idle, press_until_cruising, recorded_rig, state, swings

WAREHOUSE = Path(__file__).resolve().parent / "profiles" / "warehouse-foreign-modbus.toml"
CRUISE_S = 3.0
SETTLE_S = 8.0


async def test_press_cruise_release_on_the_foreign_layout_is_calm(tmp_path: Path) -> None:
    profile = load_profile(WAREHOUSE)
    async with recorded_rig(profile, tmp_path) as rig:
        pressed = await press_until_cruising(rig)
        assert rig.inputs().speed_mps > 0.6  # the warehouse crane's 0.63 m/s
        await rig.run_for(CRUISE_S)
        rig.release("forward")
        await rig.run_until(lambda: idle(rig), 20, "at rest")
        await rig.run_for(SETTLE_S)
        assert state(rig) is GatewayState.IDLE
        rows = swings(rig, pressed, SETTLE_S)
        assert [r.kind for r in rows] == ["accelerate", "decelerate"]
        for row in rows:
            assert row.residual_dmp_deg <= CALM_DEG, row
        print("\n".join(f"{r.kind}: residual {r.residual_dmp_deg:.5f} deg" for r in rows))
