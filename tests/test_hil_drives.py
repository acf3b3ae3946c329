"""Hardware-in-the-loop with a real-drive template: the gateway against `crane-sim`'s
SINAMICS telegram-1 state machine over Modbus loopback (the templates are Modbus only).

One gateway and one soft-PLC process (a working copy of the template pointed at 127.0.0.1,
with the lab rig's table: `tests/drive_support.py`), one test that plays over the wire and
in wall-clock time what an integrator checks at commissioning: a shaped move that starts
only once the drive follows (ON, then 0.3 s to "operation enabled"; measured in the
simulator's recording from the gateway's run bit to the drive's first output), calm at the
end; a drive fault injected mid-move, which the gateway latches as DRIVE_FAULT with its
outputs stopped; the drive's fault cleared, the REST reset (which pulses the drive's
acknowledge, STW1 bit 7), the drive ready again, and a fresh press that moves again. Both
templates, SINAMICS and Delta, play the same cycle by cycle in virtual time:
tests/test_virtual_drives.py.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig, clear_start_up_fault, measure
from gateway.demo.swing_report import load_recording
from gateway.profiles import load_profile
from sim_plant.config import sim_config_from_profile
from tests.drive_support import SINAMICS, template_copy
from tests.hil_support import calm_bound, describe, fault, idle, state, wait_until
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]

CRUISE_S = 2.0
SETTLE_S = 4.0
# From the drive's "operation enabled" to its first output: the gateway's next read (one
# cycle, 20 ms), its write, and the drive's dead time (10 ms), plus what this loaded host
# adds (stalls are reported by the rig): bounded, not assumed away.
ENABLE_SLACK_S = 0.15


class TemplateRig(DemoRig):
    """`DemoRig` with a drive template's working copy instead of the lab-rig profile."""

    def __init__(self, template: Path, workdir: Path) -> None:
        # 502 until entered, then the port crane-sim bound (DemoRig.__enter__ points it there)
        super().__init__("modbus", workdir, profile=template_copy(template, workdir, 502))


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[TemplateRig]:
    with TemplateRig(SINAMICS, tmp_path) as rig:
        yield rig


def recording_after(rig: TemplateRig, since_s: float) -> dict[str, np.ndarray]:
    time.sleep(2.5)  # the soft-PLC writes its CSV in 2 s batches
    rows = load_recording(rig.record)
    keep = rows["t_s"] >= since_s
    return {key: values[keep] for key, values in rows.items()}


def start_delay_s(rig: TemplateRig, since_s: float) -> float:
    """Sim time from the gateway's run bit to the drive's first output after ``since_s``."""
    rows = recording_after(rig, since_s)
    run_at = rows["t_s"][np.argmax(rows["gateway_run"] > 0)]
    moving = np.abs(rows["drive_output_hz"]) > 0
    assert moving.any(), "the drive never moved"
    return float(rows["t_s"][np.argmax(moving)] - run_at)


def press_and_cruise(rig: TemplateRig) -> float:
    """Press forward until cruising; the sim time of the press."""
    wait_until(lambda: idle(rig), 15, "gateway idle")
    time.sleep(0.1)
    pressed = rig.sim.operate("press_forward")["time_s"]
    try:
        wait_until(lambda: state(rig) is GatewayState.CRUISING, 10, "cruising")
    except AssertionError as error:
        raise AssertionError(f"{error} ({describe(rig)})") from None
    return pressed


@rerun_after_host_stalls
def test_template_drive_starts_when_enabled_faults_acknowledges_and_moves_again(
    rig: TemplateRig,
) -> None:
    profile = load_profile(rig.profile)
    sim_config = sim_config_from_profile(profile)
    sinamics = sim_config.drive.model == "sinamics_telegram1"
    enable_delay = sim_config.sinamics.enable_delay_s if sinamics else 0.0
    wait_until(lambda: rig.service.snapshot().link.state == "connected", 15, "link up")
    clear_start_up_fault(rig.service)
    at_rest = rig.sim.state()
    assert at_rest["drive_state"] == ("S2 ready to switch on" if sinamics else "stopped")

    # 1. A shaped move that begins once the drive follows, calm at the end.
    seq = rig.service.telemetry.next_seq()
    pressed = press_and_cruise(rig)
    delay = start_delay_s(rig, pressed)
    print(f"\n{rig.sim.state()['drive_model']}: run -> first drive output {delay * 1e3:.0f} ms")
    assert enable_delay <= delay <= enable_delay + ENABLE_SLACK_S, describe(rig)
    time.sleep(CRUISE_S)
    rig.sim.operate("release_forward")
    wait_until(lambda: idle(rig) or state(rig) is GatewayState.FAULT, 10, "at rest")
    assert idle(rig), describe(rig)
    time.sleep(SETTLE_S)
    rows = [r for r in measure(rig.record, [(pressed, "erl")], SETTLE_S) if r.start_s >= pressed]
    assert [r.kind for r in rows] == ["accelerate", "decelerate"], rows
    bound, why = calm_bound(rig, seq, rows)
    for row in rows:
        print(f"  {row.kind}: residual DMP {row.residual_dmp_deg:.4f} deg ({why})")
        assert row.residual_dmp_deg <= bound, (why, row)

    # 2. A drive fault mid-move: latched as DRIVE_FAULT, outputs stopped, the drive stops.
    press_and_cruise(rig)
    injected = rig.sim.operate("drive_fault")["time_s"]
    latched_in = wait_until(lambda: fault(rig) is FaultCode.DRIVE_FAULT, 1, "drive fault")
    status = rig.service.snapshot().supervisor
    assert status.setpoint_mps == 0.0 and status.state is GatewayState.FAULT
    wait_until(lambda: rig.sim.state()["inputs"]["trolley_speed_mps"] == 0.0, 3, "stopped")
    outputs = rig.sim.state()["outputs"]
    assert not outputs["run"] and outputs["frequency_setpoint_hz"] == 0.0
    rows_after = recording_after(rig, injected)
    slow = np.abs(rows_after["trolley_speed_mps"]) < 1e-3
    stopped_at = rows_after["t_s"][np.argmax(slow)]
    print(
        f"  fault latched by the gateway {latched_in * 1e3:.0f} ms (wall) after the "
        f"injection, trolley below 1 mm/s {(stopped_at - injected) * 1e3:.0f} ms (sim) after it"
    )
    assert rig.sim.state()["drive_fault"]

    # 3. Cause gone, REST reset (the acknowledge pulse), the drive ready, a fresh press.
    rig.sim.operate("drive_fault_clear")
    rig.sim.operate("release_forward")
    time.sleep(0.3)
    assert rig.sim.state()["drive_fault"], "the drive must wait for the acknowledge"
    rig.service.request_reset()
    wait_until(lambda: idle(rig), 5, f"idle after the reset ({describe(rig)})")
    after_reset = rig.sim.state()
    assert not after_reset["drive_fault"] and after_reset["drive_fault_code"] == 0
    assert after_reset["drive_state"] == at_rest["drive_state"]
    pressed = press_and_cruise(rig)
    assert enable_delay <= start_delay_s(rig, pressed) <= enable_delay + ENABLE_SLACK_S
    rig.sim.operate("release_forward")
    wait_until(lambda: idle(rig), 10, "at rest")
