"""Hardware-in-the-loop: transitions that start from the swing there, over Modbus and OPC UA.

The gateway in its own processes (the cycle process and its planner worker) against
crane-sim on 127.0.0.1: a move under the anti-sway bypass leaves the load swinging, the
next shaped start cancels that swing; an e-stop from cruise leaves degrees of it, and
settle (asked over REST, at rest) damps it within two periods. The swing is the
simulator's recording (|theta1 + theta2| over a whole first-mode period: its envelope),
never the gateway's estimate. The same cases run cycle by cycle in virtual time, on the
warehouse crane too: tests/test_virtual_sway_aware.py.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.codes import GatewayState
from gateway.demo.runner import DemoRig
from gateway.demo.swing_report import load_recording
from gateway.physics.modal_plant import ModalPlant
from tests.hil_support import describe, idle, plane_swing_deg, recorded_until, recover, state
from tests.host_faults import rerun_after_host_stalls
from tests.sim_support import wait_until

pytestmark = [pytest.mark.hil]


@pytest.fixture(params=["modbus", "opcua"])
def rig(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[DemoRig]:
    workdir: Path = tmp_path_factory.mktemp(f"hil-sway-{request.param}")
    with DemoRig(request.param, workdir) as rig:
        yield rig


def sim_time(rig: DemoRig) -> float:
    return float(rig.sim.state()["time_s"])


def envelope_deg(rig: DemoRig, start: float, end: float) -> float:
    """Largest |theta1 + theta2| the recording holds between two simulated times."""
    wait_until(lambda: recorded_until(rig.record) >= end, 10.0, "the rows recorded")
    recording = load_recording(rig.record)
    t = recording["t_s"]
    inside = (t >= start) & (t <= end)
    return float(plane_swing_deg(recording, "trolley")[inside].max())


def first_period_s(rig: DemoRig) -> float:
    rope = float(rig.sim.state()["inputs"]["rope_length_m"])
    return ModalPlant.at(rig.service.profile.crane, rope).period_s()


def wait(rig: DemoRig, condition, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    try:
        wait_until(condition, timeout_s, what)
    except AssertionError as error:
        raise AssertionError(f"{error} ({describe(rig)})") from None


def wait_sim_s(rig: DemoRig, seconds: float) -> None:
    until = sim_time(rig) + seconds
    wait(rig, lambda: sim_time(rig) >= until, seconds * 3 + 5, f"{seconds} s simulated")


@rerun_after_host_stalls
def test_swing_present_is_cancelled_at_the_next_start_and_settled_after_an_estop(
    rig: DemoRig,
) -> None:
    sim = rig.sim
    recover(rig)
    period = first_period_s(rig)

    # 1. a half-speed move under the bypass leaves the load swinging
    sim.operate("speed_reference", fraction=0.5)
    sim.operate("bypass_on")
    wait(rig, lambda: rig.service.snapshot().supervisor.bypass, 2, "bypass in effect")
    sim.operate("press_forward")
    wait(rig, lambda: state(rig) is GatewayState.CRUISING, 10, "cruising in bypass")
    sim.operate("release_forward")
    wait(rig, lambda: idle(rig), 10, "at rest after the bypassed move")
    sim.operate("bypass_off")
    sim.operate("speed_reference", fraction=0.0)
    wait(rig, lambda: not rig.service.snapshot().supervisor.bypass, 2, "bypass off")
    wait_sim_s(rig, period)
    present = envelope_deg(rig, sim_time(rig) - period, sim_time(rig))
    assert present > 0.5

    # 2. the next shaped start cancels it: calm once at cruise
    sim.operate("press_forward")
    wait(rig, lambda: state(rig) is GatewayState.CRUISING, 15, "cruising")
    cruising = sim_time(rig)
    wait_sim_s(rig, period + 0.2)
    left = envelope_deg(rig, cruising + 0.2, cruising + 0.2 + period)
    print(f"{rig.protocol}: {present:.3f} deg present at the start, {left:.4f} deg at cruise")
    assert left <= 0.05

    # 3. an e-stop from cruise; at rest again, settle over REST
    sim.operate("estop")
    wait(rig, lambda: state(rig) is GatewayState.FAULT, 2, "the e-stop latched")
    time.sleep(0.5)
    recover(rig)
    wait(
        rig,
        lambda: float(sim.state()["inputs"]["trolley_speed_mps"]) == 0.0,
        5,
        "the trolley at rest",
    )
    wait_sim_s(rig, period)
    asked = sim_time(rig)
    before = envelope_deg(rig, asked - period, asked)
    assert before > 1.0
    rig.service.request_settle()
    wait(rig, lambda: state(rig) is GatewayState.SETTLING, 2, "settling")
    wait(rig, lambda: idle(rig), 4 * period + 5, "at rest after the settle move")
    ended = sim_time(rig)
    assert ended <= asked + 2 * period
    wait_sim_s(rig, period + 0.1)
    after = envelope_deg(rig, ended + 0.1, ended + 0.1 + period)  # the free swing left
    print(f"{rig.protocol}: settle {before:.3f} -> {after:.4f} deg, done {ended - asked:.2f} s")
    assert after < 0.1 * before
