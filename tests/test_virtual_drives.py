"""The real-drive templates in virtual time: the gateway against `crane-sim`'s SINAMICS
telegram-1 and Delta VFD state machines, through each template's Modbus map.

The memory link encodes the gateway's outputs into the map's registers, so the drive
models act on the control words as written (STW1, 2000H-2002H) and answer with their own
status words (ZSW1), as over the wire. One test per template plays what an integrator
checks at commissioning: a shaped move that starts only once the drive follows (SINAMICS:
ON, then 0.3 s to "operation enabled"; measured in the simulator's recording from the
gateway's run bit to the drive's first output), calm at the end; a drive fault injected
mid-move, which the gateway latches as DRIVE_FAULT with its outputs stopped; the drive's
fault cleared, the REST reset (which pulses the drive's acknowledge, STW1 bit 7 / 2002H
bit 1), the drive ready again, and a fresh press that moves again.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.profiles import load_profile
from sim_plant.config import sim_config_from_profile
from sim_plant.virtual_rig import VirtualRig
from tests.drive_support import DELTA, SINAMICS, template_copy
from tests.virtual_support import (
    assert_calm,
    fault,
    idle,
    press_until_cruising,
    recorded_rig,
    recording,
    state,
    swings,
)

CRUISE_S = 2.0
SETTLE_S = 4.0
# From the drive's "operation enabled" to its first output: the gateway's next read (up to
# one cycle, 20 ms), the shaped profile's first sample (0) then its second a cycle later,
# the drive's dead time (10 ms) and the recording's 10 ms rows. Measured: 50 ms.
ENABLE_SLACK_S = 0.06


def start_delay_s(rig: VirtualRig, since_s: float) -> float:
    """Sim time from the gateway's run bit to the drive's first output after ``since_s``."""
    rows = recording(rig)
    keep = rows["t_s"] >= since_s
    t, run, output = rows["t_s"][keep], rows["gateway_run"][keep], rows["drive_output_hz"][keep]
    moving = np.abs(output) > 0
    assert moving.any(), "the drive never moved"
    return float(t[np.argmax(moving)] - t[np.argmax(run > 0)])


@pytest.mark.parametrize("template", [SINAMICS, DELTA], ids=["sinamics", "delta"])
async def test_template_drive_starts_when_enabled_faults_acknowledges_and_moves_again(
    template: Path, tmp_path: Path
) -> None:
    profile = load_profile(template_copy(template, tmp_path, 5020))
    sim_config = sim_config_from_profile(profile)
    sinamics = sim_config.drive.model == "sinamics_telegram1"
    enable_delay = sim_config.sinamics.enable_delay_s if sinamics else 0.0
    async with recorded_rig(profile, tmp_path) as rig:
        # A start-up fault at rest (the drive not ready before the first telegram) is reset.
        rig.request_reset()
        await rig.run_until(lambda: idle(rig), 5, "idle at rest")
        at_rest = rig.state()
        assert at_rest.drive_state == ("S2 ready to switch on" if sinamics else "stopped")

        # 1. A shaped move that begins once the drive follows, calm at the end.
        pressed = await press_until_cruising(rig)
        delay = start_delay_s(rig, pressed)
        assert enable_delay <= delay <= enable_delay + ENABLE_SLACK_S, (delay, str(rig))
        await rig.run_for(CRUISE_S)
        rig.release("forward")
        await rig.run_until(lambda: idle(rig) or state(rig) is GatewayState.FAULT, 10, "rest")
        assert idle(rig), str(rig)
        await rig.run_for(SETTLE_S)
        rows = swings(rig, pressed, SETTLE_S)
        assert [r.kind for r in rows] == ["accelerate", "decelerate"], rows
        assert_calm(rig, rows)

        # 2. A drive fault mid-move: latched as DRIVE_FAULT, outputs stopped, the drive stops.
        await press_until_cruising(rig)
        rig.operate("drive_fault")
        await rig.run_until(lambda: fault(rig) is FaultCode.DRIVE_FAULT, 1, "drive fault")
        status = rig.status
        assert status.setpoint_mps == 0.0 and status.state is GatewayState.FAULT
        await rig.run_until(lambda: rig.inputs().speed_mps == 0.0, 3, "stopped")
        outputs = rig.outputs()
        assert not outputs.run and outputs.frequency_setpoint_hz == 0.0
        assert rig.state().drive_fault

        # 3. Cause gone, REST reset (the acknowledge pulse), the drive ready, a fresh press.
        rig.operate("drive_fault_clear")
        rig.release("forward")
        await rig.run_for(0.3)
        assert rig.state().drive_fault, "the drive must wait for the acknowledge"
        rig.request_reset()
        await rig.run_until(lambda: idle(rig), 5, "idle after the reset")
        after_reset = rig.state()
        assert not after_reset.drive_fault and after_reset.drive_fault_code == 0
        assert after_reset.drive_state == at_rest.drive_state
        pressed = await press_until_cruising(rig)
        assert enable_delay <= start_delay_s(rig, pressed) <= enable_delay + ENABLE_SLACK_S
        rig.release("forward")
        await rig.run_until(lambda: idle(rig), 10, "at rest")
