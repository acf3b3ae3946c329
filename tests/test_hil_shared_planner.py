"""Hardware-in-the-loop: a cycle process of a site's crane plans with the site's shared planner.

The gateway built with the site's planner service (as ``run --site`` builds every crane
of a site of several) against crane-sim over Modbus: its cycle process starts no planner
worker of its own (its children, from /proc), and a settle asked over REST still damps the
swing a bypassed move left, which it cannot without answers from the shared worker. The
swing is the simulator's recording, never the gateway's estimate.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.codes import GatewayState
from gateway.control.planner_service import PlannerService
from gateway.demo.runner import DemoRig
from tests.hil_support import idle, recover, state
from tests.host_faults import rerun_after_host_stalls
from tests.sim_support import wait_until
from tests.test_hil_sway_aware import envelope_deg, first_period_s, sim_time, wait, wait_sim_s

pytestmark = [pytest.mark.hil]


@pytest.fixture
def planner() -> Iterator[PlannerService]:
    service = PlannerService()
    service.start()
    try:
        wait_until(lambda: service.ready, 60.0, "the planner service warmed up")
        yield service
    finally:
        service.stop()


@pytest.fixture
def rig(planner: PlannerService, tmp_path: Path) -> Iterator[DemoRig]:
    with DemoRig("modbus", tmp_path, planner=planner) as rig:
        yield rig


def children(pid: int) -> list[int]:
    return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


@rerun_after_host_stalls
def test_a_cycle_on_the_shared_planner_has_no_worker_and_still_settles(
    rig: DemoRig, planner: PlannerService
) -> None:
    cycle = rig.service.snapshot().process.pid
    assert cycle is not None
    assert children(cycle) == []  # no planner worker of its own
    sim = rig.sim
    recover(rig)
    period = first_period_s(rig)

    sim.operate("speed_reference", fraction=0.5)
    sim.operate("bypass_on")
    wait(rig, lambda: rig.service.snapshot().supervisor.bypass, 2, "bypass in effect")
    sim.operate("press_forward")
    wait(rig, lambda: state(rig) is GatewayState.CRUISING, 10, "cruising in bypass")
    sim.operate("release_forward")
    wait(rig, lambda: idle(rig), 10, "at rest after the bypassed move")
    sim.operate("bypass_off")
    wait(rig, lambda: not rig.service.snapshot().supervisor.bypass, 2, "bypass off")
    wait_sim_s(rig, period)
    asked = sim_time(rig)
    before = envelope_deg(rig, asked - period, asked)
    assert before > 0.5

    rig.service.request_settle()
    wait(rig, lambda: state(rig) is GatewayState.SETTLING, 2, "settling")
    wait(rig, lambda: idle(rig), 4 * period + 5, "at rest after the settle move")
    ended = sim_time(rig)
    wait_sim_s(rig, period + 0.1)
    after = envelope_deg(rig, ended + 0.1, ended + 0.1 + period)
    print(f"shared planner: settle {before:.3f} -> {after:.4f} deg in {ended - asked:.2f} s")
    assert after < 0.1 * before
    assert planner.restarts == 0
