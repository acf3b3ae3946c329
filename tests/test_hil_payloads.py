"""Hardware-in-the-loop with payload recipes: the PLC selects the payload on the hook.

`crane-sim` carries the lab rig's payload 1, the short beam (l_p 0.30 m, l_2 0.70 m,
m2 3.0 kg), swings its physics and serves its id (register 0 bits 12-15 over Modbus,
Crane.Payload.Id over OPC UA). The gateway must plan every move with that payload's own
table. Swing is measured by the simulator (its recording); what the gateway planned is
read from its telemetry, which holds the setpoint of every cycle at the very time the
supervisor computed it. One run per transport, where the payload id travels over the wire;
why a calm beam is evidence of its table, and the refusal of an id the profile lacks, are
tested in virtual time: tests/test_virtual_payloads.py.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.codes import GatewayState
from gateway.control.supervisor import SupervisorStatus
from gateway.control.telemetry import Sample
from gateway.demo.runner import DemoPlan, DemoRig, play
from gateway.payloads import Payload
from gateway.shaping.registry import make_shaper
from tests.hil_support import calm_bound, idle, measure_recorded, recover, wait_until
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]

pytestmark = [pytest.mark.hil]

BEAM = 1  # the lab-rig profiles' payload 1, the short beam
CRUISE_S = 2.0
SETTLE_S = 5.0


@pytest.fixture(scope="module", params=["modbus", "opcua"])
def rig(request, tmp_path_factory) -> Iterator[DemoRig]:
    workdir: Path = tmp_path_factory.mktemp(f"hil-payloads-{request.param}")
    with DemoRig(request.param, workdir) as rig:
        yield rig


def status(rig: DemoRig) -> SupervisorStatus:
    return rig.service.snapshot().supervisor


@pytest.fixture
def carrying_the_beam(rig: DemoRig) -> Iterator[None]:
    """The short beam on the soft-PLC's hook, taken by the gateway; the rig is left at rest
    afterwards, whatever the test left behind (a refusal, a held button)."""
    wait_until(lambda: idle(rig), 15, "the gateway to connect and be idle")
    rig.sim.change_payload(BEAM)
    wait_until(lambda: rig.sim.state()["payload_id"] == BEAM, 5, "the beam on the hook")
    wait_until(lambda: status(rig).payload_id == BEAM, 2, "the gateway to take payload 1")
    yield
    recover(rig)


def run_of(samples: list[Sample], state: GatewayState) -> list[Sample]:
    """The first unbroken run of cycles in ``state``: one transition, pulses and coast."""
    rest = itertools.dropwhile(lambda s: s.state != state, samples)
    run = list(itertools.takewhile(lambda s: s.state == state, rest))
    assert run, f"no {state.name} cycle in the telemetry"
    return run


def deviation_from(payload: Payload, run: list[Sample], accelerate: bool) -> float:
    """Largest gap between the gateway's setpoints and ``payload``'s own shaper, replayed
    at the cycles' own times from the transition's first cycle and rope length."""
    first = run[0]
    assert first.rope_length_m is not None
    shape = make_shaper("erl", payload.crane, **payload.tables).transition(first.rope_length_m)
    v_max = payload.crane.v_max
    gaps = []
    for sample in run:
        s = shape.value(sample.t - first.t)
        gaps.append(abs(sample.setpoint_mps - v_max * (s if accelerate else 1.0 - s)))
    return max(gaps)


@pytest.mark.usefixtures("carrying_the_beam")
@rerun_after_host_stalls
def test_the_beam_the_plc_selects_is_planned_with_its_table_and_ends_calm(rig: DemoRig) -> None:
    now = status(rig)
    assert (now.payload_id, now.payload_name, now.payload_requested) == (BEAM, "short beam", BEAM)
    plan = DemoPlan(methods=("erl",), cruise_s=CRUISE_S, settle_s=SETTLE_S)
    seq = rig.service.telemetry.next_seq()
    rows = measure_recorded(rig, play(plan, rig.sim, rig.service), plan.settle_s)
    bound, why = calm_bound(rig, seq, rows)
    print(f"{rig.protocol} payload {BEAM}: {[r.residual_dmp_deg for r in rows]}; {why}")
    assert [r.kind for r in rows] == ["accelerate", "decelerate"]
    for row in rows:
        assert row.residual_dmp_deg <= bound, (why, row)
        assert row.window_s >= 1.5  # the cruise or the settling time after the stop

    profile = rig.service.profile
    beam, paper_dmp = profile.payload(BEAM), profile.payload(0)
    assert beam is not None and paper_dmp is not None
    samples = rig.service.telemetry.since(seq, limit=1_000_000)
    for state, accelerate in (
        (GatewayState.ACCELERATING, True),
        (GatewayState.DECELERATING, False),
    ):
        run = run_of(samples, state)
        own, other = (
            deviation_from(beam, run, accelerate),
            deviation_from(paper_dmp, run, accelerate),
        )
        print(
            f"{state.name}: {len(run)} cycles, off the beam's shaper {own:.1e} m/s, "
            f"off payload 0's {other:.4f} m/s"
        )
        assert own < 1e-9, (state.name, own)
        assert other > 5e-3, (state.name, other)  # payload 0's plan is clearly another one
