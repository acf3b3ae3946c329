"""The sway observer in the gateway's cycle against the soft-PLC, in virtual time.

The gateway sees only what the PLC map carries (the speed, quantised to 1 mm/s on the
wire; no swing sensor); the swing it estimates is compared with the simulator's own
pendulum (``Plant.swing_amplitude_rad``: the envelope the free swing reaches, the same
measure the observer reports), every 0.5 s over 20 s after the motion that excited it.
"""

from __future__ import annotations

import math

import pytest

from gateway.codes import GatewayState
from gateway.profiles import Profile, load_profile
from sim_plant.config import sim_config_from_profile
from sim_plant.virtual_rig import VirtualRig
from tests.sim_support import REPO
from tests.virtual_support import idle, lab_rig, press_until_cruising, state

INDUSTRIAL = REPO / "plc_profiles" / "industrial-example-modbus.toml"
WAREHOUSE = REPO / "tests" / "profiles" / "warehouse-foreign-modbus.toml"
WATCH_S = 20.0
TOLERANCE = 0.10  # of the simulator's envelope


def unshaped(profile: Profile) -> Profile:
    return profile.model_copy(
        update={"shaping": profile.shaping.model_copy(update={"method": "none"})}
    )


def rig_at(profile: Profile, l1: float) -> VirtualRig:
    config = sim_config_from_profile(profile).model_copy(update={"initial_rope_length_m": l1})
    return VirtualRig(profile, sim_config=config)


async def assert_follows(rig: VirtualRig, watch_s: float = WATCH_S) -> float:
    """The gateway's estimate within TOLERANCE of the simulator's envelope at every 0.5 s
    for ``watch_s``; the largest relative error seen."""
    worst = 0.0
    for _ in range(int(watch_s / 0.5)):
        await rig.run_for(0.5)
        true_deg = math.degrees(rig.plant().swing_amplitude_rad())
        sway = rig.status.axes["trolley"].sway
        assert sway.known and sway.source == "speed" and not sway.sensor
        error = abs(sway.amplitude_deg - true_deg) / true_deg
        worst = max(worst, error)
        assert error <= TOLERANCE, (rig.time_s, sway, true_deg)
    return worst


CRANES = {
    "lab 0.31 m": (lambda: lab_rig("modbus"), 0.31),
    "lab 1.3 m": (lambda: lab_rig("modbus"), 1.3),
    "industrial 8 m": (lambda: load_profile(INDUSTRIAL), 8.0),
    "warehouse 3 m": (lambda: load_profile(WAREHOUSE), 3.0),
}


@pytest.mark.parametrize(("crane", "bypass"), [("lab 1.3 m", True), ("industrial 8 m", False)])
async def test_estimate_follows_an_unshaped_move(crane: str, bypass: bool) -> None:
    """Unshaped: the PLC's anti-sway bypass (a plain a_max ramp) on the lab rig, the method
    "none" (a speed step, the drive's own ramp) on the industrial example."""
    make, l1 = CRANES[crane]
    profile = make() if bypass else unshaped(make())
    async with rig_at(profile, l1) as rig:
        if bypass:
            rig.operate("bypass_on")
        await press_until_cruising(rig)
        assert rig.status.axes["trolley"].bypass is bypass
        await rig.run_for(1.0)
        rig.release("forward")
        await rig.run_until(lambda: idle(rig), 20, "at rest")
        assert math.degrees(rig.plant().swing_amplitude_rad()) > 0.5  # there is a swing
        await assert_follows(rig)


@pytest.mark.parametrize("crane", ["lab 0.31 m", "warehouse 3 m"])
async def test_estimate_follows_an_estop(crane: str) -> None:
    """An e-stop from cruise: the drive's quick stop, a latched fault, the estimate on."""
    make, l1 = CRANES[crane]
    async with rig_at(make(), l1) as rig:
        await press_until_cruising(rig)
        await rig.run_for(0.5)
        rig.operate("estop")
        await rig.run_until(lambda: state(rig) is GatewayState.FAULT, 1, "the e-stop latched")
        await rig.run_for(2.0)
        assert math.degrees(rig.plant().swing_amplitude_rad()) > 0.5
        await assert_follows(rig)


async def test_estimate_follows_hoisting() -> None:
    """An unshaped stop, then the hook hoisted from 1.3 m to 0.5 m while it swings: the
    modes move with the rope, the physical state is carried over."""
    async with rig_at(unshaped(lab_rig("modbus")), 1.3) as rig:
        await press_until_cruising(rig)
        await rig.run_for(1.0)
        rig.release("forward")
        await rig.run_until(lambda: idle(rig), 20, "at rest")
        await rig.run_for(1.0)  # the drive's own ramp to rest
        rig.operate("hoist", length_m=0.5)
        await assert_follows(rig, 12.0)
        assert abs(rig.plant().rope_length_m - 0.5) < 0.01


async def test_estimate_is_zero_at_rest_and_trusted_just_after_a_move() -> None:
    """At rest with nothing moved the estimate is zero and trusted; just after an
    unshaped move it has the swing, and its phase is still known."""
    async with rig_at(unshaped(lab_rig("modbus")), 1.0) as rig:
        sway = rig.status.axes["trolley"].sway
        assert sway.known and sway.trusted and sway.amplitude_deg < 1e-6
        await press_until_cruising(rig)
        await rig.run_for(1.0)
        rig.release("forward")
        await rig.run_until(lambda: idle(rig), 20, "at rest")
        await rig.run_for(1.0)
        with rig.lock:
            estimate = rig.supervisor.observers["trolley"].estimate
        assert estimate.amplitude_deg > 0.5
        assert estimate.trusted  # just after the motion: the phase is still known
