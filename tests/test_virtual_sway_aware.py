"""Transitions that start from what is there, in virtual time against the soft-PLC.

The swing is the simulator's (its plant's modal amplitude of theta1 + theta2, the envelope
the free swing reaches); the gateway knows it only through its observer, driven by the
speed the soft-PLC reports. Each case is run on the lab rig over both transports and on
the warehouse crane of tests/profiles (1-6 m ropes, a 4 m / 1.2 t beam, 0.63 m/s), and
each is compared with the same run with ``cancel_present_sway`` off, so that the bound
checked is what the state-aware planning did, not what the case happened to leave.
"""

from __future__ import annotations

import contextlib
import io
import math
import shutil
from pathlib import Path

import pytest

from gateway import cli
from gateway.codes import FaultCode, GatewayState
from gateway.control.transition_planner import InlinePlanner
from gateway.physics.modal_plant import ModalPlant
from gateway.profiles import Profile, load_profile
from sim_plant.virtual_rig import VirtualRig
from tests.virtual_support import LAB_RIG, idle, lab_rig, press_until_cruising, recover, state

WAREHOUSE = Path(__file__).resolve().parent / "profiles" / "warehouse-foreign-modbus.toml"
CRANES = ("lab-modbus", "lab-opcua", "warehouse")
# The bypassed move that leaves the swing runs at a reduced speed: 1-2 deg of swing on each
# crane (the case is 1 deg); the shaped start after it runs at full speed.
BYPASSED_REFERENCE = {"lab-modbus": 0.5, "lab-opcua": 0.5, "warehouse": 0.15}


def crane(name: str, cancel: bool = True) -> Profile:
    profile = load_profile(WAREHOUSE) if name == "warehouse" else lab_rig(name.split("-")[1])
    shaping = profile.shaping.model_copy(update={"cancel_present_sway": cancel})
    return profile.model_copy(update={"shaping": shaping})


def swing_deg(rig: VirtualRig) -> float:
    return math.degrees(rig.plant("trolley").swing_amplitude_rad())


def period_s(rig: VirtualRig) -> float:
    plant = rig.plant("trolley")
    return ModalPlant.at(plant.params, plant.rope_length_m).period_s()


async def bypassed_move_then_shaped_start(rig: VirtualRig, reference: float) -> tuple[float, float]:
    """A move under the anti-sway bypass leaves the load swinging; the next, shaped start
    begins with that swing. (swing at the start, swing after the acceleration)"""
    rig.operate("bypass_on")
    rig.operate("speed_reference", fraction=reference)
    await press_until_cruising(rig)
    await rig.run_for(1.0)
    rig.release("forward")
    await rig.run_until(lambda: idle(rig), 15, "at rest after the bypassed move")
    rig.operate("bypass_off")
    rig.operate("speed_reference", fraction=0.0)
    await rig.run_for(0.5)
    before = swing_deg(rig)
    await press_until_cruising(rig)
    await rig.run_for(1.0)
    return before, swing_deg(rig)


@pytest.mark.parametrize("name", CRANES)
async def test_swing_present_at_a_start_is_cancelled_by_that_transition(name: str) -> None:
    async with VirtualRig(crane(name, cancel=False)) as rig:
        before_off, after_off = await bypassed_move_then_shaped_start(rig, BYPASSED_REFERENCE[name])
    async with VirtualRig(crane(name)) as rig:
        before, after = await bypassed_move_then_shaped_start(rig, BYPASSED_REFERENCE[name])
        assert rig.supervisor.axes["trolley"].canceller.adopted >= 1
    assert before == pytest.approx(before_off, rel=1e-6) and 1.0 <= before <= 2.5
    assert after_off > 0.9 * before_off  # the methods pass present sway through
    assert after <= 0.05


async def drive_held_during_acceleration(rig: VirtualRig) -> float:
    """The drive holds its speed for 0.3 s, 0.5 s into an acceleration; the swing after."""
    await rig.run_until(lambda: idle(rig), 5, "idle")
    rig.press("forward")
    await rig.run_for(0.5)
    rig.axis_command("drive_hold", seconds=0.3)
    await rig.run_until(lambda: state(rig, "trolley") is GatewayState.CRUISING, 15, "cruising")
    await rig.run_for(1.0)
    return swing_deg(rig)


@pytest.mark.parametrize("name", CRANES)
async def test_a_drive_that_held_its_speed_gets_the_rest_replanned(name: str) -> None:
    async with VirtualRig(crane(name, cancel=False)) as rig:
        left_off = await drive_held_during_acceleration(rig)
    async with VirtualRig(crane(name)) as rig:
        left = await drive_held_during_acceleration(rig)
        assert rig.supervisor.axes["trolley"].canceller.adopted >= 1
    assert left_off > 0.1
    assert left <= 0.02


