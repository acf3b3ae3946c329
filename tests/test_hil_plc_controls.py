"""Hardware-in-the-loop: the PLC-side controls over Modbus and OPC UA, one run each.

The soft-PLC's pendant (its operator API) drives the new signals as a PLC would: the
gateway's reset from the PLC, a speed-reference change during a move, a positioning move,
a target outside the travel, and last (it leaves the model swinging, the model has no
damping) a move with the anti-sway bypass.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig, measure
from tests.hil_support import calm_bound, describe, fault, idle, recover, state, wait_until
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]

SETTLE_S = 4.0
POSITION_TOLERANCE_M = 0.005


@pytest.fixture(params=["modbus", "opcua"])
def rig(request, tmp_path_factory) -> Iterator[DemoRig]:
    workdir: Path = tmp_path_factory.mktemp(f"hil-plc-{request.param}")
    with DemoRig(request.param, workdir) as rig:
        yield rig


def wait(rig: DemoRig, condition, timeout_s: float, what: str) -> None:
    """wait_until, saying what the gateway and the soft-PLC saw when it fails."""
    try:
        wait_until(condition, timeout_s, what)
    except AssertionError as error:
        raise AssertionError(f"{error} ({describe(rig)}; {status(rig)})") from None


def status(rig: DemoRig):
    return rig.service.snapshot().supervisor


def calm(rig: DemoRig, started: float, seq: int, count: int) -> None:
    """The last ``count`` transitions since sim time ``started`` each end within the bound."""
    rows = [r for r in measure(rig.record, [(started, "erl")], SETTLE_S) if r.start_s >= started]
    assert len(rows) >= count, rows
    bound, why = calm_bound(rig, seq, rows[-count:])
    for row in rows[-count:]:
        print(f"{rig.protocol}: {row.kind} {row.duration_s:.2f} s, {row.residual_dmp_deg:.4f} deg")
        assert row.residual_dmp_deg <= bound, (why, row)


@rerun_after_host_stalls
def test_plc_controls(rig: DemoRig) -> None:
    sim = rig.sim
    recover(rig)  # a start-up stall may have tripped the soft-PLC's watchdog: start at rest
    crane = rig.service.profile.crane

    # 1. a latched fault reset from the pendant, not over REST
    sim.operate("drive_fault")
    wait(rig, lambda: fault(rig) is FaultCode.DRIVE_FAULT, 5, "drive fault latched")
    sim.operate("drive_fault_clear")
    time.sleep(0.3)
    assert fault(rig) is FaultCode.DRIVE_FAULT  # latched until someone resets
    sim.operate("press_fault_reset")
    wait(rig, lambda: idle(rig), 5, "reset from the PLC")
    sim.operate("release_fault_reset")

    # 2. half speed, then full speed during the move: each change a shaped step of its own
    sim.operate("speed_reference", fraction=0.5)
    time.sleep(0.2)
    started, seq = sim.state()["time_s"], rig.service.telemetry.next_seq()
    sim.operate("press_forward")
    wait(rig, lambda: state(rig) is GatewayState.CRUISING, 10, "cruising at half speed")
    time.sleep(1.5)
    assert status(rig).speed_reference == 0.5
    speed = abs(sim.state()["inputs"]["trolley_speed_mps"])
    assert speed == pytest.approx(0.5 * crane.v_max, abs=0.002), describe(rig)
    sim.operate("speed_reference", fraction=0.0)  # 0 = full
    wait(rig, lambda: state(rig) is GatewayState.ACCELERATING, 2, "reference step starts")
    wait(rig, lambda: state(rig) is GatewayState.CRUISING, 10, "cruising at full speed")
    time.sleep(1.5)
    sim.operate("release_forward")
    wait(rig, lambda: idle(rig), 10, "at rest")
    time.sleep(SETTLE_S)
    calm(rig, started, seq, 3)

    # 3. positioning: back by 0.8 m, shaped, on the target within 5 mm
    here = sim.state()["inputs"]["trolley_position_m"]
    target = round(here - 0.8 if here >= 0.9 else here + 0.8, 3)  # inside the 0..4 m travel
    sim.operate("target", position_m=target)
    time.sleep(0.2)
    started, seq = sim.state()["time_s"], rig.service.telemetry.next_seq()
    sim.operate("press_go_to_target")
    wait(rig, lambda: status(rig).positioning, 2, "positioning")
    assert status(rig).target_position_m == pytest.approx(target)
    wait(rig, lambda: not status(rig).positioning and idle(rig), 20, "positioned")
    time.sleep(SETTLE_S)
    calm(rig, started, seq, 2)
    position = sim.state()["inputs"]["trolley_position_m"]  # the plant's, unquantised
    print(f"{rig.protocol}: positioned {(position - target) * 1e3:+.2f} mm from the target")
    assert position == pytest.approx(target, abs=POSITION_TOLERANCE_M)
    sim.operate("release_go_to_target")

    # 4. a target outside the travel is refused, nothing moves
    sim.operate("target", position_m=4.5)
    time.sleep(0.2)
    sim.operate("press_go_to_target")
    wait(rig, lambda: status(rig).refusal is FaultCode.TARGET_OUT_OF_TRAVEL, 2, "refusal 19")
    assert "travel" in status(rig).refusal_text and idle(rig)
    assert sim.state()["outputs"]["fault_code"] == FaultCode.TARGET_OUT_OF_TRAVEL
    sim.operate("release_go_to_target")

    # 5. bypass (last: a plain ramp leaves the swing): a_max ramp, bit 4 off, reported
    sim.operate("bypass_on")
    wait(rig, lambda: status(rig).bypass, 2, "bypass in effect")
    assert not sim.state()["outputs"]["anti_sway_active"] and status(rig).method == "trapezoid"
    seq = rig.service.telemetry.next_seq()
    sim.operate("press_forward")
    wait(rig, lambda: state(rig) is GatewayState.CRUISING, 5, "cruising in bypass")
    sim.operate("release_forward")
    wait(rig, lambda: idle(rig), 5, "at rest after the bypass move")
    samples = rig.service.telemetry.since(seq, limit=10_000)
    t = np.array([s.t for s in samples])
    v = np.array([s.setpoint_mps for s in samples])
    ramp = (v > 0.01) & (v < crane.v_max - 0.01)
    slope = np.diff(v)[ramp[:-1]] / np.diff(t)[ramp[:-1]]
    assert np.median(np.abs(slope)) == pytest.approx(crane.a_max, rel=0.05)
    assert all(s.bypass for s in samples)
    sim.operate("bypass_off")
