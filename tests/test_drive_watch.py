"""The drive against the plan: a drive 20 % fast, one reversed, one stalled, and the issue's
1000 Hz per m/s on the lab rig's 50 Hz drive each latch their own code with the safe stop;
a drive that only lags the plan, or that the PLC takes over, latches nothing.

The drive cases run in virtual time (``sim_plant.virtual_rig``): the gateway's whole cycle
against the soft-PLC, its drive given a speed gain (``drive_speed_gain``: the motor turns
at that many times the output frequency it reports), through the lab rig's map. Each adds a
row to the fault matrix (transport "virtual"). The rule-by-rule cases use the supervisor
bench, whose drive follows the plan a cycle late.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.control.drive_watch import OVERSPEED_S, STALL_S, WRONG_DIRECTION_S
from gateway.profiles import Profile, load_profile
from sim_plant.config import sim_config_from_profile
from sim_plant.virtual_rig import VirtualRig
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.sim_support import LAB_RIG_MODBUS
from tests.supervisor_bench import DT, SupervisorBench
from tests.virtual_support import fault, idle, press_until_cruising, recover, state

LAB = load_profile(LAB_RIG_MODBUS)
SIM = sim_config_from_profile(LAB).drive
# From the change at the drive to the latch: the band's time, the reading's lag behind the
# drive (four of the speed's lags bring it within 2 % of where it goes, the PLC's dead
# time), a cycle to read it and the cycle that latches.
LAG_S = 4 * SIM.speed_lag_s + SIM.dead_time_s + 2 * LAB.control.cycle_s


@pytest.fixture
def rows(pytestconfig: pytest.Config) -> list[Row]:
    return pytestconfig.stash.setdefault(ROWS_KEY, [])


async def _safe_stop(rig: VirtualRig, code: FaultCode) -> bool:
    """The outputs the soft-PLC got after the latch: run off, setpoint 0, FAULT and code;
    then the trolley comes to rest on the drive's ramp."""
    await rig.run_for(2 * rig.cycle_s)
    out = rig.outputs()
    safe = (
        not out.run
        and out.frequency_setpoint_hz == 0.0
        and out.state == GatewayState.FAULT
        and out.fault_code == code
    )
    await rig.run_for(1.5)
    return safe and rig.inputs().speed_mps == 0.0


async def _recovers(rig: VirtualRig) -> bool:
    """The drive healed, a reset and a fresh press cruise again with nothing latched."""
    rig.axis_command("drive_speed_gain", gain=1.0)
    await recover(rig)
    await press_until_cruising(rig)
    await rig.run_for(2.0)
    cruising = state(rig) is GatewayState.CRUISING and fault(rig) is FaultCode.NONE
    rig.release("forward")
    await rig.run_until(lambda: idle(rig), 10, "at rest again")
    return cruising and fault(rig) is FaultCode.NONE


@pytest.mark.parametrize(
    ("case", "gain", "code", "hold_s"),
    [
        ("drive 20 % faster than commanded, mid-cruise", 1.2, FaultCode.OVERSPEED, OVERSPEED_S),
        ("drive reversed, mid-cruise", -1.0, FaultCode.WRONG_DIRECTION, WRONG_DIRECTION_S),
        ("drive stalled (speed 0 while driving)", 0.0, FaultCode.STALL, STALL_S),
    ],
    ids=["overspeed", "wrong-direction", "stall"],
)
async def test_a_drive_that_does_not_follow_the_plan_latches_its_own_code(
    rows: list[Row], case: str, gain: float, code: FaultCode, hold_s: float
) -> None:
    async with VirtualRig(LAB) as rig:
        await press_until_cruising(rig)
        await rig.run_for(1.0)
        injected = rig.time_s
        rig.axis_command("drive_speed_gain", gain=gain)
        await rig.run_until(lambda: fault(rig) is not FaultCode.NONE, 3.0, f"fault {code}")
        after_s = rig.time_s - injected
        observed = fault(rig)
        safe = await _safe_stop(rig, observed)
        recovered = await _recovers(rig)
    bound_s = hold_s + LAG_S
    rows.append(
        Row(case, "virtual", f"{int(code)} {code.name}", f"{int(observed)} {observed.name}",
            after_s * 1000, bound_s * 1000, safe, recovered)
    )  # fmt: skip
    assert observed is code
    assert after_s <= bound_s
    if code is FaultCode.OVERSPEED:
        assert after_s <= 0.5  # the issue's bound
    assert safe and recovered


async def test_a_drive_20_percent_fast_from_the_start_faults_before_it_cruises() -> None:
    async with VirtualRig(LAB) as rig:
        rig.axis_command("drive_speed_gain", gain=1.2)
        await rig.run_until(lambda: idle(rig), 5, "gateway idle")
        rig.press("forward")
        took = await rig.run_until(lambda: fault(rig) is not FaultCode.NONE, 5.0, "overspeed")
        assert fault(rig) is FaultCode.OVERSPEED
        assert rig.status.axes["trolley"].v_max_mps == pytest.approx(0.176)
        assert took < 2.0  # the shaped acceleration to 0.176 m/s takes about as long