async def estop_from_cruise(rig: VirtualRig) -> None:
    await press_until_cruising(rig)
    await rig.run_for(1.0)
    rig.operate("estop")
    await rig.run_for(0.5)
    await recover(rig)
    await rig.run_until(lambda: rig.plant("trolley").speed_mps == 0.0, 5, "the trolley at rest")


@pytest.mark.parametrize("name", CRANES)
async def test_settle_after_an_estop_damps_the_swing_within_two_periods(name: str) -> None:
    """The e-stop from cruise leaves degrees of swing; settle, asked at rest, brings it
    below 10 % within two periods of the request, inside the travel window."""
    async with VirtualRig(crane(name)) as rig:
        await estop_from_cruise(rig)
        before, start_x = swing_deg(rig), rig.plant("trolley").position_m
        assert before > 1.0
        limits = rig.profile.positioning
        assert limits is not None
        with rig.lock:
            rig.supervisor.request_settle(rig.time_s)
        asked, travelled = rig.time_s, [start_x]
        saw_settling = False
        while rig.time_s - asked < 2.0 * period_s(rig):
            await rig.run_for(rig.cycle_s)
            travelled.append(rig.plant("trolley").position_m)
            saw_settling = saw_settling or state(rig, "trolley") is GatewayState.SETTLING
        assert saw_settling
        assert swing_deg(rig) < 0.1 * before
        assert limits.travel_min_m <= min(travelled) and max(travelled) <= limits.travel_max_m
        assert idle(rig)


async def test_settle_long_after_the_motion_is_refused_as_untrusted() -> None:
    """No swing sensor, 30 s after the e-stop: the phase the estimate gives is no longer
    known well enough to act on; settle is refused and says why, and nothing moves."""
    async with VirtualRig(crane("lab-modbus")) as rig:
        await estop_from_cruise(rig)
        await rig.run_for(30.0)
        assert not rig.supervisor.observers["trolley"].estimate.trusted
        x = rig.plant("trolley").position_m
        with rig.lock:
            rig.supervisor.request_settle(rig.time_s)
        await rig.run_for(0.1)
        assert rig.status.axes["trolley"].refusal is FaultCode.SWAY_ESTIMATE_UNTRUSTED
        await rig.run_for(2.0)
        assert rig.plant("trolley").position_m == pytest.approx(x, abs=1e-9)


async def test_an_answer_after_its_moment_is_dropped_and_reported() -> None:
    """A planner slower than the lead: the transition runs as the method planned it (its
    setpoint within 0 .. v_max), and the PLC's code says the plan came late."""
    profile = crane("lab-modbus")
    async with VirtualRig(profile) as rig:
        rig.supervisor.planner = InlinePlanner(latency_polls=100)
        for axis in rig.supervisor.axes.values():
            axis.planner = rig.supervisor.planner
        rig.operate("bypass_on")
        await press_until_cruising(rig)
        await rig.run_for(1.0)
        rig.release("forward")
        await rig.run_until(lambda: idle(rig), 15, "at rest")
        rig.operate("bypass_off")
        await rig.run_for(0.5)
        before = swing_deg(rig)
        rig.press("forward")
        await rig.run_until(
            lambda: rig.status.axes["trolley"].refusal is FaultCode.SWAY_PLAN_LATE, 5, "late"
        )
        await rig.run_until(lambda: state(rig, "trolley") is GatewayState.CRUISING, 15, "cruise")
        assert rig.supervisor.axes["trolley"].canceller.adopted == 0
        assert swing_deg(rig) > 0.5 * before  # not cancelled: as planned, nothing worse


async def test_settle_hold_to_run_runs_only_while_the_plc_holds_its_bit() -> None:
    """Where the profile asks for hold-to-run: REST cannot hold a bit, so its settle is
    refused; the pendant's bit starts it, and letting go stops it (a shaped stop)."""
    profile = crane("lab-modbus")
    shaping = profile.shaping.model_copy(update={"settle_hold_to_run": True})
    async with VirtualRig(profile.model_copy(update={"shaping": shaping})) as rig:
        await estop_from_cruise(rig)
        with rig.lock:
            rig.supervisor.request_settle(rig.time_s)
        await rig.run_for(0.1)
        assert rig.status.axes["trolley"].refusal is FaultCode.SETTLE_REFUSED
        assert state(rig, "trolley") is GatewayState.IDLE
        rig.operate("press_settle")
        await rig.run_until(lambda: rig.supervisor.axes["trolley"].speed_mps > 0.02, 3, "moving")
        rig.operate("release_settle")
        await rig.run_for(rig.cycle_s * 2)
        assert state(rig, "trolley") is GatewayState.STOPPING
        await rig.run_until(lambda: idle(rig), 5, "at rest after the stop")


