"""Payload recipes in virtual time: the PLC selects the payload on the hook.

The soft-PLC carries the lab rig's payload 1, the short beam (l_p 0.30 m, l_2 0.70 m,
m2 3.0 kg), swings its physics and serves its id through each transport's map (register 0
bits 12-15 over Modbus, Crane.Payload.Id over OPC UA). The gateway must plan every move with
that payload's own table, and must not start at all for an id its profile lacks. Swing is
measured by the simulator (its recording); what the gateway planned is read from its
telemetry, which holds the setpoint of every cycle at the very time the supervisor computed
it.
"""

from __future__ import annotations

import itertools
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from gateway.analysis import metrics as offline
from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.control.telemetry import Sample
from gateway.payloads import Payload
from gateway.profiles import Profile
from gateway.shaping.registry import make_shaper
from sim_plant.virtual_rig import VirtualRig
from tests.hil_support import CALM_DEG
from tests.virtual_support import (
    TRANSPORTS,
    assert_calm,
    idle,
    lab_rig,
    press_until_cruising,
    recorded_rig,
    swings,
)

BEAM = 1  # the lab-rig profiles' payload 1, the short beam
CRUISE_S = 2.0
SETTLE_S = 5.0


@pytest.fixture(params=TRANSPORTS)
async def beam_rig(request: pytest.FixtureRequest, tmp_path: Path) -> AsyncIterator[VirtualRig]:
    """The short beam on the soft-PLC's hook, taken by the gateway."""
    async with recorded_rig(lab_rig(request.param), tmp_path) as rig:
        rig.change_payload(BEAM)
        await rig.run_until(lambda: rig.state().payload_id == BEAM, 1, "the beam on the hook")
        await rig.run_until(lambda: rig.status.payload_id == BEAM, 1, "the gateway to take it")
        yield rig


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


@pytest.mark.slow
def test_payload_0s_table_would_leave_the_short_beam_swinging() -> None:
    """Offline, on the nonlinear model: why the tests below must see the beam's table.

    Payload 0's table planned on the short beam leaves far more than CALM_DEG after the
    stop; the beam's own table leaves nothing measurable. So a calm beam (and setpoints
    that match its shaper) are evidence of the right table.
    """
    profile = lab_rig("modbus")
    beam, paper_dmp = profile.payload(BEAM), profile.payload(0)
    assert beam is not None and paper_dmp is not None
    residuals = {}
    for name, tables in (("own", beam.tables), ("payload 0's", paper_dmp.tables)):
        shaper = make_shaper("erl", beam.crane, **tables)
        plan = offline.plan_cycle(shaper, beam.crane, 1.0, CRUISE_S)
        move = offline.simulate_moves(beam.crane, [plan], [1.0])[0]
        residuals[name] = offline.measure(shaper, beam.crane, 1.0, move).residual_dmp_deg
    assert residuals["own"] < 0.1 * CALM_DEG, residuals
    assert residuals["payload 0's"] > 10 * CALM_DEG, residuals


async def test_the_beam_the_plc_selects_is_planned_with_its_table_and_ends_calm(
    beam_rig: VirtualRig,
) -> None:
    rig = beam_rig
    now = rig.status
    assert (now.payload_id, now.payload_name, now.payload_requested) == (BEAM, "short beam", BEAM)
    seq = rig.telemetry.next_seq()
    pressed = await press_until_cruising(rig)
    await rig.run_for(CRUISE_S)
    rig.release("forward")
    await rig.run_until(lambda: idle(rig), 10, "at rest")
    await rig.run_for(SETTLE_S)
    rows = swings(rig, pressed, SETTLE_S)
    assert [r.kind for r in rows] == ["accelerate", "decelerate"]
    assert_calm(rig, rows)
    for row in rows:
        assert row.window_s >= 1.5  # the cruise or the settling time after the stop

    beam, paper_dmp = rig.profile.payload(BEAM), rig.profile.payload(0)
    assert beam is not None and paper_dmp is not None
    samples = rig.telemetry.since(seq, limit=1_000_000)
    for state, accelerate in (
        (GatewayState.ACCELERATING, True),
        (GatewayState.DECELERATING, False),
    ):
        run = run_of(samples, state)
        assert deviation_from(beam, run, accelerate) < 1e-9, state.name
        # payload 0's plan is clearly another one
        assert deviation_from(paper_dmp, run, accelerate) > 5e-3, state.name


def without_recipes(profile: Profile) -> Profile:
    return Profile.model_validate(profile.model_dump() | {"payloads": []})


async def test_a_payload_missing_from_the_gateways_profile_refuses_the_start(
    beam_rig: VirtualRig,
) -> None:
    """The beam hangs on the hook and the PLC serves its id, but the gateway's profile has no
    recipe for it (the soft-PLC was built from the profile before the change)."""
    rig = beam_rig
    rig.reconfigure(without_recipes(rig.profile))
    await rig.run_until(lambda: rig.status.payload_name == "", 0.1, "the recipe gone")
    await rig.run_for(0.1)  # buttons released for a few cycles first
    seq = rig.telemetry.next_seq()
    rig.press("forward")
    refused = FaultCode.PAYLOAD_UNKNOWN
    await rig.run_until(lambda: rig.status.refusal is refused, 0.1, "refusal 16")
    await rig.run_until(lambda: rig.outputs().fault_code == refused, 0.1, "16 at the PLC")
    await rig.run_for(0.5)  # held: a start would have begun by now
    now = rig.status
    assert now.state is GatewayState.IDLE and now.refusal is refused
    assert now.refusal_text == FAULT_TEXT[refused]
    assert (now.payload_id, now.payload_name, now.payload_requested) == (BEAM, "", BEAM)
    assert rig.outputs().fault_code == refused
    assert not rig.outputs().run and rig.inputs().speed_mps == 0.0
    samples = rig.telemetry.since(seq, limit=1_000_000)
    assert samples
    assert all(s.setpoint_mps == 0.0 and s.state == GatewayState.IDLE for s in samples)