def _issue_scaling(profile: Profile) -> Profile:
    """The issue's 1000 Hz per m/s up to 650 Hz, as it ran before the profile refused it
    (constructed, not validated: ``tests/test_drive_limits.py`` shows the refusal)."""
    inverter = profile.inverter.model_copy(update={"hz_per_mps": 1000.0, "max_frequency_hz": 650.0})
    return profile.model_copy(update={"inverter": inverter})


async def test_the_issue_scaling_on_the_50_hz_drive_latches_overspeed(rows: list[Row]) -> None:
    """176 Hz asked of the 50 Hz drive: it runs at its 50 Hz, 0.30 m/s against 0.176."""
    async with VirtualRig(_issue_scaling(LAB)) as rig:
        await rig.run_until(lambda: idle(rig), 5, "gateway idle")
        rig.press("forward")
        pressed = rig.time_s
        await rig.run_until(lambda: fault(rig) is not FaultCode.NONE, 5.0, "overspeed")
        after_s = rig.time_s - pressed
        observed = fault(rig)
        fastest = rig.inputs().speed_mps
        safe = await _safe_stop(rig, observed)
        rig.reconfigure(LAB)  # the scaling corrected, at rest
        recovered = await _recovers(rig)
    rows.append(
        Row("item 3: 1000 Hz per m/s on the 50 Hz drive (unvalidated)", "virtual",
            "30 OVERSPEED", f"{int(observed)} {observed.name}", after_s * 1000, None, safe,
            recovered)
    )  # fmt: skip
    assert observed is FaultCode.OVERSPEED
    assert fastest < 0.3  # stopped before the drive reached its clamp's 0.30 m/s
    assert safe and recovered


def test_a_setpoint_the_inverter_would_clamp_latches_31() -> None:
    """The profile refuses a v_max beyond max_frequency_hz; one that got past it all the
    same (here unvalidated) is written clamped once and then latched, not driven."""
    inverter = LAB.inverter.model_copy(update={"max_frequency_hz": 20.0})  # 29.3 Hz asked
    bench = SupervisorBench(LAB.model_copy(update={"inverter": inverter}))
    bench.run(3.0, forward=True)
    out = bench.outputs[-1][1]
    assert bench.sup.fault is FaultCode.SETPOINT_CLAMPED
    assert max(o.frequency_setpoint_hz for _, o in bench.outputs) == 20.0  # never above
    assert not out.run and out.frequency_setpoint_hz == 0.0 and out.fault_code == 31


def test_a_drive_that_only_lags_the_plan_is_no_fault() -> None:
    """A drive at its current limit: half the planned speed all the way, no fault."""
    bench = SupervisorBench(LAB)
    for _ in range(round(4.0 / DT)):
        planned = bench.outputs[-1][1].planned_speed_mps
        bench.run(DT, forward=True, trolley_speed_mps=planned * 0.5)
    assert bench.sup.fault is FaultCode.NONE
    assert bench.outputs[-1][1].planned_speed_mps == pytest.approx(0.176)


def test_a_drive_the_plc_stops_on_remote_disable_is_no_stall() -> None:
    """Remote enable off: the PLC ramps the drive down on its own, faster than the shaped
    stop the gateway plans meanwhile; the trolley at rest while the plan still drives is
    the PLC's doing, not a stall."""
    bench = SupervisorBench(LAB)
    bench.run(4.0, forward=True)
    bench.run(4.0, remote_enable=False, trolley_speed_mps=0.0)
    assert bench.sup.fault is FaultCode.NONE
    assert not bench.sup.moving


def test_a_map_without_the_speed_compares_the_drive_frequency_only(tmp_path: Path) -> None:
    """No trolley_speed_mps in the map: no stall or direction to judge, but a drive whose
    frequency runs 20 % above the plan is still an overspeed."""
    text = LAB_RIG_MODBUS.read_text(encoding="utf-8")
    line = '  { signal = "trolley_speed_mps",  address = 2, type = "int16",  scale = 0.001 },\n'
    assert text.count(line) == 1
    path = tmp_path / "no-speed.toml"
    path.write_text(text.replace(line, ""), encoding="utf-8")
    bench = SupervisorBench(load_profile(path))
    bench.run(4.0, forward=True, trolley_speed_mps=0.0)
    assert bench.sup.fault is FaultCode.NONE  # the speed is not read: 0 is no stall
    hz = bench.outputs[-1][1].frequency_setpoint_hz
    bench.run(0.5, drive_frequency_hz=hz * 1.2)
    assert bench.sup.fault is FaultCode.OVERSPEED


def test_latched_codes_are_1_to_9_and_30_to_59() -> None:
    for code in FaultCode:
        assert code.latched == (1 <= code <= 9 or 30 <= code <= 59), code
        assert code in FAULT_TEXT
    assert [c for c in FaultCode if 30 <= c <= 33] == [
        FaultCode.OVERSPEED,
        FaultCode.SETPOINT_CLAMPED,
        FaultCode.WRONG_DIRECTION,
        FaultCode.STALL,
    ]