async def position_by(rig: VirtualRig, distance_m: float) -> float:
    """A go-to-target move of ``distance_m`` from here; how far from the target it ended."""
    target = rig.plant("trolley").position_m + distance_m
    rig.axis_command("target", position_m=target)
    await rig.run_for(0.2)
    rig.press("go_to_target")
    await rig.run_until(lambda: rig.status.axes["trolley"].positioning, 0.5, "positioning")
    await rig.run_until(
        lambda: not rig.status.axes["trolley"].positioning and idle(rig), 30, "positioned"
    )
    rig.release("go_to_target")
    return rig.plant("trolley").position_m - target


@pytest.mark.parametrize("name", ("lab-modbus", "warehouse"))
async def test_a_positioning_move_from_a_swinging_load_still_ends_on_its_target(name: str) -> None:
    """A positioning move is not corrected (its stop is timed to end on the target, and a
    correction changes the distance): it ends within its 5 mm, as without the swing."""
    async with VirtualRig(crane(name)) as rig:
        rig.operate("bypass_on")
        rig.operate("speed_reference", fraction=BYPASSED_REFERENCE[name])
        await press_until_cruising(rig)
        rig.release("forward")
        await rig.run_until(lambda: idle(rig), 15, "at rest after the bypassed move")
        rig.operate("bypass_off")
        rig.operate("speed_reference", fraction=0.0)
        await rig.run_for(0.5)
        assert swing_deg(rig) > 0.5
        missed = await position_by(rig, 1.5)
        assert abs(missed) <= 0.005
        assert rig.supervisor.axes["trolley"].canceller.adopted == 0


async def release_mid_acceleration(rig: VirtualRig) -> tuple[list[float], float]:
    """Press, release 0.6 s into the acceleration; the setpoints from the release on (one
    per cycle) and the swing once the trolley is at rest."""
    await rig.run_until(lambda: idle(rig), 5, "idle")
    rig.press("forward")
    await rig.run_for(0.6)
    rig.release("forward")
    setpoints = []
    while not idle(rig):
        await rig.run_for(rig.cycle_s)
        setpoints.append(rig.supervisor.axes["trolley"].speed_mps)
        assert len(setpoints) < 1000, "never at rest"
    await rig.run_for(0.5)  # the drive's lag: the trolley comes to rest after its setpoint
    return setpoints, swing_deg(rig)


@pytest.fixture(scope="module")
def lab_with_optimal(tmp_path_factory: pytest.TempPathFactory) -> Profile:
    """The lab rig with an optimal table for payload 0 around the simulator's 1 m rope
    (the shipped profile carries none: crane-gateway erl solve --optimal makes it)."""
    path = tmp_path_factory.mktemp("optimal") / "lab.toml"
    shutil.copy(LAB_RIG["modbus"], path)
    argv = ["erl", "solve", "--profile", str(path), "--relation", "exact", "--payload", "0"]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert cli.main([*argv, "--grid", "0.8,1.0,1.2", "--optimal", "--no-robust"]) == 0
    return load_profile(path)


@pytest.mark.parametrize("method", [pytest.param("optimal", marks=pytest.mark.slow), "robust"])
async def test_a_braking_method_released_mid_acceleration_is_solved_from_the_state(
    method: str, request: pytest.FixtureRequest
) -> None:
    """Shapes that brake are never summed: the release folds the setpoint and steps down
    from its value at once (within two cycles, never outside 0 .. v_max), and the
    planner's minimum-time plan from the state there takes over and ends calm."""
    profile = (
        request.getfixturevalue("lab_with_optimal") if method == "optimal" else crane("lab-modbus")
    )
    shaping = profile.shaping.model_copy(update={"method": method})
    profile = profile.model_copy(update={"shaping": shaping})
    async with VirtualRig(profile.model_copy(update={"shaping": shaping})) as rig:
        setpoints, left = await release_mid_acceleration(rig)
        assert rig.supervisor.axes["trolley"].canceller.adopted >= 1
    off = profile.model_copy(
        update={"shaping": shaping.model_copy(update={"cancel_present_sway": False})}
    )
    async with VirtualRig(off) as rig:
        _, left_unplanned = await release_mid_acceleration(rig)
    v_max = profile.crane.v_max
    assert setpoints[1] < setpoints[0]  # the release reached the setpoint
    assert min(setpoints) >= -1e-9 and max(setpoints) <= v_max + 1e-9
    assert left_unplanned > 0.1  # the ramp alone leaves swing
    assert left <= 0.05
